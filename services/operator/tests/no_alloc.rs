//! The operator's publishing cycle allocates nothing of its own: the real
//! loop body ([`OperatorLoop::on_tick`]: poll the source, build the
//! `OperatorCommand`, publish) on a real iceoryx2 port, in this process,
//! with a counting global allocator. Only the loop body is counted (not the
//! test's own reading of the commands).
//!
//! The one allocation left per published command is iceoryx2's: its
//! `Publisher::loan_uninit` (0.10) boxes the sample's shared state (an `Rc`
//! of 48 bytes) for every loan, freed when the sample is sent. Counted for
//! the script source and for the gamepad source over a stand-in for its
//! device reader (which, like the gilrs one, hands out the pad's name
//! without allocating it again). Not counted here: the keyboard source's
//! terminal reads (crossterm; a test has no terminal) and the live view's
//! redraw, which allocates at its 20 Hz (`docs/architecture.md`).

use std::rc::Rc;

use sepf_msgs::OperatorCommand;
use sepf_node::alloc_counter::{allocations_in, assert_installed, CountingAllocator};
use sepf_node::testing::TestDomain;
use sepf_node::NodeContext;
use sepf_operator_service::command::InputFlow;
use sepf_operator_service::gamepad::{
    GamepadMap, GamepadSource, PadAxis, PadButton, PadInput, PadReading,
};
use sepf_operator_service::{CommandSource, OperatorLoop, ScriptSource};
use sepf_scenarios::CommandSegment;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// Counted cycles.
const CYCLES: u64 = 200;

/// `CYCLES` counted publishing ticks of `source` (after a warm-up, whose
/// first tick logs the first command). Returns the allocations counted and
/// the commands received.
fn count_ticks(tag: &str, source: &mut dyn CommandSource) -> (u64, Vec<OperatorCommand>) {
    let domain = TestDomain::new(tag);
    let ctx = NodeContext::new(&domain.name, "operator").unwrap();
    let publisher = ctx.publisher::<OperatorCommand>().unwrap();
    let peer = NodeContext::new(&domain.name, "peer").unwrap();
    let commands = peer.subscriber::<OperatorCommand>().unwrap();

    let mut operator = OperatorLoop::new(&ctx, publisher, source, None).unwrap();
    operator.start();
    let mut received = Vec::new();
    let mut cycle = |operator: &mut OperatorLoop<'_>, counted: bool| {
        let (flow, n) = if counted {
            allocations_in(|| operator.on_tick().unwrap())
        } else {
            (operator.on_tick().unwrap(), 0)
        };
        assert_eq!(flow, InputFlow::Continue);
        // Drain the commands so the subscriber's buffer never fills.
        commands.for_each(|c| received.push(c.msg)).unwrap();
        n
    };
    for _ in 0..20 {
        cycle(&mut operator, false);
    }
    let published_before = operator.published();
    let changes_before = operator.changes();
    let total: u64 = (0..CYCLES).map(|_| cycle(&mut operator, true)).sum();
    assert_eq!(
        operator.published() - published_before,
        CYCLES,
        "one command per tick"
    );
    assert_eq!(
        operator.changes(),
        changes_before,
        "the command stays the same"
    );
    (total, received)
}

#[test]
fn a_script_tick_allocates_nothing_but_the_iceoryx2_loan() {
    assert_installed();
    // One segment for an hour: the command does not change (a change is
    // logged, a line per change) while the ticks are counted.
    let mut script = ScriptSource::new(
        vec![CommandSegment {
            from_s: 0.0,
            v: [1.0, 0.5, 0.0],
            yaw_rate_dps: 10.0,
        }],
        3600.0,
        false,
    )
    .unwrap();
    let (total, received) = count_ticks("opalloc", &mut script);
    assert_eq!(received.len() as u64, 20 + CYCLES);
    assert!(received
        .iter()
        .all(|c| c.is_valid() && c.v_in == [1.0, 0.5, 0.0]));
    assert_eq!(
        total, CYCLES,
        "allocations in {CYCLES} ticks: only iceoryx2's one per loan"
    );
}

#[test]
fn a_gamepad_tick_allocates_nothing_but_the_iceoryx2_loan() {
    assert_installed();
    // The reader's pad: connected, deadman held, left stick forward.
    let name: Rc<str> = Rc::from("Xbox 360 Controller");
    let input = PadInput::default()
        .with_button(PadButton::Lb, 1.0)
        .with_axis(PadAxis::LeftY, 1.0);
    let mut pad = GamepadSource::new(GamepadMap::default(), move || PadReading::Connected {
        name: Rc::clone(&name),
        input,
    });
    let (total, received) = count_ticks("padalloc", &mut pad);
    assert_eq!(pad.connected(), Some("Xbox 360 Controller"));
    assert!(received.iter().all(|c| c.is_valid() && c.v_in[0] > 1.0));
    assert_eq!(
        total, CYCLES,
        "allocations in {CYCLES} ticks: only iceoryx2's one per loan"
    );
}
