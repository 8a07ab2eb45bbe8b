//! What the loop follows once homing is done: a hip-height [`Trajectory`] (joint references
//! through the inverse kinematics) or a joint-space [`JointMultisine`] (hip and knee each
//! following their own sum of sines, for identification with the leg lifted), and reading
//! either from a trajectory file (`leg-driver run --trajectory FILE`) with every sample checked
//! against the joint limits before the motors are enabled.
//!
//! # Trajectory files
//! TOML, as `grf-train close-loop` writes its experiment proposals:
//! - a hip-height trajectory: a [`leg_model::Trajectory`] table (`kind = "sine" | "cubic" |
//!   "hold" | "sequence"`, see its docs);
//! - a joint-space multi-sine (needs `--lifted`: with the foot on the ground the joints are not
//!   free to follow independent references):
//!
//! ```toml
//! kind = "joint_multisine"
//! duration = 30.0          # s
//! fade = 2.0               # s, raised-cosine fade-in from the rest pose (0: none)
//! rest = [0.5, -1.0]       # rad, hip and knee
//! hip = [{ frequency = 0.23, amplitude = 0.25, phase = 1.2 }]   # Hz, rad, rad
//! knee = [{ frequency = 0.31, amplitude = 0.3, phase = 0.4 }]
//! ```
//!
//! Joint `j` follows `q_j(t) = rest_j + w(t) (x_j(t) - x_j(0))` with `x_j(t) = sum_k a_k
//! sin(2 pi f_k t + phi_k)` and the fade `w(t) = (1 - cos(pi min(t, fade) / fade)) / 2`: it starts
//! at the rest pose, at rest, and reaches the full sweep after `fade` s (the same samples as
//! `grf_train.closeloop.experiments.sample_joint_multisine`).

use std::path::Path;

use leg_model::{Robot, Trajectory, kinematics};
use serde::Deserialize;
use thiserror::Error;

/// Most sine components per joint a file may hold (each costs a `sin` and a `cos` per tick).
pub const MAX_COMPONENTS: usize = 32;
/// Highest sine frequency a joint-space file may use, Hz.
pub const MAX_FREQUENCY: f64 = 20.0;

/// One sine component of a joint's reference.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sine {
    /// Frequency, Hz (positive, at most [`MAX_FREQUENCY`]).
    pub frequency: f64,
    /// Amplitude, rad (non-negative).
    pub amplitude: f64,
    /// Phase at t = 0, rad.
    #[serde(default)]
    pub phase: f64,
}

/// Independent hip and knee multi-sines about a rest pose, faded in (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct JointMultisine {
    /// Length of the reference, s.
    pub duration: f64,
    /// Raised-cosine fade-in time, s (0: the sweep at full amplitude from the start).
    pub fade: f64,
    /// Rest pose, rad (hip, knee).
    pub rest: [f64; 2],
    /// The hip's components.
    pub hip: Vec<Sine>,
    /// The knee's components.
    pub knee: Vec<Sine>,
}

impl JointMultisine {
    fn joint(&self, j: usize) -> &[Sine] {
        if j == 0 { &self.hip } else { &self.knee }
    }

    /// Joint references `(q_d, dq_d)` (rad, rad/s) at `t` s; held at the last pose after
    /// [`JointMultisine::duration`]. Does not allocate.
    pub fn sample(&self, t: f64) -> ([f64; 2], [f64; 2]) {
        let t = t.clamp(0.0, self.duration);
        let (w, dw) = if self.fade > 0.0 && t < self.fade {
            let a = std::f64::consts::PI / self.fade;
            (0.5 - 0.5 * (a * t).cos(), 0.5 * a * (a * t).sin())
        } else {
            (1.0, 0.0)
        };
        let held = t >= self.duration;
        let mut q = self.rest;
        let mut dq = [0.0; 2];
        for j in 0..2 {
            let (mut x, mut x0, mut dx) = (0.0, 0.0, 0.0);
            for c in self.joint(j) {
                let om = 2.0 * std::f64::consts::PI * c.frequency;
                x += c.amplitude * (om * t + c.phase).sin();
                x0 += c.amplitude * c.phase.sin();
                dx += c.amplitude * om * (om * t + c.phase).cos();
            }
            q[j] += w * (x - x0);
            dq[j] = if held { 0.0 } else { dw * (x - x0) + w * dx };
        }
        (q, dq)
    }

