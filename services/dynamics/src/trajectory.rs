//! `--trajectory FILE`: the flown trajectory as CSV at a fixed rate.
//!
//! Columns ([`HEADER`]): `t_s` seconds since the service started its loop
//! (monotonic); `x,y,z` position, world ENU, m; `vx,vy,vz` velocity, **world
//! ENU**, m/s (so the rows integrate to the positions); `yaw` rad in
//! (-π, π]; `clearance_m` ground truth, m (`inf` in an empty world);
//! `vref_x,vref_y,vref_z` the command applied, heading frame FLU, m/s (zero
//! while braking); `status` what is applied: `no-reference`, `stale`, or the
//! fresh reference's status (`ok`, `no-cloud`, ...).
//!
//! Rows are buffered and flushed at exit (and when the buffer fills), so the
//! loop does not wait on the disk for every row.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use crate::vehicle::Dynamics;

/// The CSV header line (without the newline).
pub const HEADER: &str = "t_s,x,y,z,vx,vy,vz,yaw,clearance_m,vref_x,vref_y,vref_z,status";

/// Writes rows at most every `period_ns`, on the first tick at or after each
/// multiple of the period.
#[derive(Debug)]
pub struct TrajectoryWriter {
    out: BufWriter<File>,
    period_ns: u64,
    next_ns: u64,
    rows: u64,
}

impl TrajectoryWriter {
    /// Creates (truncates) `path` and writes the header; rows every
    /// `1 / rate_hz` s from `start_ns` on.
    pub fn create(path: &Path, rate_hz: f64, start_ns: u64) -> std::io::Result<Self> {
        let mut out = BufWriter::with_capacity(64 * 1024, File::create(path)?);
        writeln!(out, "{HEADER}")?;
        Ok(Self {
            out,
            period_ns: (1e9 / rate_hz).round().max(1.0) as u64,
            next_ns: start_ns,
            rows: 0,
        })
    }

    /// Writes a row for the dynamics' state at `now_ns` if one is due;
    /// `t_s` counts from `start_ns`.
    pub fn maybe_write(
        &mut self,
        dynamics: &Dynamics<'_>,
        now_ns: u64,
        start_ns: u64,
    ) -> std::io::Result<bool> {
        if now_ns < self.next_ns {
            return Ok(false);
        }
        // The next row is one period after this one's slot; after a stall,
        // skip the missed slots instead of writing a burst.
        self.next_ns += self.period_ns;
        if self.next_ns <= now_ns {
            self.next_ns = now_ns + self.period_ns;
        }
        let s = dynamics.state();
        let v = dynamics.command().v_ref;
        writeln!(
            self.out,
            "{:.4},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{}",
            now_ns.saturating_sub(start_ns) as f64 * 1e-9,
            s.position.x,
            s.position.y,
            s.position.z,
            s.velocity.x,
            s.velocity.y,
            s.velocity.z,
            s.yaw(),
            dynamics.clearance_m(),
            v.x,
            v.y,
            v.z,
            dynamics.status_word(),
        )?;
        self.rows += 1;
        Ok(true)
    }

    /// Rows written so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Flushes the buffered rows to the file.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::time::Duration;
    use std::path::Path as StdPath;

    #[test]
    fn rows_at_the_rate_with_the_header() {
        let scenario = sepf_sim::resolve::load_scenario_arg("builtin:head_on").unwrap();
        let mut d = Dynamics::new(&scenario, Duration::from_millis(200), 0);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.csv");
        let mut w = TrajectoryWriter::create(&path, 20.0, 0).unwrap();
        // Ticks at 5, 10, ..., 1000 ms: one row per 50 ms slot from 0 to
        // 1000 ms inclusive → 21 (slot 0 is written at the first tick, 5 ms).
        let mut t = 0;
        for _ in 0..200 {
            t += 5_000_000;
            d.tick(t);
            w.maybe_write(&d, t, 0).unwrap();
        }
        w.flush().unwrap();
        let text = std::fs::read_to_string(StdPath::new(&path)).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some(HEADER));
        let rows: Vec<&str> = lines.collect();
        assert_eq!(rows.len(), 21, "{text}");
        assert_eq!(w.rows(), 21);
        assert!(rows[1].starts_with("0.0500,") && rows[20].starts_with("1.0000,"));
        let cols: Vec<&str> = rows[0].split(',').collect();
        assert_eq!(cols.len(), HEADER.split(',').count());
        assert_eq!(cols[12], "no-reference");
        // head_on: start (0, 0, 1.5), wall face at x = 16.
        let clearance: f32 = cols[8].parse().unwrap();
        assert!((clearance - (16.0 - scenario.filter.r_u)).abs() < 1e-3);
    }
}
