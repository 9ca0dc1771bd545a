//! A bad radio link between the two bridges, in user space: a TCP proxy
//! that delays, jitters, loses and stalls what it forwards
//! (`sepf link-proxy`). These machines' kernels have no `netem`; this is
//! what the suite and a user rehearsing a flight put between a ground
//! station and a vehicle instead.
//!
//! What each impairment does to a TCP link, which is what the bridges use:
//! - **delay / jitter**: every chunk read is delivered `delay ± jitter`
//!   later (uniform), in order (TCP never reorders: a chunk waits for the
//!   one before it).
//! - **loss**: a lost segment is resent by TCP after its retransmission
//!   timeout, and everything behind it waits (head-of-line blocking). So a
//!   chunk is "lost" with probability `loss` and then delivered
//!   `retransmit` later (200 ms, Linux's minimum RTO), holding up the
//!   chunks behind it.
//! - **fade**: for `fade` out of every `fade_every`, nothing is forwarded
//!   and nothing is closed; what was held goes through when the fade ends
//!   (as TCP's retransmissions would).
//! - **cut**: from `cut_at` on nothing is forwarded, ever, and nothing is
//!   closed: a blocked port or a radio out of range, not a clean close.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::thread;
use std::time::{Duration, Instant};

/// How the link is impaired.
#[derive(Debug, Clone, PartialEq)]
pub struct Impairment {
    /// One-way delay.
    pub delay: Duration,
    /// Uniform jitter around the delay (±).
    pub jitter: Duration,
    /// Probability a chunk needs a retransmission, 0..=1.
    pub loss: f64,
    /// What a retransmission costs.
    pub retransmit: Duration,
    /// Fade period (`None`: no fades).
    pub fade_every: Option<Duration>,
    /// Fade length within each period.
    pub fade: Duration,
    /// From this long after start, nothing is forwarded.
    pub cut_at: Option<Duration>,
    /// Random seed.
    pub seed: u64,
}

impl Default for Impairment {
    fn default() -> Self {
        Self {
            delay: Duration::ZERO,
            jitter: Duration::ZERO,
            loss: 0.0,
            retransmit: Duration::from_millis(200),
            fade_every: None,
            fade: Duration::ZERO,
            cut_at: None,
            seed: 1,
        }
    }
}

/// A small deterministic generator (xorshift64*), one per direction.
#[derive(Debug, Clone)]
struct Rng(u64);

impl Rng {
    fn next_f64(&mut self) -> f64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        (x.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }
}

impl Impairment {
    /// When a chunk read at `read_at` (since start) is delivered, given
    /// that the chunk before it is delivered at `previous` (in order).
    /// `None`: never (the link is cut by then). Also whether it paid a
    /// retransmission.
    fn deliver_at(
        &self,
        rng: &mut Rng,
        read_at: Duration,
        previous: Duration,
    ) -> (Option<Duration>, bool) {
        let jitter = self.jitter.as_secs_f64() * (2.0 * rng.next_f64() - 1.0);
        let mut t = (read_at.as_secs_f64() + self.delay.as_secs_f64() + jitter).max(0.0);
        let lost = rng.next_f64() < self.loss;
        if lost {
            t += self.retransmit.as_secs_f64();
        }
        let mut t = Duration::from_secs_f64(t).max(previous).max(read_at);
        if let Some(every) = self.fade_every {
            // Inside a fade: held until it ends.
            let period = every.as_secs_f64();
            let phase = t.as_secs_f64() % period;
            let fade_start = period - self.fade.as_secs_f64();
            if phase >= fade_start {
                t += Duration::from_secs_f64(period - phase);
            }
        }
        match self.cut_at {
            Some(cut) if t >= cut => (None, lost),
            _ => (Some(t), lost),
        }
    }
}