    fn check_params(&self) -> Result<(), String> {
        if !(self.duration.is_finite() && self.duration > 0.0) {
            return Err(format!(
                "duration = {}: must be a positive number of seconds",
                self.duration
            ));
        }
        if !(self.fade.is_finite() && self.fade >= 0.0) {
            return Err(format!(
                "fade = {}: must be a non-negative number of seconds",
                self.fade
            ));
        }
        for (j, name) in ["hip", "knee"].into_iter().enumerate() {
            if !self.rest[j].is_finite() {
                return Err(format!("rest[{j}] = {}: must be finite", self.rest[j]));
            }
            let comps = self.joint(j);
            if comps.len() > MAX_COMPONENTS {
                return Err(format!(
                    "{name}: {} components, at most {MAX_COMPONENTS}",
                    comps.len()
                ));
            }
            for (k, c) in comps.iter().enumerate() {
                if !(c.frequency.is_finite() && c.frequency > 0.0 && c.frequency <= MAX_FREQUENCY) {
                    return Err(format!(
                        "{name}[{k}].frequency = {}: must be in (0, {MAX_FREQUENCY}] Hz",
                        c.frequency
                    ));
                }
                if !(c.amplitude.is_finite() && c.amplitude >= 0.0) {
                    return Err(format!(
                        "{name}[{k}].amplitude = {}: must be a non-negative number of radians",
                        c.amplitude
                    ));
                }
                if !c.phase.is_finite() {
                    return Err(format!("{name}[{k}].phase = {}: must be finite", c.phase));
                }
            }
        }
        Ok(())
    }
}

/// The reference the loop follows after homing and settling (time 0 = the end of settling).
#[derive(Debug, Clone, PartialEq)]
pub enum Reference {
    /// A hip-height trajectory; joint references through [`kinematics::inverse`].
    Height(Trajectory),
    /// Joint references directly (the leg lifted).
    Joints(JointMultisine),
}

impl From<Trajectory> for Reference {
    fn from(t: Trajectory) -> Self {
        Reference::Height(t)
    }
}

impl From<JointMultisine> for Reference {
    fn from(j: JointMultisine) -> Self {
        Reference::Joints(j)
    }
}

impl Reference {
    /// The first joint pose, rad (where homing goes).
    pub fn first_pose(&self, robot: &Robot) -> Result<[f64; 2], leg_model::ModelError> {
        match self {
            Reference::Height(t) => kinematics::inverse(robot, t.sample(0.0).0),
            Reference::Joints(j) => Ok(j.sample(0.0).0),
        }
    }

    /// The hip height above the foot centre at the start, m.
    pub fn first_height(&self, robot: &Robot) -> f64 {
        match self {
            Reference::Height(t) => t.sample(0.0).0,
            Reference::Joints(j) => kinematics::hip_height(robot, j.sample(0.0).0),
        }
    }

    /// Length of the reference, s.
    pub fn duration(&self) -> f64 {
        match self {
            Reference::Height(t) => t.duration(),
            Reference::Joints(j) => j.duration,
        }
    }

    /// `(q_d, dq_d, h_d)` at `t` s (rad, rad/s, m): `last_q` is kept when a height is out of
    /// reach (never for a checked reference). Does not allocate.
    pub fn sample(&self, robot: &Robot, t: f64, last_q: [f64; 2]) -> ([f64; 2], [f64; 2], f64) {
        match self {
            Reference::Height(tr) => {
                let (h, dh) = tr.sample(t);
                let q = kinematics::inverse(robot, h).unwrap_or(last_q);
                let dq = kinematics::inverse_velocity(robot, h, dh).unwrap_or([0.0; 2]);
                (q, dq, h)
            }
            Reference::Joints(j) => {
                let (q, dq) = j.sample(t);
                (q, dq, kinematics::hip_height(robot, q))
            }
        }
    }

