//! Hip-height reference trajectories: sinusoids, rest-to-rest cubic moves, holds and sequences.
//!
//! A trajectory gives the desired hip height above the foot centre `h_d(t)` (m) and its rate
//! `dh_d(t)` (m/s); joint references follow through [`crate::kinematics::inverse`].

use serde::{Deserialize, Serialize};

use crate::error::ModelError;
pub use crate::rng::SplitMix64;
use crate::robot::Robot;

/// A hip-height reference. Time starts at 0 s for every trajectory.
///
/// Serialised (serde: JSON, TOML) as a table with a `kind` tag: `{kind = "sine", h0, amplitude,
/// frequency, duration}`, `{kind = "cubic", from, to, move_time, hold}`, `{kind = "hold", h,
/// duration}`, `{kind = "sequence", parts = [...]}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(into = "TrajectoryRepr", from = "TrajectoryRepr")]
pub enum Trajectory {
    /// `h_d = h0 + amplitude sin(2 pi frequency t + phase)` for `duration` s.
    ///
    /// `phase = 0` starts at the mean height at full rate (a step in the reference rate, which a
    /// PD controller turns into a torque kick); [`REST_START`] starts at rest at the top,
    /// `h0 + amplitude cos(2 pi frequency t)`, as the authors' trajectory generator does.
    Sine {
        /// Mean height, m.
        h0: f64,
        /// Amplitude, m.
        amplitude: f64,
        /// Frequency, Hz.
        frequency: f64,
        /// Phase at t = 0, rad (serialised as optional, default 0).
        phase: f64,
        /// Duration, s.
        duration: f64,
    },
    /// Rest-to-rest cubic from `from` to `to` in `move_time` s, then hold for `hold` s.
    Cubic {
        /// Start height, m.
        from: f64,
        /// Target height, m.
        to: f64,
        /// Duration of the move, s.
        move_time: f64,
        /// Rest after the move, s.
        hold: f64,
    },
    /// Constant height for `duration` s.
    Hold {
        /// Height, m.
        h: f64,
        /// Duration, s.
        duration: f64,
    },
    /// The parts one after the other (each part's own time starts where the previous one ended).
    Sequence(Vec<Trajectory>),
}

/// The serialised form of [`Trajectory`] (an internally tagged enum cannot hold a bare list).
#[derive(Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
enum TrajectoryRepr {
    Sine {
        h0: f64,
        amplitude: f64,
        frequency: f64,
        #[serde(default)]
        phase: f64,
        duration: f64,
    },
    Cubic {
        from: f64,
        to: f64,
        move_time: f64,
        hold: f64,
    },
    Hold {
        h: f64,
        duration: f64,
    },
    Sequence {
        parts: Vec<Trajectory>,
    },
}

impl From<Trajectory> for TrajectoryRepr {
    fn from(t: Trajectory) -> Self {
        match t {
            Trajectory::Sine {
                h0,
                amplitude,
                frequency,
                phase,
                duration,
            } => Self::Sine {
                h0,
                amplitude,
                frequency,
                phase,
                duration,
            },
            Trajectory::Cubic {
                from,
                to,
                move_time,
                hold,
            } => Self::Cubic {
                from,
                to,
                move_time,
                hold,
            },
            Trajectory::Hold { h, duration } => Self::Hold { h, duration },
            Trajectory::Sequence(parts) => Self::Sequence { parts },
        }
    }
}

impl From<TrajectoryRepr> for Trajectory {
    fn from(t: TrajectoryRepr) -> Self {
        match t {
            TrajectoryRepr::Sine {
                h0,
                amplitude,
                frequency,
                phase,
                duration,
            } => Self::Sine {
                h0,
                amplitude,
                frequency,
                phase,
                duration,
            },
            TrajectoryRepr::Cubic {
                from,
                to,
                move_time,
                hold,
            } => Self::Cubic {
                from,
                to,
                move_time,
                hold,
            },
            TrajectoryRepr::Hold { h, duration } => Self::Hold { h, duration },
            TrajectoryRepr::Sequence { parts } => Self::Sequence(parts),
        }
    }
}

impl Trajectory {
    /// Total duration, s.
    pub fn duration(&self) -> f64 {
        match self {
            Trajectory::Sine { duration, .. } | Trajectory::Hold { duration, .. } => *duration,
            Trajectory::Cubic {
                move_time, hold, ..
            } => move_time + hold,
            Trajectory::Sequence(parts) => parts.iter().map(Trajectory::duration).sum(),
        }
    }

