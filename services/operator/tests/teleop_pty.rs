//! The real `sepf-operator --source keyboard` in a pseudo-terminal, under a
//! fresh iceoryx2 domain: key bytes written into the PTY come out as
//! `operator/command` samples with the right `v_in` and deadman; without
//! keys the command drops to `v_in = 0`, deadman released, within the
//! filter's command timeout; the screen (parsed with `vt100`) shows the
//! vehicle marker, the filter's diagnostics and the latency from the fake
//! `filter/reference` / `sensor/points` / `vehicle/state` this test
//! publishes; Esc and SIGTERM both exit 0 with the terminal restored.

use std::io::{Read, Write};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::os::unix::process::CommandExt;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use sepf_msgs::{
    monotonic_ns, CloudHeader, OperatorCommand, Point, ReferenceStatus, VehicleState,
    VelocityReference,
};
use sepf_node::{remove_domain_leftovers, NodeContext};

const ROWS: u16 = 32;
const COLS: u16 = 110;

struct Domain(String);

impl Drop for Domain {
    fn drop(&mut self) {
        let _ = remove_domain_leftovers(&self.0);
    }
}

fn fresh_domain(tag: &str) -> Domain {
    Domain(format!(
        "sepft_{tag}_{:08x}",
        rand::random::<u32>() ^ std::process::id()
    ))
}

/// A pseudo-terminal with the operator on its slave side.
struct Pty {
    child: Child,
    writer: std::fs::File,
    master: OwnedFd,
    screen: Arc<Mutex<Vec<u8>>>,
    log: std::path::PathBuf,
    _dir: tempfile::TempDir,
}

impl Pty {
    fn spawn(domain: &str, extra: &[&str]) -> Pty {
        let mut master: libc::c_int = -1;
        let mut slave: libc::c_int = -1;
        let ws = libc::winsize {
            ws_row: ROWS,
            ws_col: COLS,
            ws_xpixel: 0,
            ws_ypixel: 0,
        };
        // SAFETY: openpty writes two fds into the locals; the winsize is
        // fully initialised; no name buffer, default termios.
        let rc = unsafe {
            libc::openpty(
                &mut master,
                &mut slave,
                std::ptr::null_mut(),
                std::ptr::null(),
                &ws,
            )
        };
        assert_eq!(rc, 0, "openpty: {}", std::io::Error::last_os_error());
        // SAFETY: both fds were just returned by openpty and are ours.
        let (master, slave) =
            unsafe { (OwnedFd::from_raw_fd(master), OwnedFd::from_raw_fd(slave)) };
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("operator.log");
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_sepf-operator"));
        cmd.args(["--domain", domain, "--id", "op_pty", "--source", "keyboard"])
            .args(["--rate-hz", "50"])
            .args(extra)
            .env("TERM", "xterm-256color")
            .stdin(Stdio::from(slave.try_clone().unwrap()))
            .stdout(Stdio::from(slave.try_clone().unwrap()))
            .stderr(Stdio::from(std::fs::File::create(&log).unwrap()));
        // SAFETY: setsid and ioctl(TIOCSCTTY) are async-signal-safe; they
        // make the PTY the child's controlling terminal, as a terminal
        // emulator does.
        unsafe {
            cmd.pre_exec(|| {
                libc::setsid();
                libc::ioctl(0, libc::TIOCSCTTY, 0);
                Ok(())
            });
        }
        let child = cmd.spawn().unwrap();
        drop(slave);
        let screen = Arc::new(Mutex::new(Vec::new()));
        let sink = Arc::clone(&screen);
        let mut reader = std::fs::File::from(master.try_clone().unwrap());
        let mut answer = std::fs::File::from(master.try_clone().unwrap());
        std::thread::spawn(move || {
            let mut buf = [0u8; 8192];
            let mut tail: Vec<u8> = Vec::new();
            loop {
                match reader.read(&mut buf) {
                    Ok(0) | Err(_) => break,
                    Ok(n) => {
                        // Answer the primary device attributes query as a
                        // terminal without the kitty protocol would (the
                        // keyboard-enhancement probe asks for both).
                        tail.extend_from_slice(&buf[..n]);
                        if let Some(i) = find(&tail, b"\x1b[c") {
                            let _ = answer.write_all(b"\x1b[?62;22c");
                            tail.drain(..i + 3);
                        }
                        if tail.len() > 16 {
                            tail.drain(..tail.len() - 16);
                        }
                        sink.lock().unwrap().extend_from_slice(&buf[..n]);
                    }
                }
            }
        });
        let writer = std::fs::File::from(master.try_clone().unwrap());
        Pty {
            child,
            writer,
            master,
            screen,
            log,
            _dir: dir,
        }
    }