    /// Check every sample of the first `duration` s at `period` s: joint angles within
    /// `[lower, upper]` per joint (rad) and joint rates within `velocity` (rad/s). The error
    /// names the first offending time and joint.
    pub fn check(
        &self,
        robot: &Robot,
        period: f64,
        duration: f64,
        lower: [f64; 2],
        upper: [f64; 2],
        velocity: [f64; 2],
    ) -> Result<(), String> {
        match self {
            Reference::Height(t) => t.validate(robot, 0.0).map_err(|e| e.to_string())?,
            Reference::Joints(j) => j.check_params()?,
        }
        if duration > self.duration() + 0.5 * period {
            return Err(format!(
                "it lasts {} s, shorter than the run's --duration {duration} s",
                self.duration()
            ));
        }
        let n = (duration / period).round() as usize;
        let mut last = [0.0; 2];
        for k in 0..=n {
            let t = k as f64 * period;
            if let Reference::Height(tr) = self {
                let h = tr.sample(t).0;
                if let Err(e) = kinematics::inverse(robot, h) {
                    return Err(format!("at t = {t:.3} s: height {h:.4} m: {e}"));
                }
            }
            let (q, dq, _) = self.sample(robot, t, last);
            last = q;
            for (i, name) in ["hip", "knee"].into_iter().enumerate() {
                if !(q[i].is_finite() && q[i] >= lower[i] && q[i] <= upper[i]) {
                    return Err(format!(
                        "at t = {t:.3} s the {name} reference is {:.4} rad, outside the joint limits [{:.4}, {:.4}] rad",
                        q[i], lower[i], upper[i]
                    ));
                }
                if !(dq[i].is_finite() && dq[i].abs() <= velocity[i]) {
                    return Err(format!(
                        "at t = {t:.3} s the {name} reference moves at {:.3} rad/s, above the joint's velocity limit {:.3} rad/s",
                        dq[i], velocity[i]
                    ));
                }
            }
        }
        Ok(())
    }
}

/// Errors reading a trajectory file.
#[derive(Debug, Error)]
pub enum ReferenceError {
    /// The file could not be read.
    #[error("trajectory file {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
    /// The file is not a trajectory (TOML syntax, unknown `kind`, a missing or unknown field).
    #[error("trajectory file {path}: {reason}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
}

#[derive(Deserialize)]
struct KindOnly {
    kind: Option<String>,
}

/// A `joint_multisine` file: [`JointMultisine`] with its tag (unknown fields refused).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JointMultisineFile {
    #[allow(dead_code)] // the tag, read by `KindOnly`
    kind: String,
    duration: f64,
    #[serde(default)]
    fade: f64,
    rest: [f64; 2],
    hip: Vec<Sine>,
    knee: Vec<Sine>,
}