    /// Desired hip height (m) and its rate (m/s) at time `t` s; clamped to the end after
    /// [`Trajectory::duration`] ([`Trajectory::sample_full`] without the acceleration).
    pub fn sample(&self, t: f64) -> (f64, f64) {
        let (h, dh, _) = self.sample_full(t);
        (h, dh)
    }

    /// Height at t = 0, m (each run starts settled there).
    pub fn initial_height(&self) -> f64 {
        self.sample(0.0).0
    }

    /// Desired hip height (m), rate (m/s) and acceleration (m/s^2) at time `t` s; clamped to
    /// the end after [`Trajectory::duration`].
    pub fn sample_full(&self, t: f64) -> (f64, f64, f64) {
        match self {
            Trajectory::Sine {
                h0,
                amplitude,
                frequency,
                phase,
                ..
            } => {
                let w = 2.0 * std::f64::consts::PI * frequency;
                let (s, c) = (w * t + phase).sin_cos();
                (
                    h0 + amplitude * s,
                    amplitude * w * c,
                    -amplitude * w * w * s,
                )
            }
            Trajectory::Cubic {
                from,
                to,
                move_time,
                ..
            } => {
                if *move_time <= 0.0 || t >= *move_time {
                    return (*to, 0.0, 0.0);
                }
                let s = (t / move_time).max(0.0);
                let d = to - from;
                (
                    from + d * (3.0 * s * s - 2.0 * s * s * s),
                    d * (6.0 * s - 6.0 * s * s) / move_time,
                    d * (6.0 - 12.0 * s) / (move_time * move_time),
                )
            }
            Trajectory::Hold { h, .. } => (*h, 0.0, 0.0),
            Trajectory::Sequence(parts) => {
                let mut start = 0.0;
                for (i, part) in parts.iter().enumerate() {
                    let d = part.duration();
                    if t < start + d || i + 1 == parts.len() {
                        return part.sample_full(t - start);
                    }
                    start += d;
                }
                (0.0, 0.0, 0.0)
            }
        }
    }

    /// The largest jumps between consecutive control ticks at `period` s beyond what the
    /// trajectory's own rate and acceleration explain: `(height m, rate m/s)`. Both are about 0
    /// for a smooth trajectory; a sinusoid that starts at full rate (`phase = 0` after a hold)
    /// has a rate step of `amplitude 2 pi frequency`, which a PD controller turns into a torque
    /// kick.
    pub fn largest_steps(&self, period: f64) -> (f64, f64) {
        let (mut dh_max, mut rate_max) = (0.0_f64, 0.0_f64);
        for k in 0..self.ticks(period) {
            let (h0, v0, a0) = self.sample_full(k as f64 * period);
            let (h1, v1, a1) = self.sample_full((k + 1) as f64 * period);
            dh_max = dh_max.max((h1 - h0).abs() - period * v0.abs().max(v1.abs()));
            rate_max = rate_max.max((v1 - v0).abs() - period * a0.abs().max(a1.abs()));
        }
        (dh_max, rate_max)
    }

    /// Number of control ticks of this trajectory at `period` s (rounded down, at least 1).
    pub fn ticks(&self, period: f64) -> usize {
        let n = self.duration() / period;
        if n.is_finite() && n >= 1.0 {
            (n + 1e-9).floor() as usize
        } else {
            1
        }
    }

