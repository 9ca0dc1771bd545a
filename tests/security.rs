//! Security across real processes: while the demo stack runs, every file of
//! its domain is owner-only (directories: owner, plus listing by the
//! owner's group), and a second Unix user can neither open the files nor
//! open or publish to any topic; the same probe run as the stack's own user
//! does open them (so the probe can see access when there is some).
//!
//! The second user is `sepf-probe`, created here if missing (`useradd`, as
//! root). Without root or `useradd` the test fails and says why: it cannot
//! check what it is for.

use sepf_system_tests as common;

use common::{Domain, LiveUp};
use serde_json::Value;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::os::unix::process::CommandExt;
use std::time::Duration;

const PROBE_USER: &str = "sepf-probe";

/// uid and gid of the probe user, created if missing.
fn probe_user() -> (u32, u32) {
    let lookup = || -> Option<(u32, u32)> {
        let out = std::process::Command::new("id")
            .args(["-u", PROBE_USER])
            .output()
            .ok()?;
        let uid = String::from_utf8_lossy(&out.stdout).trim().parse().ok()?;
        let out = std::process::Command::new("id")
            .args(["-g", PROBE_USER])
            .output()
            .ok()?;
        let gid = String::from_utf8_lossy(&out.stdout).trim().parse().ok()?;
        Some((uid, gid))
    };
    if let Some(ids) = lookup() {
        return ids;
    }
    let made = std::process::Command::new("useradd")
        .args([
            "--system",
            "--no-create-home",
            "--shell",
            "/usr/sbin/nologin",
            "--user-group",
            PROBE_USER,
        ])
        .output();
    match (made, lookup()) {
        (_, Some(ids)) => ids,
        (Ok(out), None) => panic!(
            "SECURITY TEST CANNOT RUN: no user `{PROBE_USER}` and `useradd` failed ({}): {}. \
             Run the test as root or create the user.",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        ),
        (Err(e), None) => panic!(
            "SECURITY TEST CANNOT RUN: no user `{PROBE_USER}` and `useradd` cannot run: {e}. \
             Run the test as root or create the user."
        ),
    }
}

/// `sepf-fault-fixture probe` as `uid:gid` (or as ourselves).
fn probe(domain: &Domain, as_user: Option<(u32, u32)>) -> (i32, Value, String) {
    let mut cmd = common::fault_fixture(common::fault_fixture_bin!());
    cmd.args(["--domain", &domain.name, "--id", "probe", "probe"])
        .env("HOME", "/tmp")
        .current_dir("/");
    if let Some((uid, gid)) = as_user {
        // SAFETY: only async-signal-safe calls between fork and exec.
        unsafe {
            cmd.pre_exec(move || {
                if libc::setgroups(0, std::ptr::null()) != 0
                    || libc::setgid(gid) != 0
                    || libc::setuid(uid) != 0
                {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
    }
    let out = cmd.output().expect("run the probe");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let doc = serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim())
        .unwrap_or_else(|e| panic!("probe output ({e}):\n{stderr}"));
    (out.status.code().unwrap_or(-1), doc, stderr)
}

#[test]
fn another_user_cannot_open_or_publish_and_files_are_owner_only() {
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    assert_eq!(
        me, 0,
        "SECURITY TEST CANNOT RUN: it needs root to create `{PROBE_USER}` and switch to it"
    );
    let attacker = probe_user();
    assert_ne!(attacker.0, me);

    let dir = tempfile::tempdir().unwrap();
    let domain = Domain::new("sec");
    let report = dir.path().join("report");
    let mut up = LiveUp::spawn(None, &domain, &report, &["--duration", "120"]);
    assert!(
        up.wait_ready(
            &["dynamics", "sensor", "filter", "operator"],
            Duration::from_secs(60)
        ),
        "{}",
        up.log()
    );
    std::thread::sleep(Duration::from_millis(500));

    // Owner-only files; directories owner plus group listing, never others.
    let files = domain.leftovers();
    assert!(files.len() > 20, "the stack's files: {files:?}");
    let mut loose = Vec::new();
    for p in &files {
        let Ok(meta) = std::fs::symlink_metadata(p) else {
            continue;
        };
        let mode = meta.permissions().mode() & 0o7777;
        let bad = if meta.is_dir() {
            mode & 0o027 != 0
        } else {
            mode & 0o077 != 0
        };
        if bad || meta.uid() != me {
            loose.push(format!("{} {:o} uid {}", p.display(), mode, meta.uid()));
        }
    }
    assert!(loose.is_empty(), "not owner-only:\n{}", loose.join("\n"));

    // The other user: nothing opens.
    let (code, doc, err) = probe(&domain, Some(attacker));
    assert_eq!(doc["uid"], attacker.0, "{doc}");
    assert!(
        doc["files"]["found"].as_u64().unwrap() > 0,
        "the probe saw the domain's shared memory names: {doc}"
    );
    assert_eq!(doc["anything_opened"], false, "{doc}\n{err}");
    assert_eq!(code, 0, "{doc}\n{err}");

    // The stack's own user: the same probe opens everything (the control).
    let (code, doc, err) = probe(&domain, None);
    assert_eq!(doc["anything_opened"], true, "{doc}\n{err}");
    assert_eq!(doc["node"], "created", "{doc}");
    assert_eq!(
        doc["topics"]["filter/reference"]["subscribe"], "opened",
        "{doc}"
    );
    assert_eq!(code, 1);

    // The stack did not notice either probe.
    let code = up.stop();
    let log = up.log();
    assert_eq!(code, 0, "{log}");
    let s = up.summary();
    for id in ["dynamics", "sensor", "filter", "operator"] {
        assert_eq!(s["restarts"][id], 0, "{s}");
    }
    assert_eq!(s["collisions"], 0, "{s}");
    up.assert_no_survivor();
    drop(up);
    domain.assert_nothing_left();
}
