//! The harness's view of `filter/reference`: a *polled* subscriber (no
//! listener, so the filter's notify does not wake one more process and the
//! dynamics' wake-up is not delayed by it), on its own thread with its own
//! node (iceoryx2 `ipc` ports are not `Send`: they are made and dropped on
//! that thread). Every reference carries the source cloud's seq and stamps,
//! the filter's receive time and its compute time: the per-sample hops up
//! to the filter's send.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::{anyhow, Result};
use iceoryx2::prelude::ServiceName;
use sepf_msgs::{VelocityReference, FILTER_REFERENCE};
use sepf_node::{with_pubsub_qos, NodeContext};

/// What the monitor saw.
#[derive(Debug, Default)]
pub struct Observed {
    /// Every reference received, in order.
    pub references: Vec<VelocityReference>,
    /// References the monitor itself missed (seq gaps: its buffer
    /// overflowed between two polls), not losses of the stack.
    pub missed: u64,
}

/// A running monitor; [`Monitor::finish`] stops it.
pub struct Monitor {
    stop: Arc<AtomicBool>,
    handle: JoinHandle<Result<Observed>>,
}

impl Monitor {
    /// Subscribes `filter/reference` in `domain` and polls every `poll`.
    /// Returns once the subscription exists.
    pub fn start(domain: &str, poll: Duration) -> Result<Monitor> {
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<()>>();
        let domain = domain.to_owned();
        let stop_flag = Arc::clone(&stop);
        let handle = std::thread::Builder::new()
            .name("bench-monitor".into())
            .spawn(move || -> Result<Observed> {
                let setup = || -> Result<_> {
                    let ctx =
                        NodeContext::new(&domain, "bench-monitor").map_err(|e| anyhow!("{e}"))?;
                    let q = FILTER_REFERENCE.pubsub;
                    let name =
                        ServiceName::new(FILTER_REFERENCE.service).map_err(|e| anyhow!("{e:?}"))?;
                    let builder = ctx
                        .node()
                        .service_builder(&name)
                        .publish_subscribe::<VelocityReference>();
                    let subscriber = with_pubsub_qos(builder, q)
                        .open_or_create()
                        .map_err(|e| anyhow!("filter/reference: {e:?}"))?
                        .subscriber_builder()
                        .buffer_size(q.subscriber_max_buffer_size)
                        .create()
                        .map_err(|e| anyhow!("filter/reference subscriber: {e:?}"))?;
                    Ok((ctx, subscriber))
                };
                let (_ctx, subscriber) = match setup() {
                    Ok(v) => {
                        let _ = ready_tx.send(Ok(()));
                        v
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(anyhow!("{e:#}")));
                        return Err(e);
                    }
                };
                let mut out = Observed::default();
                let mut last_seq: Option<u64> = None;
                loop {
                    let stopping = stop_flag.load(Ordering::Relaxed);
                    while let Some(s) = subscriber
                        .receive()
                        .map_err(|e| anyhow!("filter/reference receive: {e:?}"))?
                    {
                        let r = *s.payload();
                        if let Some(prev) = last_seq {
                            if r.seq > prev + 1 {
                                out.missed += r.seq - prev - 1;
                            }
                        }
                        last_seq = Some(r.seq);
                        out.references.push(r);
                    }
                    if stopping {
                        return Ok(out);
                    }
                    std::thread::sleep(poll);
                }
            })
            .map_err(|e| anyhow!("cannot start the monitor thread: {e}"))?;
        ready_rx
            .recv()
            .map_err(|_| anyhow!("the monitor thread ended during setup"))??;
        Ok(Monitor { stop, handle })
    }

    /// Stops polling (after one last drain) and returns what was seen.
    pub fn finish(self) -> Result<Observed> {
        self.stop.store(true, Ordering::Relaxed);
        self.handle
            .join()
            .map_err(|_| anyhow!("the monitor thread panicked"))?
    }
}