    /// The lowest and highest desired heights over the whole trajectory, m.
    pub fn height_bounds(&self) -> (f64, f64) {
        match self {
            Trajectory::Sine { h0, amplitude, .. } => (h0 - amplitude.abs(), h0 + amplitude.abs()),
            Trajectory::Cubic { from, to, .. } => (from.min(*to), from.max(*to)),
            Trajectory::Hold { h, .. } => (*h, *h),
            Trajectory::Sequence(parts) => parts
                .iter()
                .map(Trajectory::height_bounds)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (a, b)| {
                    (lo.min(a), hi.max(b))
                }),
        }
    }

    /// Check the parameters: all finite; durations, move times and frequencies positive; holds
    /// non-negative; sequences non-empty; every height the trajectory reaches within the robot's
    /// reachable range ([`Robot::height_range`]) shrunk by `margin` m at both ends.
    pub fn validate(&self, robot: &Robot, margin: f64) -> Result<(), ModelError> {
        self.validate_params("trajectory")?;
        let (lo, hi) = robot.height_range();
        let (a, b) = self.height_bounds();
        if a < lo + margin || b > hi - margin {
            return Err(ModelError::Trajectory(format!(
                "heights {a:.4}..{b:.4} m leave the reachable range {:.4}..{:.4} m (robot `{}`, margin {margin} m)",
                lo + margin,
                hi - margin,
                robot.name
            )));
        }
        Ok(())
    }

    fn validate_params(&self, at: &str) -> Result<(), ModelError> {
        let bad = |field: &str, v: f64, why: &str| {
            Err(ModelError::Trajectory(format!("{at}.{field} = {v}: {why}")))
        };
        let pos = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                bad(field, v, "must be a positive finite number")
            }
        };
        let fin = |field: &str, v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                bad(field, v, "must be finite")
            }
        };
        match self {
            Trajectory::Sine {
                h0,
                amplitude,
                frequency,
                phase,
                duration,
            } => {
                fin("h0", *h0)?;
                fin("amplitude", *amplitude)?;
                fin("phase", *phase)?;
                pos("frequency", *frequency)?;
                pos("duration", *duration)
            }
            Trajectory::Cubic {
                from,
                to,
                move_time,
                hold,
            } => {
                fin("from", *from)?;
                fin("to", *to)?;
                pos("move_time", *move_time)?;
                if !(hold.is_finite() && *hold >= 0.0) {
                    return bad("hold", *hold, "must be a non-negative finite number");
                }
                Ok(())
            }
            Trajectory::Hold { h, duration } => {
                fin("h", *h)?;
                pos("duration", *duration)
            }
            Trajectory::Sequence(parts) => {
                if parts.is_empty() {
                    return Err(ModelError::Trajectory(format!("{at}: empty sequence")));
                }
                for (i, p) in parts.iter().enumerate() {
                    p.validate_params(&format!("{at}[{i}]"))?;
                }
                Ok(())
            }
        }
    }

    /// This trajectory with a hold of `settle` s at its first height in front (runs start
    /// settled; the simulator places the leg at the first height, the hold lets the PD sag
    /// settle before the motion).
    pub fn with_settle(self, settle: f64) -> Trajectory {
        if settle <= 0.0 {
            return self;
        }
        let h = self.initial_height();
        Trajectory::Sequence(vec![
            Trajectory::Hold {
                h,
                duration: settle,
            },
            self,
        ])
    }
}

/// Ranges of the sinusoid parameters (m, Hz, m), inclusive.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SineRanges {
    /// Amplitude range `hA`, m.
    pub amplitude: (f64, f64),
    /// Frequency range `f`, Hz.
    pub frequency: (f64, f64),
    /// Mean height range `h0`, m.
    pub h0: (f64, f64),
}

/// The seed paper's ranges: hA 0.05..0.10 m, f 0.1..2.0 Hz, h0 0.15..0.30 m.
pub const PAPER_RANGES: SineRanges = SineRanges {
    amplitude: (0.05, 0.10),
    frequency: (0.1, 2.0),
    h0: (0.15, 0.30),
};

/// Default hold before each generated run, s (runs start settled at their first height).
pub const DEFAULT_SETTLE: f64 = 0.5;

/// Default distance generated heights keep from the ends of the reachable range, m.
pub const DEFAULT_MARGIN: f64 = 0.01;

impl Default for SineRanges {
    fn default() -> Self {
        PAPER_RANGES
    }
}

impl SineRanges {
    fn validate(&self) -> Result<(), ModelError> {
        for (name, (lo, hi)) in [
            ("amplitude", self.amplitude),
            ("frequency", self.frequency),
            ("h0", self.h0),
        ] {
            if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi) {
                return Err(ModelError::Trajectory(format!(
                    "range {name} = {lo}..{hi}: need 0 < low <= high, finite"
                )));
            }
        }
        Ok(())
    }
}

/// A grid of sinusoids over [`SineRanges`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SineGrid {
    /// Parameter ranges.
    pub ranges: SineRanges,
    /// Number of amplitudes (evenly spaced, ends included; 1 = the low end).
    pub amplitude_steps: usize,
    /// Number of frequencies.
    pub frequency_steps: usize,
    /// Number of mean heights.
    pub h0_steps: usize,
    /// Duration of each sinusoid, s (after the settle hold).
    pub duration: f64,
    /// Hold at the first height before each sinusoid, s.
    pub settle: f64,
    /// Distance kept from the ends of the reachable range, m.
    pub margin: f64,
}