/// Read a trajectory file (see the module docs). Only the format is checked here; the samples
/// are checked against a robot's limits by [`Reference::check`].
pub fn load(path: &Path) -> Result<Reference, ReferenceError> {
    let p = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| ReferenceError::Io {
        path: p.clone(),
        source,
    })?;
    let format = |reason: String| ReferenceError::Format {
        path: p.clone(),
        reason,
    };
    let kind: KindOnly = toml::from_str(&text).map_err(|e| format(e.to_string()))?;
    match kind.kind.as_deref() {
        Some("joint_multisine") => {
            let f: JointMultisineFile = toml::from_str(&text).map_err(|e| format(e.to_string()))?;
            Ok(Reference::Joints(JointMultisine {
                duration: f.duration,
                fade: f.fade,
                rest: f.rest,
                hip: f.hip,
                knee: f.knee,
            }))
        }
        Some("sine" | "cubic" | "hold" | "sequence") => {
            let t: Trajectory = toml::from_str(&text).map_err(|e| format(e.to_string()))?;
            Ok(Reference::Height(t))
        }
        Some(k) => Err(format(format!(
            "unknown kind `{k}` (sine, cubic, hold, sequence, joint_multisine)"
        ))),
        None => Err(format(
            "no `kind` (sine, cubic, hold, sequence, joint_multisine)".into(),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sweep() -> JointMultisine {
        JointMultisine {
            duration: 5.0,
            fade: 1.0,
            rest: [0.5, -1.0],
            hip: vec![Sine {
                frequency: 0.7,
                amplitude: 0.2,
                phase: 1.0,
            }],
            knee: vec![Sine {
                frequency: 1.1,
                amplitude: 0.3,
                phase: 0.3,
            }],
        }
    }

    #[test]
    fn the_multisine_starts_at_rest_and_its_rate_is_the_derivative_of_its_angle() {
        let s = sweep();
        let (q0, dq0) = s.sample(0.0);
        assert_eq!(q0, s.rest);
        assert_eq!(dq0, [0.0, 0.0]);
        for t in [0.3, 0.9, 1.5, 3.7] {
            let h = 1e-6;
            let (a, _) = s.sample(t - h);
            let (b, _) = s.sample(t + h);
            let (_, dq) = s.sample(t);
            for j in 0..2 {
                let fd = (b[j] - a[j]) / (2.0 * h);
                assert!(
                    (fd - dq[j]).abs() < 1e-5,
                    "t {t} joint {j}: {fd} vs {}",
                    dq[j]
                );
            }
        }
        // held at the end
        assert_eq!(s.sample(9.0).0, s.sample(5.0).0);
        assert_eq!(s.sample(9.0).1, [0.0, 0.0]);
    }

    #[test]
    fn checks_name_the_joint_and_time_outside_the_limits() {
        let robot = Robot::seed();
        let r = Reference::Joints(sweep());
        let wide = ([-3.0, -3.0], [3.0, 3.0], [30.0, 30.0]);
        r.check(&robot, 0.001, 5.0, wide.0, wide.1, wide.2)
            .expect("inside");
        let err = r
            .check(&robot, 0.001, 5.0, [-3.0, -1.1], [3.0, 3.0], wide.2)
            .unwrap_err();
        assert!(
            err.contains("knee") && err.contains("joint limits"),
            "{err}"
        );
        let err = r
            .check(&robot, 0.001, 5.0, wide.0, wide.1, [0.5, 30.0])
            .unwrap_err();
        assert!(err.contains("hip") && err.contains("velocity"), "{err}");
        let err = r
            .check(&robot, 0.001, 8.0, wide.0, wide.1, wide.2)
            .unwrap_err();
        assert!(err.contains("--duration"), "{err}");
    }

    #[test]
    fn files_are_read_by_kind_and_bad_ones_named() {
        let dir = std::env::temp_dir().join(format!("leg-driver-ref-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp");
        let write = |name: &str, text: &str| {
            let p = dir.join(name);
            std::fs::write(&p, text).expect("write");
            p
        };
        let j = write(
            "j.toml",
            "kind = \"joint_multisine\"\nduration = 5.0\nfade = 1.0\nrest = [0.5, -1.0]\nhip = [\n  { frequency = 0.7, amplitude = 0.2, phase = 1.0 },\n]\nknee = [{ frequency = 1.1, amplitude = 0.3, phase = 0.3 }]\n",
        );
        assert_eq!(load(&j).expect("reads"), Reference::Joints(sweep()));
        let h = write(
            "h.toml",
            "kind = \"sequence\"\nparts = [{ kind = \"hold\", h = 0.3, duration = 1.0 }, { kind = \"sine\", h0 = 0.3, amplitude = 0.02, frequency = 1.5, duration = 2.0 }]\n",
        );
        assert!(matches!(load(&h).expect("reads"), Reference::Height(_)));
        let bad = write("b.toml", "kind = \"spiral\"\n");
        assert!(load(&bad).unwrap_err().to_string().contains("spiral"));
        let typo = write(
            "t.toml",
            "kind = \"joint_multisine\"\nduration = 5.0\nrest = [0.5, -1.0]\nhip = []\nknee = []\nfrequency = 3\n",
        );
        assert!(load(&typo).unwrap_err().to_string().contains("frequency"));
        std::fs::remove_dir_all(&dir).ok();
    }
}