/// What the proxy forwarded, for its log and the tests.
#[derive(Debug, Default)]
pub struct ProxyCounters {
    /// Connections accepted.
    pub connections: AtomicU64,
    /// Bytes delivered (both directions).
    pub bytes: AtomicU64,
    /// Chunks that paid a retransmission.
    pub retransmitted: AtomicU64,
    /// Chunks held back by the cut.
    pub blackholed: AtomicU64,
}

/// A running proxy.
pub struct Proxy {
    /// The address it listens on.
    pub local: SocketAddr,
    /// Its counters.
    pub counters: Arc<ProxyCounters>,
    stop: Arc<AtomicBool>,
}

impl Proxy {
    /// Listens on `listen` and forwards every connection to `upstream`
    /// through `impairment`, on its own threads.
    pub fn start(
        listen: SocketAddr,
        upstream: SocketAddr,
        impairment: Impairment,
    ) -> std::io::Result<Proxy> {
        let listener = TcpListener::bind(listen)?;
        let local = listener.local_addr()?;
        listener.set_nonblocking(true)?;
        let counters = Arc::new(ProxyCounters::default());
        let stop = Arc::new(AtomicBool::new(false));
        let start = Instant::now();
        let (c, s) = (Arc::clone(&counters), Arc::clone(&stop));
        thread::Builder::new()
            .name("proxy-accept".into())
            .spawn(move || {
                let mut n = 0u64;
                while !s.load(Ordering::Relaxed) {
                    match listener.accept() {
                        Ok((down, _)) => {
                            let Ok(up) = TcpStream::connect(upstream) else {
                                continue;
                            };
                            c.connections.fetch_add(1, Ordering::Relaxed);
                            n += 1;
                            let _ = down.set_nodelay(true);
                            let _ = up.set_nodelay(true);
                            for (k, (from, to)) in [
                                (down.try_clone(), up.try_clone()),
                                (up.try_clone(), down.try_clone()),
                            ]
                            .into_iter()
                            .enumerate()
                            {
                                if let (Ok(from), Ok(to)) = (from, to) {
                                    let mut imp = impairment.clone();
                                    imp.seed = impairment.seed ^ (n << 1 | k as u64);
                                    pump(from, to, imp, start, Arc::clone(&c), Arc::clone(&s));
                                }
                            }
                        }
                        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                            thread::sleep(Duration::from_millis(5));
                        }
                        Err(_) => thread::sleep(Duration::from_millis(5)),
                    }
                }
            })?;
        Ok(Proxy {
            local,
            counters,
            stop,
        })
    }

    /// Stops accepting and forwarding.
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

impl Drop for Proxy {
    fn drop(&mut self) {
        self.stop();
    }
}