impl Default for SineGrid {
    /// The paper's ranges, 6 amplitudes x 20 frequencies x 4 mean heights, 10 s each with a
    /// 0.5 s settle hold.
    fn default() -> Self {
        Self {
            ranges: PAPER_RANGES,
            amplitude_steps: 6,
            frequency_steps: 20,
            h0_steps: 4,
            duration: 10.0,
            settle: DEFAULT_SETTLE,
            margin: DEFAULT_MARGIN,
        }
    }
}

fn linspace(lo: f64, hi: f64, n: usize, i: usize) -> f64 {
    if n <= 1 {
        lo
    } else {
        lo + (hi - lo) * i as f64 / (n - 1) as f64
    }
}

/// The phase (rad) of a [`Trajectory::Sine`] that starts at rest at its top,
/// `h0 + amplitude cos(2 pi frequency t)`: no step in the reference rate, so no PD torque kick
/// at the start. The generated sets (sine grid, random sines, mix) use it, as the authors'
/// trajectory generator does (its sinusoids start from the current height at rest).
pub const REST_START: f64 = std::f64::consts::FRAC_PI_2;

/// Cubic moves back and forth between `h0` and `h1` (m), each `move_time` s rest to rest then a
/// `hold` s hold, repeated until at least `duration` s: a driver session's step-response motion.
/// Starts at `h0`.
pub fn shuttle(h0: f64, h1: f64, move_time: f64, hold: f64, duration: f64) -> Trajectory {
    let n = ((duration / (move_time + hold)).ceil() as usize).max(1);
    Trajectory::Sequence(
        (0..n)
            .map(|i| {
                let (from, to) = if i % 2 == 0 { (h0, h1) } else { (h1, h0) };
                Trajectory::Cubic {
                    from,
                    to,
                    move_time,
                    hold,
                }
            })
            .collect(),
    )
}

/// A driver session's sine grid around `h0` (m): amplitudes `amax/3, 2 amax/3, amax` (m) by
/// frequencies 0.5, 1 and 2 Hz, cycled until at least `duration` s. Each sine is reached rest to
/// rest by a 0.5 s cubic move onto its top (plus a 0.5 s hold) and runs two whole periods from
/// rest ([`REST_START`]), ending at its top; the session starts at `h0 + amax/3`, the first
/// sine's top (homing goes there). Unlike [`sine_grid`], which makes a dataset's separate runs
/// over the paper's ranges, this is one continuous motion within one height range.
pub fn session_sine_grid(h0: f64, amax: f64, duration: f64) -> Trajectory {
    let mut parts = Vec::new();
    let mut total = 0.0;
    let mut top = h0 + amax / 3.0;
    'outer: loop {
        for a in [amax / 3.0, 2.0 * amax / 3.0, amax] {
            for f in [0.5, 1.0, 2.0] {
                let d = 2.0 / f;
                let link = Trajectory::Cubic {
                    from: top,
                    to: h0 + a,
                    move_time: 0.5,
                    hold: 0.5,
                };
                total += link.duration() + d;
                parts.push(link);
                parts.push(Trajectory::Sine {
                    h0,
                    amplitude: a,
                    frequency: f,
                    phase: REST_START,
                    duration: d,
                });
                top = h0 + a;
                if total >= duration {
                    break 'outer;
                }
            }
        }
    }
    Trajectory::Sequence(parts)
}

/// A generated sinusoid run: a settle hold at its first height, then the sinusoid from rest.
fn sine_run(h0: f64, amplitude: f64, frequency: f64, duration: f64, settle: f64) -> Trajectory {
    Trajectory::Sine {
        h0,
        amplitude,
        frequency,
        phase: REST_START,
        duration,
    }
    .with_settle(settle)
}

