//! Fault injection that injects what it names and checks the outcome the protocol allows:
//! short delays in real time, corruption that the decoder or the plausibility check must catch,
//! and a bus that never comes back from bus-off.

mod common;

use std::sync::atomic::Ordering;

use common::{drain, free_driver, free_driver_with, sim_config};
use leg_driver::can::mock::Faults;
use leg_driver::driver::ExitReason;
use leg_driver::record::{Mode, fault};

#[test]
fn short_reply_delays_in_real_time_arrive_late_and_are_survived() {
    // Real time, so a reply held back past the tick arrives in the next one. A 30 ms watchdog
    // keeps OS stalls of a busy test machine out of it; the delays are much shorter.
    let mut cfg = sim_config("");
    cfg.file.watchdog.motor_timeout = leg_driver::units::Seconds::si(0.03);
    let (mut d, sim, mut rx) = free_driver_with(cfg, 1.5, false);
    assert!(d.run_ticks(300).is_none());
    let c = &sim.control.b_to_a;
    c.delay_us.store(1500, Ordering::Relaxed);
    Faults::set(&c.delay_ppm, 0.1);
    let exit = d.run();
    assert_eq!(exit, ExitReason::Finished, "{}", d.stats().report());
    assert!(c.delayed.load(Ordering::Relaxed) > 50, "delays injected");
    let recs = drain(&mut rx);
    let late = recs
        .iter()
        .skip(300)
        .filter(|r| r.mode == Mode::Running)
        .filter(|r| r.replies.contains(&0) || r.faults & fault::EXTRA_REPLY != 0)
        .count();
    assert!(late > 10, "{late} ticks saw a missing or late reply");
    assert!(recs.iter().all(|r| r.faults & fault::LATCHING == 0));
}

/// Run with every reply's bits in `mask` corrupted at `fraction`; returns (corrupted frames,
/// ticks that flagged `bits`, largest step of a logged joint angle between ticks).
fn corrupt_replies(mask: u64, fraction: f64, bits: u32) -> (u64, usize, f64) {
    let (mut d, sim, mut rx) = free_driver(sim_config(""), 1.0);
    assert!(d.run_ticks(300).is_none());
    let c = &sim.control.b_to_a;
    c.corrupt_bits.store(mask, Ordering::Relaxed);
    Faults::set(&c.corrupt_ppm, fraction);
    let exit = d.run();
    assert_eq!(exit, ExitReason::Finished, "{}", d.stats().report());
    let recs = drain(&mut rx);
    let flagged = recs.iter().filter(|r| r.faults & bits != 0).count();
    let step = recs
        .windows(2)
        .filter(|w| w[0].mode == Mode::Running && w[1].mode == Mode::Running)
        .map(|w| {
            (w[1].q[0] - w[0].q[0])
                .abs()
                .max((w[1].q[1] - w[0].q[1]).abs())
        })
        .fold(0.0, f64::max);
    (c.corrupted.load(Ordering::Relaxed), flagged, step)
}

#[test]
fn corrupted_high_position_bits_are_rejected_as_implausible() {
    // MIT reply byte 1 is the position's high byte: its top bit is half the range (12.5 rad).
    let (corrupted, flagged, step) = corrupt_replies(1 << 15, 0.03, fault::IMPLAUSIBLE);
    assert!(corrupted > 20, "{corrupted}");
    // Every such reply is caught (two in one tick count once); none reaches the state.
    assert!(2 * flagged as u64 >= corrupted, "{flagged} of {corrupted}");
    assert!(step < 0.05, "a corrupted angle was used: step {step} rad");
}

#[test]
fn corrupted_motor_ids_are_rejected_as_wrong_ids() {
    // MIT reply byte 0 is the motor id: one flipped bit never turns 1 into 2 or back.
    let (corrupted, flagged, _) = corrupt_replies(0xFF, 0.03, fault::WRONG_ID);
    assert!(corrupted > 20, "{corrupted}");
    assert!(2 * flagged as u64 >= corrupted, "{flagged} of {corrupted}");
}

#[test]
fn a_bus_that_stays_off_ends_latched_and_off_without_hanging() {
    let (mut d, sim, mut rx) = free_driver(sim_config(""), 10.0);
    assert!(d.run_ticks(300).is_none());
    sim.control.shared.bus_off.store(true, Ordering::Relaxed);
    // Bounded: damping for the grace time, then off; never waiting on the dead bus.
    let exit = d
        .run_ticks(2000)
        .expect("the loop ended while the bus stayed off");
    match exit {
        ExitReason::Fault(bits) => assert!(bits & fault::BUS_OFF != 0, "{bits:#x}"),
        other => panic!("{other:?}"),
    }
    let recs = drain(&mut rx);
    let after: Vec<_> = recs.iter().skip(301).collect();
    assert!(after.iter().all(|r| r.faults & fault::BUS_OFF != 0));
    assert!(
        after
            .iter()
            .all(|r| matches!(r.mode, Mode::Damping | Mode::Off))
    );
    assert_eq!(recs.last().unwrap().mode, Mode::Off);
    assert_eq!(d.stats().final_mode, Some(Mode::Off));
}