/// One direction: a reader thread stamps chunks, a writer thread delivers
/// them when due.
fn pump(
    mut from: TcpStream,
    mut to: TcpStream,
    impairment: Impairment,
    start: Instant,
    counters: Arc<ProxyCounters>,
    stop: Arc<AtomicBool>,
) {
    let (tx, rx) = channel::<(Duration, Vec<u8>)>();
    let reader_counters = Arc::clone(&counters);
    let _ = thread::Builder::new()
        .name("proxy-read".into())
        .spawn(move || {
            let mut rng = Rng(impairment.seed.max(1).wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
            let mut previous = Duration::ZERO;
            let mut buf = vec![0u8; 64 * 1024];
            loop {
                let n = match from.read(&mut buf) {
                    Ok(0) | Err(_) => break,
                    Ok(n) => n,
                };
                let read_at = start.elapsed();
                let (at, lost) = impairment.deliver_at(&mut rng, read_at, previous);
                if lost {
                    reader_counters
                        .retransmitted
                        .fetch_add(1, Ordering::Relaxed);
                }
                match at {
                    Some(t) => {
                        previous = t;
                        if tx.send((t, buf[..n].to_vec())).is_err() {
                            break;
                        }
                    }
                    None => {
                        reader_counters.blackholed.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        });
    let _ = thread::Builder::new()
        .name("proxy-write".into())
        .spawn(move || deliver(&rx, &mut to, start, &counters, &stop));
}

fn deliver(
    rx: &Receiver<(Duration, Vec<u8>)>,
    to: &mut TcpStream,
    start: Instant,
    counters: &ProxyCounters,
    stop: &AtomicBool,
) {
    loop {
        if stop.load(Ordering::Relaxed) {
            return;
        }
        let (at, bytes) = match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(item) => item,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => {
                let _ = to.shutdown(std::net::Shutdown::Write);
                return;
            }
        };
        let now = start.elapsed();
        if at > now {
            thread::sleep(at - now);
        }
        if to.write_all(&bytes).is_err() {
            return;
        }
        counters
            .bytes
            .fetch_add(bytes.len() as u64, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn delivery_keeps_order_and_the_delay_band() {
        let imp = Impairment {
            delay: 50 * MS,
            jitter: 20 * MS,
            ..Impairment::default()
        };
        let mut rng = Rng(7);
        let mut prev = Duration::ZERO;
        for k in 0..1000u32 {
            let read = k * MS;
            let t = imp.deliver_at(&mut rng, read, prev).0.unwrap();
            assert!(t >= prev, "reordered");
            assert!(
                t >= read + 30 * MS && t <= read + 70 * MS,
                "{t:?} for {read:?}"
            );
            prev = t;
        }
    }

    #[test]
    fn loss_costs_a_retransmission_and_holds_up_what_follows() {
        let imp = Impairment {
            loss: 1.0,
            retransmit: 200 * MS,
            ..Impairment::default()
        };
        let mut rng = Rng(3);
        let (t, lost) = imp.deliver_at(&mut rng, 10 * MS, Duration::ZERO);
        assert!(lost);
        let t = t.unwrap();
        assert_eq!(t, 210 * MS);
        let clean = Impairment::default();
        let next = clean.deliver_at(&mut rng, 11 * MS, t).0.unwrap();
        assert_eq!(next, t, "the next chunk waits behind the retransmitted one");
    }

    #[test]
    fn fades_hold_and_cuts_drop() {
        let imp = Impairment {
            fade_every: Some(Duration::from_secs(10)),
            fade: Duration::from_secs(2),
            cut_at: Some(Duration::from_secs(30)),
            ..Impairment::default()
        };
        let mut rng = Rng(5);
        let during = imp
            .deliver_at(&mut rng, Duration::from_millis(8_500), Duration::ZERO)
            .0
            .unwrap();
        assert_eq!(during, Duration::from_secs(10));
        let outside = imp
            .deliver_at(&mut rng, Duration::from_secs(5), Duration::ZERO)
            .0
            .unwrap();
        assert_eq!(outside, Duration::from_secs(5));
        assert_eq!(
            imp.deliver_at(&mut rng, Duration::from_secs(31), Duration::ZERO)
                .0,
            None
        );
    }

    #[test]
    fn a_real_connection_goes_through_with_its_delay() {
        let echo = TcpListener::bind("127.0.0.1:0").unwrap();
        let echo_addr = echo.local_addr().unwrap();
        thread::spawn(move || {
            let (mut s, _) = echo.accept().unwrap();
            let mut b = [0u8; 5];
            s.read_exact(&mut b).unwrap();
            s.write_all(&b).unwrap();
        });
        let proxy = Proxy::start(
            "127.0.0.1:0".parse().unwrap(),
            echo_addr,
            Impairment {
                delay: 30 * MS,
                ..Impairment::default()
            },
        )
        .unwrap();
        let mut c = TcpStream::connect(proxy.local).unwrap();
        let sent = Instant::now();
        c.write_all(b"hello").unwrap();
        let mut back = [0u8; 5];
        c.read_exact(&mut back).unwrap();
        assert_eq!(&back, b"hello");
        // Two one-way delays at least (what happened, not a bound on speed).
        assert!(sent.elapsed() >= 60 * MS);
        assert_eq!(proxy.counters.connections.load(Ordering::Relaxed), 1);
        assert_eq!(proxy.counters.bytes.load(Ordering::Relaxed), 10);
    }
}
