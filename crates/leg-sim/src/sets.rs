//! Named trajectory sets for datasets: `sine-grid`, `random`, `cubic`, `mix`, sized to a number
//! of samples (rows at the control period).

use leg_model::trajectory::{
    self, DEFAULT_MARGIN, DEFAULT_SETTLE, EVAL_HIGH, EVAL_HOLD, EVAL_LOW, EVAL_MOVE_TIMES,
    PAPER_RANGES, SineGrid,
};
use leg_model::{Robot, Trajectory};

use crate::error::SimError;

/// The names accepted by [`trajectory_set`].
pub const SET_NAMES: [&str; 4] = ["sine-grid", "random", "cubic", "mix"];

/// Duration of each random sinusoid run, s (after the settle hold).
pub const RANDOM_RUN_DURATION: f64 = 10.0;

/// Shortest sinusoid of a `sine-grid` run, s (after the settle hold).
pub const MIN_GRID_DURATION: f64 = 4.0;

/// Segments per `mix` run.
pub const MIX_SEGMENTS: usize = 6;

fn total_ticks(runs: &[Trajectory], dt: f64) -> usize {
    runs.iter().map(|r| r.ticks(dt)).sum()
}

/// Trajectories of the named set giving at least `samples` rows at the robot's control period:
/// - `sine-grid`: the paper's grid ([`SineGrid::default`]: 6 amplitudes x 20 frequencies x 4
///   mean heights, unreachable points skipped), each sinusoid lasting so that the grid fills
///   `samples`, so a cut dataset still covers the whole grid; when that would make runs shorter
///   than [`MIN_GRID_DURATION`], an evenly spaced subset of grid points (offset by the seed);
/// - `random`: random sinusoids in the paper's ranges, 10 s each, seeded;
/// - `cubic`: the paper's rest-to-rest evaluation moves (2 s and 0.5 s between 0.18 and
///   0.30 m), repeated;
/// - `mix`: seeded mixes of sinusoids and cubic moves ([`trajectory::mix`], 6 segments).
///
/// Every run starts with a settle hold at its first height.
pub fn trajectory_set(
    robot: &Robot,
    name: &str,
    samples: usize,
    seed: u64,
) -> Result<Vec<Trajectory>, SimError> {
    trajectory_set_within(robot, name, samples, seed, 0.0)
}

/// [`trajectory_set`] planned for joints that stay `joint_margin` rad off their stops
/// ([`Robot::with_joint_margin`]): heights the narrower ranges cannot reach are skipped or
/// redrawn. A margin of 0 gives exactly [`trajectory_set`]'s runs.
pub fn trajectory_set_within(
    robot: &Robot,
    name: &str,
    samples: usize,
    seed: u64,
    joint_margin: f64,
) -> Result<Vec<Trajectory>, SimError> {
    // A margin of 0 leaves every limit bit for bit as it is.
    let robot = &robot.with_joint_margin(joint_margin)?;
    let dt = robot.control_period;
    let samples = samples.max(1);
    let runs = match name {
        "sine-grid" => {
            let grid = SineGrid::default();
            let all = trajectory::sine_grid(robot, &grid)?;
            let n = all.len().max(1);
            let per_run = samples as f64 * dt / n as f64 + 2.0 * dt;
            let duration = per_run - grid.settle;
            if duration >= MIN_GRID_DURATION {
                trajectory::sine_grid(robot, &SineGrid { duration, ..grid })?
            } else {
                // Too few samples for the whole grid: an evenly spaced subset of grid points
                // (amplitude-major order, so all amplitudes appear), offset by the seed.
                let duration = MIN_GRID_DURATION;
                let runs = trajectory::sine_grid(robot, &SineGrid { duration, ..grid })?;
                let per = ((duration + grid.settle) / dt).floor().max(1.0) as usize;
                let m = samples.div_ceil(per).clamp(1, n);
                let offset = (seed % (n / m).max(1) as u64) as usize;
                (0..m)
                    .map(|i| runs[(i * n / m + offset).min(n - 1)].clone())
                    .collect()
            }
        }
        "random" => {
            let per_run = ((RANDOM_RUN_DURATION + DEFAULT_SETTLE) / dt).floor() as usize;
            let n = samples.div_ceil(per_run.max(1));
            trajectory::random_sines(
                robot,
                seed,
                n,
                &PAPER_RANGES,
                RANDOM_RUN_DURATION,
                DEFAULT_SETTLE,
                DEFAULT_MARGIN,
            )?
        }
        "cubic" => {
            let base =
                trajectory::cubic_eval(robot, EVAL_LOW, EVAL_HIGH, &EVAL_MOVE_TIMES, EVAL_HOLD)?;
            let per = total_ticks(&base, dt).max(1);
            let reps = samples.div_ceil(per);
            base.iter()
                .cloned()
                .cycle()
                .take(base.len() * reps)
                .collect()
        }
        "mix" => {
            let mut runs = Vec::new();
            let mut batch = 0u64;
            while total_ticks(&runs, dt) < samples {
                let need = samples - total_ticks(&runs, dt);
                // About 10 s per mixed run; draw a few more than needed.
                let n = (need as f64 * dt / 8.0).ceil() as usize + 1;
                let s = seed.wrapping_add(batch.wrapping_mul(0x9E37_79B9));
                runs.extend(trajectory::mix(
                    robot,
                    s,
                    n,
                    MIX_SEGMENTS,
                    DEFAULT_SETTLE,
                    DEFAULT_MARGIN,
                )?);
                batch += 1;
            }
            runs
        }
        other => {
            return Err(SimError::Parameter {
                name: "trajectory",
                reason: format!("unknown set `{other}`; known: {}", SET_NAMES.join(", ")),
            });
        }
    };
    Ok(runs)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_set_covers_the_samples() {
        let r = Robot::seed();
        for name in SET_NAMES {
            for samples in [1_000, 50_000, 1_303_309] {
                let runs = trajectory_set(&r, name, samples, 3).unwrap();
                assert!(
                    total_ticks(&runs, r.control_period) >= samples,
                    "{name} {samples}"
                );
            }
        }
        assert!(trajectory_set(&r, "spiral", 10, 0).is_err());
    }

    #[test]
    fn a_joint_margin_keeps_the_commanded_heights_off_the_stops() {
        let r = Robot::authors();
        let margin = 10f64.to_radians();
        let (lo, _) = r.height_range();
        let (lo_planned, _) = r.with_joint_margin(margin).unwrap().height_range();
        assert!(lo_planned > lo + 0.03, "{lo} -> {lo_planned}");
        for name in SET_NAMES {
            let plain = trajectory_set(&r, name, 400_000, 3).unwrap();
            assert_eq!(
                plain,
                trajectory_set_within(&r, name, 400_000, 3, 0.0).unwrap()
            );
            let within = trajectory_set_within(&r, name, 400_000, 3, margin).unwrap();
            let lowest = |runs: &[Trajectory]| {
                runs.iter()
                    .map(|t| t.height_bounds().0)
                    .fold(f64::INFINITY, f64::min)
            };
            assert!(lowest(&within) >= lo_planned, "{name}");
            if name == "sine-grid" {
                // The plain grid goes below the planned range; the planned one does not.
                assert!(lowest(&plain) < lo_planned);
            }
            assert!(total_ticks(&within, r.control_period) >= 400_000, "{name}");
        }
        assert!(trajectory_set_within(&r, "sine-grid", 1000, 0, -0.1).is_err());
        assert!(trajectory_set_within(&r, "sine-grid", 1000, 0, 3.0).is_err());
    }
}