fn check_run_params(duration: f64, settle: f64, margin: f64) -> Result<(), ModelError> {
    if !(duration.is_finite() && duration > 0.0) {
        return Err(ModelError::Trajectory(format!(
            "duration = {duration}: must be a positive finite number"
        )));
    }
    if !(settle.is_finite() && settle >= 0.0) {
        return Err(ModelError::Trajectory(format!(
            "settle = {settle}: must be a non-negative finite number"
        )));
    }
    if !(margin.is_finite() && margin >= 0.0) {
        return Err(ModelError::Trajectory(format!(
            "margin = {margin}: must be a non-negative finite number"
        )));
    }
    Ok(())
}

/// One run per grid point (amplitude-major, then frequency, then mean height), each a settle
/// hold at `h0` followed by the sinusoid. Combinations whose `h0 +- hA` leaves the robot's
/// reachable range shrunk by `margin` are skipped. Errors when the grid is invalid or no point
/// is reachable.
pub fn sine_grid(robot: &Robot, grid: &SineGrid) -> Result<Vec<Trajectory>, ModelError> {
    grid.ranges.validate()?;
    check_run_params(grid.duration, grid.settle, grid.margin)?;
    if grid.amplitude_steps == 0 || grid.frequency_steps == 0 || grid.h0_steps == 0 {
        return Err(ModelError::Trajectory(
            "grid steps must be at least 1".into(),
        ));
    }
    let r = &grid.ranges;
    let mut runs = Vec::new();
    for ia in 0..grid.amplitude_steps {
        let a = linspace(r.amplitude.0, r.amplitude.1, grid.amplitude_steps, ia);
        for jf in 0..grid.frequency_steps {
            let f = linspace(r.frequency.0, r.frequency.1, grid.frequency_steps, jf);
            for kh in 0..grid.h0_steps {
                let h0 = linspace(r.h0.0, r.h0.1, grid.h0_steps, kh);
                let run = sine_run(h0, a, f, grid.duration, grid.settle);
                if run.validate(robot, grid.margin).is_ok() {
                    runs.push(run);
                }
            }
        }
    }
    if runs.is_empty() {
        return Err(ModelError::Trajectory(format!(
            "no grid point is reachable by robot `{}`",
            robot.name
        )));
    }
    Ok(runs)
}

const MAX_DRAWS: usize = 10_000;

fn draw_sine(
    robot: &Robot,
    rng: &mut SplitMix64,
    ranges: &SineRanges,
    duration: f64,
    settle: f64,
    margin: f64,
) -> Result<Trajectory, ModelError> {
    for _ in 0..MAX_DRAWS {
        let a = rng.uniform(ranges.amplitude.0, ranges.amplitude.1);
        let f = rng.uniform(ranges.frequency.0, ranges.frequency.1);
        let h0 = rng.uniform(ranges.h0.0, ranges.h0.1);
        let run = sine_run(h0, a, f, duration, settle);
        if run.validate(robot, margin).is_ok() {
            return Ok(run);
        }
    }
    Err(ModelError::Trajectory(format!(
        "no reachable sinusoid for robot `{}` in {MAX_DRAWS} draws from the ranges",
        robot.name
    )))
}

/// `n` random sinusoid runs, parameters uniform in `ranges` (draws whose `h0 +- hA` leaves the
/// reachable range shrunk by `margin` m are redrawn), each `duration` s after a `settle` s hold.
/// Deterministic for a given seed.
pub fn random_sines(
    robot: &Robot,
    seed: u64,
    n: usize,
    ranges: &SineRanges,
    duration: f64,
    settle: f64,
    margin: f64,
) -> Result<Vec<Trajectory>, ModelError> {
    ranges.validate()?;
    check_run_params(duration, settle, margin)?;
    let mut rng = SplitMix64::new(seed);
    (0..n)
        .map(|_| draw_sine(robot, &mut rng, ranges, duration, settle, margin))
        .collect()
}

/// The paper's rest-to-rest evaluation motions: one run per move time in `move_times` (the
/// paper uses 2 s and 0.5 s): hold at `low` for `hold` s, cubic up to `high` in the move time,
/// hold, cubic back down, hold. Use [`EVAL_LOW`], [`EVAL_HIGH`], [`EVAL_MOVE_TIMES`],
/// [`EVAL_HOLD`] for the defaults.
pub fn cubic_eval(
    robot: &Robot,
    low: f64,
    high: f64,
    move_times: &[f64],
    hold: f64,
) -> Result<Vec<Trajectory>, ModelError> {
    if move_times.is_empty() {
        return Err(ModelError::Trajectory("no move times".into()));
    }
    let mut runs = Vec::new();
    for &m in move_times {
        let run = Trajectory::Sequence(vec![
            Trajectory::Hold {
                h: low,
                duration: hold,
            },
            Trajectory::Cubic {
                from: low,
                to: high,
                move_time: m,
                hold,
            },
            Trajectory::Cubic {
                from: high,
                to: low,
                move_time: m,
                hold,
            },
        ]);
        run.validate(robot, 0.0)?;
        runs.push(run);
    }
    Ok(runs)
}

