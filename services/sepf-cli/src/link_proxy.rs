//! `sepf link-proxy`: a bad radio link between a ground station and a
//! vehicle, to rehearse on (the proxy itself: `sepf_bridge::proxy`).

use std::net::SocketAddr;
use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::time::Duration;

use sepf_bridge::proxy::{Impairment, Proxy};

/// Forward TCP from `--listen` to `--to` with delay, jitter, loss and
/// fades (point the ground bridge's `--connect` at `--listen`).
#[derive(Debug, clap::Args)]
pub struct LinkProxyArgs {
    /// Address to listen on, e.g. 127.0.0.1:7448.
    #[arg(long)]
    listen: SocketAddr,
    /// Where to forward, e.g. the vehicle bridge's 127.0.0.1:7447.
    #[arg(long)]
    to: SocketAddr,
    /// One-way delay, ms.
    #[arg(long, default_value_t = 0.0)]
    delay_ms: f64,
    /// Uniform jitter around the delay (±), ms.
    #[arg(long, default_value_t = 0.0)]
    jitter_ms: f64,
    /// Share of chunks that pay a TCP retransmission, 0..1.
    #[arg(long, default_value_t = 0.0)]
    loss: f64,
    /// What a retransmission costs, ms (Linux's minimum RTO).
    #[arg(long, default_value_t = 200.0)]
    retransmit_ms: f64,
    /// A fade (nothing forwarded, nothing closed) every this many s.
    #[arg(long)]
    fade_every_s: Option<f64>,
    /// How long each fade lasts, s.
    #[arg(long, default_value_t = 2.0)]
    fade_s: f64,
    /// From this many s after start, nothing is forwarded ever again
    /// (a blocked port: nothing is closed either).
    #[arg(long)]
    cut_at_s: Option<f64>,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

fn secs(flag: &str, v: f64) -> Result<Duration, String> {
    if v.is_finite() && v >= 0.0 {
        Ok(Duration::from_secs_f64(v))
    } else {
        Err(format!("{flag}: {v}: must be a number >= 0"))
    }
}

impl LinkProxyArgs {
    fn impairment(&self) -> Result<Impairment, String> {
        if !(0.0..=1.0).contains(&self.loss) {
            return Err(format!("--loss: {}: must be within 0..=1", self.loss));
        }
        let fade = secs("--fade-s", self.fade_s)?;
        let fade_every = self
            .fade_every_s
            .map(|s| secs("--fade-every-s", s))
            .transpose()?;
        if let Some(every) = fade_every {
            if every <= fade {
                return Err(format!(
                    "--fade-every-s: {} s: must be longer than --fade-s ({} s)",
                    every.as_secs_f64(),
                    fade.as_secs_f64()
                ));
            }
        }
        Ok(Impairment {
            delay: secs("--delay-ms", self.delay_ms / 1e3)?,
            jitter: secs("--jitter-ms", self.jitter_ms / 1e3)?,
            loss: self.loss,
            retransmit: secs("--retransmit-ms", self.retransmit_ms / 1e3)?,
            fade_every,
            fade,
            cut_at: self.cut_at_s.map(|s| secs("--cut-at-s", s)).transpose()?,
            seed: self.seed,
        })
    }
}

/// Runs the proxy until the process is stopped, logging its counters.
pub fn run(args: LinkProxyArgs) -> ExitCode {
    let impairment = match args.impairment() {
        Ok(i) => i,
        Err(e) => {
            eprintln!("sepf link-proxy: error: {e}");
            return ExitCode::from(2);
        }
    };
    let proxy = match Proxy::start(args.listen, args.to, impairment.clone()) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("sepf link-proxy: error: --listen {}: {e}", args.listen);
            return ExitCode::from(2);
        }
    };
    tracing::info!("link-proxy {} -> {}: {impairment:?}", proxy.local, args.to);
    loop {
        std::thread::sleep(Duration::from_secs(5));
        let c = &proxy.counters;
        tracing::info!(
            "link-proxy: {} connections, {} bytes delivered, {} chunks retransmitted, {} held by the cut",
            c.connections.load(Ordering::Relaxed),
            c.bytes.load(Ordering::Relaxed),
            c.retransmitted.load(Ordering::Relaxed),
            c.blackholed.load(Ordering::Relaxed),
        );
    }
}
