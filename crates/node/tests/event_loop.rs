//! The WaitSet loop with real iceoryx2: wake-ups by events, deadlines,
//! intervals, heartbeats, and a clean exit on SIGTERM/SIGINT (in a child
//! process, so the signal cannot reach the other tests' loops).

use std::time::{Duration, Instant};

use sepf_msgs::{Heartbeat, HeartbeatState, OperatorCommand, TopicId, VehicleState};
use sepf_node::testing::{ChildProcess, TestDomain, CHILD_ENV};
use sepf_node::{EventLoop, Flow, LoopExit, NodeContext};

#[test]
fn a_notification_wakes_the_loop_and_the_sample_is_there() {
    let domain = TestDomain::new("wake");
    let ctx = NodeContext::new(&domain.name, "filter").unwrap();
    let subscriber = ctx.subscriber::<OperatorCommand>().unwrap();
    // The publisher lives on its own thread with its own node (ports are not
    // Send), like another process.
    let name = domain.name.clone();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let publisher_thread = std::thread::spawn(move || {
        let ctx = NodeContext::new(&name, "operator").unwrap();
        let publisher = ctx.publisher::<OperatorCommand>().unwrap();
        ready_rx.recv().unwrap();
        std::thread::sleep(Duration::from_millis(30));
        publisher
            .publish(OperatorCommand {
                v_in: [0.5, 0.0, 0.0],
                ..Default::default()
            })
            .unwrap();
        // Keep the publisher alive until the sample was surely read.
        std::thread::sleep(Duration::from_millis(200));
    });

    let event_loop = EventLoop::new().unwrap();
    let commands = event_loop.attach(&subscriber).unwrap();
    let watchdog = event_loop.attach_interval(Duration::from_secs(3)).unwrap();
    ready_tx.send(()).unwrap();
    let mut got = None;
    let mut watchdog_fired = false;
    let exit = event_loop
        .run(|wake| {
            if wake.fired(&commands) {
                got = subscriber.take_latest().unwrap();
                return Flow::Stop;
            }
            if wake.fired(&watchdog) {
                watchdog_fired = true;
                return Flow::Stop;
            }
            Flow::Continue
        })
        .unwrap();
    assert_eq!(exit, LoopExit::Stopped);
    // Woken by the notification, not by the 3 s watchdog: no tighter
    // wall-clock bound than the watchdog's own.
    assert!(!watchdog_fired, "no wake-up from the notification");
    assert_eq!(got.expect("sample after wake-up").msg.v_in, [0.5, 0.0, 0.0]);
    publisher_thread.join().unwrap();
}

#[test]
fn a_drained_listener_does_not_wake_again() {
    let domain = TestDomain::new("drain");
    let ctx = NodeContext::new(&domain.name, "filter").unwrap();
    let publisher = ctx.publisher::<VehicleState>().unwrap();
    let subscriber = ctx.subscriber::<VehicleState>().unwrap();
    for _ in 0..3 {
        publisher.publish(VehicleState::default()).unwrap();
    }
    let event_loop = EventLoop::new().unwrap();
    let states = event_loop.attach(&subscriber).unwrap();
    let tick = event_loop
        .attach_interval(Duration::from_millis(100))
        .unwrap();
    let (mut state_wakes, mut samples) = (0, 0);
    event_loop
        .run(|wake| {
            if wake.fired(&states) {
                state_wakes += 1;
                samples += subscriber.for_each(|_| {}).unwrap();
            }
            if wake.fired(&tick) {
                return Flow::Stop;
            }
            Flow::Continue
        })
        .unwrap();
    assert_eq!(samples, 3);
    assert_eq!(
        state_wakes, 1,
        "three notifications, one wake-up, then quiet"
    );
}

#[test]
fn a_deadline_reports_a_stale_input_then_recovers() {
    let domain = TestDomain::new("deadline");
    let ctx = NodeContext::new(&domain.name, "filter").unwrap();
    let publisher = ctx.publisher::<OperatorCommand>().unwrap();
    let subscriber = ctx.subscriber::<OperatorCommand>().unwrap();
    let event_loop = EventLoop::new().unwrap();
    let commands = event_loop
        .attach_deadline(&subscriber, Duration::from_millis(40))
        .unwrap();
    let started = Instant::now();
    let mut missed = 0;
    let mut received = 0;
    event_loop
        .run(|wake| {
            if wake.missed_deadline(&commands) {
                missed += 1;
                assert!(started.elapsed() >= Duration::from_millis(35));
                if missed == 2 {
                    // Now the input comes back.
                    publisher.publish(OperatorCommand::default()).unwrap();
                }
            }
            if wake.fired(&commands) {
                received += subscriber.for_each(|_| {}).unwrap();
                return Flow::Stop;
            }
            Flow::Continue
        })
        .unwrap();
    assert_eq!(missed, 2);
    assert_eq!(received, 1);
    assert!(started.elapsed() >= Duration::from_millis(75));
}