/// Default low height of [`cubic_eval`], m.
pub const EVAL_LOW: f64 = 0.18;
/// Default high height of [`cubic_eval`], m.
pub const EVAL_HIGH: f64 = 0.30;
/// The paper's evaluation move times, s.
pub const EVAL_MOVE_TIMES: [f64; 2] = [2.0, 0.5];
/// Default rest between the evaluation moves, s.
pub const EVAL_HOLD: f64 = 1.0;

/// `n` mixed runs, deterministic for a seed: each is a settle hold followed by `segments`
/// segments, each randomly a sinusoid (paper ranges, 1 to 4 periods, starting at the current
/// height's nearest reachable `h0`) or a rest-to-rest cubic move to a random height (move time
/// 0.5..2 s, hold 0.2..1 s). Sinusoids start at their mean height, so each run stays continuous:
/// a cubic first moves to the next sinusoid's `h0`.
pub fn mix(
    robot: &Robot,
    seed: u64,
    n: usize,
    segments: usize,
    settle: f64,
    margin: f64,
) -> Result<Vec<Trajectory>, ModelError> {
    check_run_params(1.0, settle, margin)?;
    if segments == 0 {
        return Err(ModelError::Trajectory(
            "mix needs at least 1 segment".into(),
        ));
    }
    let (lo, hi) = robot.height_range();
    let (lo, hi) = (
        (lo + margin).max(PAPER_RANGES.h0.0 - PAPER_RANGES.amplitude.1),
        (hi - margin).min(PAPER_RANGES.h0.1 + PAPER_RANGES.amplitude.1),
    );
    if lo >= hi {
        return Err(ModelError::Trajectory(format!(
            "robot `{}` has no reachable height range for mix",
            robot.name
        )));
    }
    let mut rng = SplitMix64::new(seed);
    let mut runs = Vec::with_capacity(n);
    for _ in 0..n {
        let mut h = rng.uniform(lo, hi);
        let mut parts = vec![Trajectory::Hold {
            h,
            duration: settle.max(1e-3),
        }];
        for _ in 0..segments {
            if rng.next_f64() < 0.5 {
                let sine = draw_sine(robot, &mut rng, &PAPER_RANGES, 1.0, 0.0, margin)?;
                let Trajectory::Sine {
                    h0,
                    amplitude,
                    frequency,
                    ..
                } = sine
                else {
                    continue;
                };
                let periods = 1.0 + (rng.next_u64() % 4) as f64;
                let move_time = rng.uniform(0.5, 2.0);
                // whole periods from rest at the top: the sinusoid starts and ends there
                let top = h0 + amplitude;
                parts.push(Trajectory::Cubic {
                    from: h,
                    to: top,
                    move_time,
                    hold: 0.2,
                });
                parts.push(Trajectory::Sine {
                    h0,
                    amplitude,
                    frequency,
                    phase: REST_START,
                    duration: periods / frequency,
                });
                h = top;
            } else {
                let to = rng.uniform(lo, hi);
                parts.push(Trajectory::Cubic {
                    from: h,
                    to,
                    move_time: rng.uniform(0.5, 2.0),
                    hold: rng.uniform(0.2, 1.0),
                });
                h = to;
            }
        }
        let run = Trajectory::Sequence(parts);
        run.validate(robot, margin)?;
        runs.push(run);
    }
    Ok(runs)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn session_motions_are_smooth_and_last_at_least_their_duration() {
        let (h0, amax) = (0.30, 0.06);
        let grid = session_sine_grid(h0, amax, 20.0);
        let shuttle = shuttle(h0, 0.36, 0.4, 0.5, 7.0);
        for (name, tr) in [("session sine grid", &grid), ("shuttle", &shuttle)] {
            let (dh, dv) = tr.largest_steps(0.001);
            // (a sine started at full rate would step by amplitude 2 pi f, ~0.4 m/s here)
            assert!(dh < 1e-6 && dv < 1e-4, "{name}: steps {dh} m, {dv} m/s");
        }
        assert!(grid.duration() >= 20.0 && shuttle.duration() >= 7.0);
        // The grid starts at its first sine's top (where homing puts the robot) and never
        // leaves h0 +- amax; the shuttle starts at h0 and reaches h1.
        assert!((grid.initial_height() - (h0 + amax / 3.0)).abs() < 1e-12);
        let (lo, hi) = grid.height_bounds();
        assert!(
            lo >= h0 - amax - 1e-12 && hi <= h0 + amax + 1e-12,
            "{lo}..{hi}"
        );
        assert!((shuttle.initial_height() - h0).abs() < 1e-12);
        assert!((shuttle.height_bounds().1 - 0.36).abs() < 1e-12);
    }

    #[test]
    fn grid_skips_unreachable_and_starts_settled() {
        let r = Robot::seed();
        let runs = sine_grid(&r, &SineGrid::default()).unwrap();
        assert!(
            !runs.is_empty() && runs.len() < 6 * 20 * 4,
            "some points skipped"
        );
        let (lo, hi) = r.height_range();
        for run in &runs {
            let (a, b) = run.height_bounds();
            assert!(a >= lo + DEFAULT_MARGIN && b <= hi - DEFAULT_MARGIN);
            let Trajectory::Sequence(parts) = run else {
                panic!("settle prefix")
            };
            assert!(
                matches!(parts[0], Trajectory::Hold { duration, .. } if duration == DEFAULT_SETTLE)
            );
            assert_eq!(run.sample(0.0).1, 0.0, "at rest at the start");
        }
    }

    #[test]
    fn generated_sines_start_at_rest_without_a_rate_step() {
        let r = Robot::seed();
        let grid = SineGrid {
            duration: 1.0,
            ..SineGrid::default()
        };
        let mut runs = sine_grid(&r, &grid).unwrap();
        runs.extend(random_sines(&r, 3, 10, &PAPER_RANGES, 1.0, 0.5, DEFAULT_MARGIN).unwrap());
        runs.extend(mix(&r, 3, 5, 4, 0.5, DEFAULT_MARGIN).unwrap());
        for run in &runs {
            let (jump, step) = run.largest_steps(1e-3);
            assert!(
                jump < 1e-6 && step < 1e-6,
                "steps {jump} m, {step} m/s in {run:?}"
            );
        }
        // the same sine from its mean height steps the rate by amplitude * 2 pi f
        let kick = Trajectory::Sine {
            h0: 0.25,
            amplitude: 0.05,
            frequency: 2.0,
            phase: 0.0,
            duration: 1.0,
        }
        .with_settle(0.5);
        let want = 0.05 * 2.0 * std::f64::consts::PI * 2.0;
        assert!((kick.largest_steps(1e-3).1 - want).abs() < 0.01 * want);
    }

    #[test]
    fn sine_phase_is_optional_when_read() {
        let t: Trajectory = toml::from_str(
            "kind = 'sine'\nh0 = 0.3\namplitude = 0.05\nfrequency = 1.0\nduration = 2.0",
        )
        .unwrap();
        assert!(matches!(t, Trajectory::Sine { phase, .. } if phase == 0.0));
        let back: Trajectory = toml::from_str(
            &toml::to_string(&Trajectory::Sine {
                h0: 0.3,
                amplitude: 0.05,
                frequency: 1.0,
                phase: REST_START,
                duration: 2.0,
            })
            .unwrap(),
        )
        .unwrap();
        assert!(matches!(back, Trajectory::Sine { phase, .. } if phase == REST_START));
    }

    #[test]
    fn random_sines_are_deterministic_and_in_range() {
        let r = Robot::seed();
        let a = random_sines(&r, 7, 50, &PAPER_RANGES, 5.0, 0.5, 0.01).unwrap();
        let b = random_sines(&r, 7, 50, &PAPER_RANGES, 5.0, 0.5, 0.01).unwrap();
        let c = random_sines(&r, 8, 50, &PAPER_RANGES, 5.0, 0.5, 0.01).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
        for run in &a {
            let Trajectory::Sequence(parts) = run else {
                panic!()
            };
            let Trajectory::Sine {
                h0,
                amplitude,
                frequency,
                ..
            } = parts[1]
            else {
                panic!()
            };
            assert!((0.05..=0.10).contains(&amplitude));
            assert!((0.1..=2.0).contains(&frequency));
            assert!((0.15..=0.30).contains(&h0));
            run.validate(&r, 0.01).unwrap();
        }
    }

    #[test]
    fn cubic_eval_is_rest_to_rest() {
        let r = Robot::seed();
        let runs = cubic_eval(&r, EVAL_LOW, EVAL_HIGH, &EVAL_MOVE_TIMES, EVAL_HOLD).unwrap();
        assert_eq!(runs.len(), 2);
        let d = runs[1].duration();
        assert!((d - (1.0 + 0.5 + 1.0 + 0.5 + 1.0)).abs() < 1e-12);
        let (h, dh, _) = runs[1].sample_full(1.0 + 0.25);
        assert!((h - 0.24).abs() < 1e-12 && dh > 0.0);
        assert_eq!(runs[1].sample_full(2.0).1, 0.0);
        assert!(cubic_eval(&r, 0.01, 0.3, &[1.0], 1.0).is_err());
    }

    #[test]
    fn mix_is_continuous_and_deterministic() {
        let r = Robot::seed();
        let a = mix(&r, 3, 10, 4, 0.5, 0.01).unwrap();
        assert_eq!(a, mix(&r, 3, 10, 4, 0.5, 0.01).unwrap());
        for run in &a {
            let dt = 1e-4;
            let n = (run.duration() / dt) as usize;
            let mut prev = run.sample(0.0).0;
            for i in 1..n {
                let h = run.sample(i as f64 * dt).0;
                assert!((h - prev).abs() < 0.01, "jump at {}", i as f64 * dt);
                prev = h;
            }
        }
    }

    #[test]
    fn trajectories_serialise_with_a_kind_tag() {
        let r = Robot::seed();
        let run = cubic_eval(&r, EVAL_LOW, EVAL_HIGH, &[2.0], EVAL_HOLD)
            .unwrap()
            .remove(0);
        let text = toml::to_string(&run).unwrap();
        assert!(
            text.contains("kind = \"sequence\"") && text.contains("move_time"),
            "{text}"
        );
        let back: Trajectory = toml::from_str(&text).unwrap();
        assert_eq!(back, run);
        let bad = toml::from_str::<Trajectory>("kind = \"sine\"\nh0 = 0.2\n");
        assert!(bad.unwrap_err().to_string().contains("amplitude"));
    }

    #[test]
    fn sample_full_matches_finite_differences() {
        let runs = [
            Trajectory::Sine {
                h0: 0.25,
                amplitude: 0.07,
                frequency: 1.3,
                phase: 0.4,
                duration: 3.0,
            },
            Trajectory::Cubic {
                from: 0.2,
                to: 0.3,
                move_time: 0.5,
                hold: 1.0,
            },
        ];
        for run in runs {
            let dt = 1e-5;
            for t in [0.1, 0.2, 0.33] {
                let (_, dh, ddh) = run.sample_full(t);
                let fd = (run.sample(t + dt).0 - run.sample(t - dt).0) / (2.0 * dt);
                let fda = (run.sample(t + dt).1 - run.sample(t - dt).1) / (2.0 * dt);
                assert!((fd - dh).abs() < 1e-6);
                assert!((fda - ddh).abs() < 1e-4);
            }
        }
    }

    #[test]
    fn invalid_parameters_are_named() {
        let r = Robot::seed();
        let t = Trajectory::Sine {
            h0: 0.25,
            amplitude: 0.05,
            frequency: -1.0,
            phase: 0.0,
            duration: 1.0,
        };
        let msg = t.validate(&r, 0.0).unwrap_err().to_string();
        assert!(msg.contains("frequency"), "{msg}");
        let t = Trajectory::Hold {
            h: 0.5,
            duration: 1.0,
        };
        let msg = t.validate(&r, 0.0).unwrap_err().to_string();
        assert!(msg.contains("reachable"), "{msg}");
        let msg = Trajectory::Sequence(vec![])
            .validate(&r, 0.0)
            .unwrap_err()
            .to_string();
        assert!(msg.contains("empty"), "{msg}");
        let bad = SineRanges {
            amplitude: (0.1, 0.05),
            ..PAPER_RANGES
        };
        assert!(random_sines(&r, 1, 1, &bad, 1.0, 0.5, 0.0).is_err());
    }
}
