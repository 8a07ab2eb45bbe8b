//! The driver's `--trajectory` kinds start from rest and move without jumps: a step in the
//! reference rate is a torque kick of `Kd` times the joint-rate step on the robot.

use leg_driver::app::{TrajectoryKind, build_trajectory};
use leg_driver::config::Config;

#[test]
fn sine_kinds_start_at_rest_and_have_no_rate_step() {
    let cfg = Config::builtin_sim().unwrap();
    for kind in [TrajectoryKind::Sine, TrajectoryKind::SineGrid] {
        let tr = build_trajectory(&cfg, kind.clone(), 20.0);
        let start_rate = tr.sample(0.0).1;
        assert!(
            start_rate.abs() < 1e-9,
            "{kind:?} starts at {start_rate} m/s"
        );
        let (jump, step) = tr.largest_steps(1e-3);
        assert!(jump < 1e-6, "{kind:?} height jumps {jump} m");
        assert!(step < 1e-6, "{kind:?} rate steps {step} m/s");
    }
    // The grid stays within the configured mean +- amplitude.
    let t = &cfg.file.trajectory;
    let (lo, hi) = build_trajectory(&cfg, TrajectoryKind::SineGrid, 20.0).height_bounds();
    let (h0, a) = (t.h0.get(), t.amplitude.get());
    assert!(lo >= h0 - a - 1e-12 && hi <= h0 + a + 1e-12, "{lo}..{hi}");
}