#[test]
fn an_interval_ticks_at_its_rate() {
    let event_loop = EventLoop::new().unwrap();
    let tick = event_loop
        .attach_interval(Duration::from_millis(20))
        .unwrap();
    let started = Instant::now();
    let mut ticks = 0;
    event_loop
        .run(|wake| {
            if wake.fired(&tick) {
                ticks += 1;
            }
            if ticks == 5 {
                Flow::Stop
            } else {
                Flow::Continue
            }
        })
        .unwrap();
    let elapsed = started.elapsed();
    // Never early (a loaded machine can only make it late, which is not
    // asserted: ending at all shows the interval keeps firing).
    assert!(elapsed >= Duration::from_millis(95), "{elapsed:?}");
    assert!(event_loop.loop_count() >= 5);
}

#[test]
fn heartbeats_come_from_the_loop_with_state_and_loss() {
    let domain = TestDomain::new("beat");
    let ctx = NodeContext::new(&domain.name, "filter").unwrap();
    let supervisor = NodeContext::new(&domain.name, "supervisor").unwrap();
    let beats = supervisor.subscriber::<Heartbeat>().unwrap();
    let commands_pub = supervisor.publisher::<OperatorCommand>().unwrap();
    let commands = ctx.subscriber::<OperatorCommand>().unwrap();
    // seq 0, then a gap of 2.
    commands_pub.publish(OperatorCommand::default()).unwrap();
    commands.take_latest().unwrap();
    for _ in 0..3 {
        commands_pub.publish(OperatorCommand::default()).unwrap();
    }
    let _ = commands.receive().unwrap(); // seq 1, in order
    let _ = commands.take_latest().unwrap(); // seq 2, 3

    let event_loop = EventLoop::with_heartbeat(&ctx, Duration::from_millis(20)).unwrap();
    event_loop.track(&commands);
    let tick = event_loop
        .attach_interval(Duration::from_millis(10))
        .unwrap();
    // Driven by what the beats say, not by time: ready once a `Starting`
    // beat has arrived, stop once a `Ready` one has.
    let mut all: Vec<Heartbeat> = Vec::new();
    let mut ticks = 0u32;
    event_loop
        .run(|wake| {
            if wake.fired(&tick) {
                ticks += 1;
                beats.for_each(|r| all.push(r.msg)).unwrap();
                let seen = |s| all.iter().any(|b| b.state() == Ok(s));
                if seen(HeartbeatState::Starting) {
                    event_loop.set_ready();
                }
                if seen(HeartbeatState::Ready) {
                    return Flow::Stop;
                }
                // Only so that a loop that never beats fails instead of hanging.
                assert!(ticks < 1000, "no Starting then Ready beat: {all:?}");
            }
            Flow::Continue
        })
        .unwrap();
    // The beat the loop sends as it stops.
    beats.for_each(|r| all.push(r.msg)).unwrap();
    let first = all.first().unwrap();
    let last = all.last().unwrap();
    assert_eq!(first.state(), Ok(HeartbeatState::Starting));
    assert!(all.iter().any(|b| b.state() == Ok(HeartbeatState::Ready)));
    assert_eq!(last.state(), Ok(HeartbeatState::Stopping));
    assert_eq!(last.process_id_str(), Some("filter"));
    assert_eq!(last.pid, std::process::id());
    assert!(last.loop_count > first.loop_count);
    let slot = TopicId::OperatorCommand.index();
    assert_eq!(last.received[slot], 4);
    assert_eq!(last.lost[slot], 0);
    assert!(all.windows(2).all(|w| w[1].seq == w[0].seq + 1));
    assert!(all
        .windows(2)
        .all(|w| w[1].stamp_taken_ns > w[0].stamp_taken_ns));
}

/// Not a test on its own: the body of the child process the signal tests
/// start (run only with `--ignored` and the env var set).
#[test]
#[ignore = "child process body of the signal tests"]
fn child_waits_in_the_loop_until_signalled() {
    let Ok(domain) = std::env::var(CHILD_ENV) else {
        return;
    };
    let ctx = NodeContext::new(&domain, "child").unwrap();
    let subscriber = ctx.subscriber::<OperatorCommand>().unwrap();
    let event_loop = EventLoop::with_heartbeat(&ctx, Duration::from_millis(50)).unwrap();
    let _commands = event_loop.attach(&subscriber).unwrap();
    println!("CHILD READY");
    let exit = event_loop.run(|_| Flow::Continue).unwrap();
    println!("CHILD EXIT {exit:?}");
}

fn signal_ends_child_cleanly(signal: i32) {
    let domain = TestDomain::new("signal");
    let child = ChildProcess::spawn("child_waits_in_the_loop_until_signalled", &domain);
    child.wait_for_line("CHILD READY");
    // It prints READY right before entering the loop; give it a moment to be
    // blocked in the WaitSet (a signal just before is remembered anyway).
    std::thread::sleep(Duration::from_millis(100));
    child.signal(signal);
    let (status, out) = child.wait();
    assert!(status.success(), "child status {status:?}, output:\n{out}");
    assert!(out.contains("CHILD EXIT TerminationRequested"), "{out}");
    domain.assert_clean_then_sweep();
}

#[test]
fn sigterm_ends_the_loop_cleanly_and_leaves_no_files() {
    signal_ends_child_cleanly(libc::SIGTERM);
}

#[test]
fn sigint_ends_the_loop_cleanly_and_leaves_no_files() {
    signal_ends_child_cleanly(libc::SIGINT);
}
