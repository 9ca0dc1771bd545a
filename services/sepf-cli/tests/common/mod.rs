//! What the `sepf` command-line tests share: where the repository is,
//! running a command that must succeed, and a recording's clouds read from
//! their contract bytes by hand (independently of the code under test).

use std::path::{Path, PathBuf};
use std::process::Command;

/// The repository root (examples, deploy files, the test venv live there).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .canonicalize()
        .expect("repository root")
}

/// Runs `cmd`, panicking with `what`, the status and both outputs unless it
/// succeeds; its stdout.
pub fn run_ok(cmd: &mut Command, what: &str) -> String {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("{what}: cannot run {cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{what} failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Every cloud of the recording at `file` from its contract bytes (header:
/// seq at 0, num_points at 24; points from byte 40, f32 x, y, z): seq and
/// points, in file order, up to the cut of a killed recording.
#[allow(dead_code)] // Not every test file of this crate reads clouds.
pub fn contract_clouds(file: &Path) -> Vec<(u64, Vec<[f32; 3]>)> {
    let bytes = std::fs::read(file).unwrap();
    let options = mcap::read::Options::IgnoreEndMagic.into();
    let mut out = Vec::new();
    for message in mcap::MessageStream::new_with_options(&bytes, options).unwrap() {
        let Ok(message) = message else { break };
        if message.channel.topic == "sensor/points" {
            let seq = u64::from_le_bytes(message.data[0..8].try_into().unwrap());
            let n = u32::from_le_bytes(message.data[24..28].try_into().unwrap()) as usize;
            let f = |at: usize| f32::from_le_bytes(message.data[at..at + 4].try_into().unwrap());
            let points = (0..n)
                .map(|i| [0, 4, 8].map(|o| f(40 + 12 * i + o)))
                .collect();
            out.push((seq, points));
        }
    }
    out
}