    fn keys(&mut self, bytes: &[u8]) {
        self.writer.write_all(bytes).unwrap();
        self.writer.flush().unwrap();
    }

    fn bytes(&self) -> Vec<u8> {
        self.screen.lock().unwrap().clone()
    }

    fn contents(&self) -> String {
        let mut p = vt100::Parser::new(ROWS, COLS, 0);
        p.process(&self.bytes());
        p.screen().contents()
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    fn wait_exit(&mut self, within: Duration) -> i32 {
        let start = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status.code().unwrap_or(-1);
            }
            if start.elapsed() > within {
                let _ = self.child.kill();
                panic!("operator did not exit; log:\n{}", self.log());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The slave's termios, through the master (they share it on Linux).
    fn termios(&self) -> libc::termios {
        // SAFETY: tcgetattr fills a zeroed termios for a valid fd.
        unsafe {
            let mut t: libc::termios = std::mem::zeroed();
            assert_eq!(libc::tcgetattr(self.master.as_raw_fd(), &mut t), 0);
            t
        }
    }
}

impl Drop for Pty {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

/// Fake peers: a cloud with a wall 1.5 m ahead, a state, and a reference
/// with known diagnostics whose cloud stamp is 3 ms before it is sent.
struct Peers {
    _ctx: NodeContext,
    commands: sepf_node::Subscriber<OperatorCommand>,
    states: sepf_node::Publisher<VehicleState>,
    clouds: sepf_node::CloudPublisher,
    refs: sepf_node::Publisher<VelocityReference>,
    wall: Vec<Point>,
}

impl Peers {
    fn new(domain: &str) -> Peers {
        let ctx = NodeContext::new(domain, "peers").unwrap();
        let commands = ctx.subscriber::<OperatorCommand>().unwrap();
        let states = ctx.publisher::<VehicleState>().unwrap();
        let clouds = ctx.cloud_publisher(1000).unwrap();
        let refs = ctx.publisher::<VelocityReference>().unwrap();
        let wall = (0..200)
            .map(|i| Point::new(1.5, -2.0 + i as f32 * 0.02, 0.0))
            .collect();
        Peers {
            _ctx: ctx,
            commands,
            states,
            clouds,
            refs,
            wall,
        }
    }

    fn publish(&self) {
        let now = monotonic_ns();
        let cloud_stamp = now.saturating_sub(3_000_000);
        let seq = self.clouds.next_seq();
        let header = CloudHeader {
            stamp_taken_ns: cloud_stamp,
            num_points: self.wall.len() as u32,
            ..Default::default()
        };
        self.clouds.publish_from_slice(header, &self.wall).unwrap();
        self.states
            .publish(VehicleState {
                stamp_taken_ns: now,
                position: [1.0, 2.0, 1.5],
                orientation: [0.0, 0.0, 0.0, 1.0],
                velocity_body: [0.3, 0.0, 0.0],
                clearance_m: 1.2,
                reference_seq: sepf_msgs::NO_SEQ,
                ..Default::default()
            })
            .unwrap();
        self.refs
            .publish(VelocityReference {
                stamp_taken_ns: now,
                cloud_seq: seq,
                cloud_stamp_taken_ns: cloud_stamp,
                command_seq: sepf_msgs::NO_SEQ,
                state_seq: sepf_msgs::NO_SEQ,
                v_ref: [0.4, 0.0, 0.0],
                v_ca: [0.6, 0.0, 0.0],
                v_in: [1.0, 0.0, 0.0],
                status: ReferenceStatus::Ok as u32,
                points_used: 200,
                points_skipped: 7,
                nearest_distance_m: 1.5,
                ..Default::default()
            })
            .unwrap();
    }

    /// Commands received since the last call, with their arrival times.
    fn drain(&self, out: &mut Vec<(Instant, OperatorCommand)>) {
        self.commands
            .for_each(|r| out.push((Instant::now(), r.msg)))
            .unwrap();
    }
}

/// Runs `for_` while publishing the peers every 40 ms and, when `key` is
/// set, writing it every 30 ms (a terminal's key repeat); returns the
/// commands seen.
fn drive(
    pty: &mut Pty,
    peers: &Peers,
    key: Option<&[u8]>,
    for_: Duration,
) -> Vec<(Instant, OperatorCommand)> {
    let mut got = Vec::new();
    let start = Instant::now();
    let mut next_key = start;
    let mut next_pub = start;
    while start.elapsed() < for_ {
        let now = Instant::now();
        if let Some(k) = key {
            if now >= next_key {
                pty.keys(k);
                next_key += Duration::from_millis(30);
            }
        }
        if now >= next_pub {
            peers.publish();
            next_pub += Duration::from_millis(40);
        }
        peers.drain(&mut got);
        std::thread::sleep(Duration::from_millis(5));
    }
    got
}

/// Like [`drive`], until `enough` holds for the commands seen (what
/// happened, not a span of wall clock; gives up after 30 s).
fn drive_until(
    pty: &mut Pty,
    peers: &Peers,
    key: Option<&[u8]>,
    mut enough: impl FnMut(&[(Instant, OperatorCommand)]) -> bool,
) -> Vec<(Instant, OperatorCommand)> {
    let give_up = Instant::now() + Duration::from_secs(30);
    let mut got = Vec::new();
    while !enough(&got) {
        assert!(
            Instant::now() < give_up,
            "not there after 30 s: {} commands\n--- log:\n{}",
            got.len(),
            pty.log()
        );
        got.extend(drive(pty, peers, key, Duration::from_millis(30)));
    }
    got
}

fn wait_screen(pty: &mut Pty, peers: &Peers, what: &[&str], within: Duration) -> String {
    let start = Instant::now();
    loop {
        drive(pty, peers, None, Duration::from_millis(100));
        let screen = pty.contents();
        if what.iter().all(|w| screen.contains(w)) {
            return screen;
        }
        if start.elapsed() > within {
            panic!(
                "screen never showed {what:?}:\n{screen}\n--- log:\n{}",
                pty.log()
            );
        }
    }
}

fn v(c: &OperatorCommand) -> [f32; 3] {
    c.v_in
}

fn close(a: [f32; 3], b: [f32; 3]) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-4)
}

#[test]
fn keys_in_commands_out_deadman_and_the_live_view() {
    let domain = fresh_domain("pty");
    let peers = Peers::new(&domain.0);
    let mut pty = Pty::spawn(&domain.0, &[]);

    // The view draws the vehicle, the filter's diagnostics and the latency.
    let screen = wait_screen(
        &mut pty,
        &peers,
        &[
            "▲",
            "filter ok",
            "nearest 1.50 m",
            "points 200 used, 7 skipped",
            "latency ",
            "deadman released",
            "vehicle (1.00, 2.00, 1.50)",
        ],
        Duration::from_secs(15),
    );
    eprintln!("--- screen at rest:\n{screen}");
    assert!(!screen.contains("latency -"), "{screen}");

    // At rest: released commands keep coming (eight of them, however long
    // that takes on this machine).
    let rest = drive_until(&mut pty, &peers, None, |got| got.len() >= 8);
    assert!(rest.iter().all(|(_, c)| !c.is_valid() && v(c) == [0.0; 3]));

    // W repeated like a held key: forward at 1 m/s, deadman held, on every
    // command from the first held one on (40 of them).
    let is_held = |c: &OperatorCommand| c.is_valid();
    let held = drive_until(&mut pty, &peers, Some(b"w"), |got| {
        got.iter().skip_while(|(_, c)| !is_held(c)).count() >= 40
    });
    let after_first: Vec<_> = held.iter().skip_while(|(_, c)| !is_held(c)).collect();
    for (_, c) in &after_first {
        assert!(c.is_valid(), "{c:?}");
        assert!(close(v(c), [1.0, 0.0, 0.0]), "{c:?}");
    }
    let screen = pty.contents();
    assert!(screen.contains("deadman HELD"), "{screen}");
    assert!(screen.contains("keys W"), "{screen}");
    assert!(screen.contains("v_in ( 1.00, 0.00, 0.00)"), "{screen}");
    eprintln!("--- screen flying forward:\n{screen}");

    // Let go: v_in = 0, deadman released (then ten more commands).
    let released = |c: &OperatorCommand| !c.is_valid() && v(c) == [0.0; 3];
    let after = drive_until(&mut pty, &peers, None, |got| {
        got.iter().skip_while(|(_, c)| !released(c)).count() >= 10
    });
    // The release comes and stays. How soon (`repeat_hold` after the last
    // key the operator read) is the keyboard unit tests' job, on a clock
    // they control: here the pty and the scheduler add delays.
    let first_zero = after
        .iter()
        .position(|(_, c)| !c.is_valid() && v(c) == [0.0; 3])
        .expect("released command");
    assert!(
        after[first_zero..].iter().all(|(_, c)| !c.is_valid()),
        "held again without a key: {after:?}"
    );
    let last = after.last().unwrap().1;
    assert!(!last.is_valid() && v(&last) == [0.0; 3], "{last:?}");

    // One speed step up, then left (the left arrow key): 1.25 m/s to +y.
    pty.keys(b"+");
    let left = drive(
        &mut pty,
        &peers,
        Some(b"\x1b[D"),
        Duration::from_millis(800),
    );
    let c = left.last().unwrap().1;
    assert!(c.is_valid() && close(v(&c), [0.0, 1.25, 0.0]), "{c:?}");
    drive(&mut pty, &peers, None, Duration::from_millis(600));

    // A tap of E: yaw clockwise for at most the initial hold, then released.
    pty.keys(b"e");
    let tap = drive(&mut pty, &peers, None, Duration::from_millis(1000));
    let yawing: Vec<_> = tap.iter().filter(|(_, c)| c.yaw_rate < 0.0).collect();
    assert!(!yawing.is_empty());
    assert!(yawing
        .iter()
        .all(|(_, c)| c.is_valid() && (c.yaw_rate + 45f32.to_radians()).abs() < 1e-5));
    // One press holds for `hold` (450 ms) on the operator's own clock: the
    // stamp of each command is the time its key state was judged at, so the
    // yawing commands span at most `hold`, however late they were delivered.
    let span_ns = yawing.last().unwrap().1.stamp_taken_ns - yawing[0].1.stamp_taken_ns;
    assert!(span_ns <= 450_000_000, "{span_ns} ns");
    assert!(!tap.last().unwrap().1.is_valid());

    // Esc: exit 0, terminal restored (alternate screen left, cooked mode).
    pty.keys(b"\x1b");
    let code = pty.wait_exit(Duration::from_secs(5));
    assert_eq!(code, 0, "log:\n{}", pty.log());
    let bytes = pty.bytes();
    assert!(find(&bytes, b"\x1b[?1049h").is_some());
    assert!(find(&bytes, b"\x1b[?1049l").is_some());
    let t = pty.termios();
    assert!(t.c_lflag & libc::ICANON != 0 && t.c_lflag & libc::ECHO != 0);
    let log = pty.log();
    assert!(log.contains("the pilot quit"), "{log}");
    assert!(log.contains("v_in [1.000, 0.000, 0.000]"), "{log}");
}

#[test]
fn sigterm_restores_the_terminal_and_exits_0() {
    let domain = fresh_domain("ptyterm");
    let peers = Peers::new(&domain.0);
    let mut pty = Pty::spawn(&domain.0, &["--keys", "legacy"]);
    wait_screen(
        &mut pty,
        &peers,
        &["▲", "filter ok"],
        Duration::from_secs(15),
    );
    let raw = pty.termios();
    assert_eq!(raw.c_lflag & libc::ICANON, 0, "raw mode while running");
    // SAFETY: signalling our own child.
    unsafe {
        libc::kill(pty.child.id() as libc::pid_t, libc::SIGTERM);
    }
    let code = pty.wait_exit(Duration::from_secs(5));
    assert_eq!(code, 0, "log:\n{}", pty.log());
    assert!(find(&pty.bytes(), b"\x1b[?1049l").is_some());
    let t = pty.termios();
    assert!(t.c_lflag & libc::ICANON != 0 && t.c_lflag & libc::ECHO != 0);
}

#[test]
fn without_a_terminal_the_keyboard_source_is_refused() {
    let domain = fresh_domain("ptyno");
    let out = Command::new(env!("CARGO_BIN_EXE_sepf-operator"))
        .args(["--domain", &domain.0, "--source", "keyboard"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--source keyboard: stdout is not a terminal"),
        "{err}"
    );
    assert!(err.contains("tty = true"), "{err}");
}
