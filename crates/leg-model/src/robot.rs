//! Robot parameters: the built-in robots, loading from TOML and URDF, and validation.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::effects::{EFFECT_NAMES, Effects};
use crate::error::ModelError;

/// A rigid link of the planar chain.
///
/// The link frame has its origin at the proximal joint; the link points from that joint to the
/// distal one (the knee for the thigh, the foot centre for the calf).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Link {
    /// Mass, kg (> 0).
    pub mass: f64,
    /// Joint-to-joint length, m (> 0).
    pub length: f64,
    /// Distance of the centre of mass from the proximal joint along the link, m (0..=length).
    pub com: f64,
    /// Rotational inertia about the centre of mass, about the pitch axis, kg m^2 (>= 0).
    pub inertia: f64,
}

impl Link {
    /// A uniform rod: centre of mass at mid-length, inertia `m l^2 / 12`.
    pub fn uniform_rod(mass: f64, length: f64) -> Self {
        Self {
            mass,
            length,
            com: 0.5 * length,
            inertia: mass * length * length / 12.0,
        }
    }
}

/// An actuated revolute joint with its motor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Joint {
    /// Lower joint limit, rad.
    pub lower: f64,
    /// Upper joint limit, rad (> lower).
    pub upper: f64,
    /// Motor gear ratio (output turns per rotor turn inverted: rotor speed = ratio * joint speed).
    pub gear_ratio: f64,
    /// Rotor inertia on the motor side, kg m^2; reflected to the joint as `rotor_inertia * ratio^2`.
    pub rotor_inertia: f64,
    /// Continuous torque limit at the joint, N m; the PD controller clips to it.
    pub torque_limit: f64,
    /// Peak torque of the motor at the joint, N m (>= torque_limit).
    pub peak_torque: f64,
}

impl Joint {
    /// Reflected rotor inertia (armature) at the joint, kg m^2.
    pub fn armature(&self) -> f64 {
        self.rotor_inertia * self.gear_ratio * self.gear_ratio
    }
}

/// Joint-space PD controller gains (the paper's host-side PD).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PdGains {
    /// Proportional gain, N m/rad.
    pub kp: f64,
    /// Derivative gain, N m s/rad.
    pub kd: f64,
}

/// The complete description of a 2-DoF leg on a vertical linear guide.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Robot {
    /// Human-readable name.
    pub name: String,
    /// Mass moving with the carriage that does not rotate with the hip, kg (> 0).
    pub base_mass: f64,
    /// Thigh (hip to knee).
    pub thigh: Link,
    /// Calf (knee to foot centre).
    pub calf: Link,
    /// Foot sphere radius, m (> 0); the sphere is centred at the calf tip.
    pub foot_radius: f64,
    /// Foot-ground Coulomb friction coefficient (> 0).
    pub foot_friction: f64,
    /// Hip joint and motor.
    pub hip: Joint,
    /// Knee joint and motor.
    pub knee: Joint,
    /// PD gains (same on both joints, as in the paper).
    pub gains: PdGains,
    /// Control period, s (> 0); 1 ms in the paper.
    pub control_period: f64,
    /// Gravitational acceleration, m/s^2 (> 0).
    pub gravity: f64,
    /// Physical effects beyond the nominal model (all off by default).
    #[serde(default)]
    pub effects: Effects,
}

impl Default for Robot {
    /// The seed paper's robot.
    fn default() -> Self {
        Self::seed()
    }
}

impl Robot {
    /// The seed paper's leg: base 2.948 kg, thigh 0.349 kg and calf 0.303 kg uniform rods of
    /// 0.23 m, foot sphere 0.015 m, motors with gear ratio 9 and rotor inertia 0.00034 kg m^2,
    /// 13 N m continuous (45 N m peak), Kp 70, Kd 2.5, 1 kHz control.
    pub fn seed() -> Self {
        let motor = |lower_deg: f64, upper_deg: f64| Joint {
            lower: lower_deg.to_radians(),
            upper: upper_deg.to_radians(),
            gear_ratio: 9.0,
            rotor_inertia: 0.00034,
            torque_limit: 13.0,
            peak_torque: 45.0,
        };
        Self {
            name: "seed".into(),
            base_mass: 2.948,
            thigh: Link::uniform_rod(0.349, 0.23),
            calf: Link::uniform_rod(0.303, 0.23),
            foot_radius: 0.015,
            foot_friction: 2.0,
            hip: motor(-180.0, 180.0),
            knee: motor(-160.0, 160.0),
            gains: PdGains { kp: 70.0, kd: 2.5 },
            control_period: 0.001,
            gravity: crate::GRAVITY,
            effects: Effects::default(),
        }
    }

    /// Mass of everything that moves on the guide (base, thigh, calf, extra base mass), kg.
    pub fn total_mass(&self) -> f64 {
        self.base_mass + self.effects.extra_base_mass + self.thigh.mass + self.calf.mass
    }

    /// Longest reach l1 + l2, m.
    pub fn reach(&self) -> f64 {
        self.thigh.length + self.calf.length
    }

    /// Mass of the base carriage including the `extra_base_mass` effect, kg.
    pub fn base_mass_total(&self) -> f64 {
        self.base_mass + self.effects.extra_base_mass
    }

    /// Total weight of everything on the guide, N (`total_mass * gravity`).
    pub fn weight(&self) -> f64 {
        self.total_mass() * self.gravity
    }

    /// The range of hip heights above the foot centre `(h_min, h_max)`, m, that the leg reaches
    /// with the foot under the hip and the knee inside its joint limits.
    ///
    /// `h_max = l1 + l2` (straight leg); `h_min` is set by the knee limit (the most bent knee,
    /// `q2 = max(knee.lower, -pi)`) and, for unequal links, by `|l1 - l2|`.
    pub fn height_range(&self) -> (f64, f64) {
        let (l1, l2) = (self.thigh.length, self.calf.length);
        // Most negative knee angle allowed (the knee bends backwards: q2 < 0).
        let q2 = self.knee.lower.clamp(-std::f64::consts::PI, 0.0);
        let h_min = (l1 * l1 + l2 * l2 + 2.0 * l1 * l2 * q2.cos())
            .max(0.0)
            .sqrt();
        (h_min.max((l1 - l2).abs()), l1 + l2)
    }

    /// The same robot with every joint's range shrunk by `margin` rad at both ends: the robot
    /// to plan motions for when the commanded joints should stay `margin` off their stops
    /// (under load the PD controller sags past its reference, and on the authors' robot a
    /// sine commanded 2.6 degrees off the knee stop rests on it). Simulate with the robot
    /// itself, whose stops stay where they are.
    ///
    /// Errors when `margin` is negative or not finite, or leaves a joint no range.
    pub fn with_joint_margin(&self, margin: f64) -> Result<Robot, ModelError> {
        if !(margin.is_finite() && margin >= 0.0) {
            return Err(invalid(
                "joint_margin",
                &format!("{margin} rad: must be a non-negative finite number"),
            ));
        }
        let mut planned = self.clone();
        for (name, joint) in [("hip", &mut planned.hip), ("knee", &mut planned.knee)] {
            if joint.upper - joint.lower <= 2.0 * margin {
                return Err(invalid(
                    "joint_margin",
                    &format!(
                        "{margin} rad leaves the {name} no range ({} .. {} rad)",
                        joint.lower, joint.upper
                    ),
                ));
            }
            joint.lower += margin;
            joint.upper -= margin;
        }
        Ok(planned)
    }

    /// The paper authors' RaiSim robot (`canine_leg_left.urdf`, An & Lee, PeerJ CS 2023) as
    /// built-in constants: base (`hip_1`) 0.7835 kg; thigh = `hip_2` (0.7835 kg) + `upper_leg`
    /// (0.221 kg) merged, centre of mass at the hip, pitch inertia 0.000940592 + 0.000990817
    /// kg m^2; calf (`lower_leg`) 0.221 kg, centre of mass at the knee, pitch inertia
    /// 0.000990817 kg m^2; both links 0.23 m, foot sphere 0.015 m; total moving mass 2.009 kg.
    /// No armature (rotor inertia 0), torque limit 20 N m, Kp 70, Kd 2.5, 1 ms control period.
    ///
    /// The URDF joint axes are -y: a positive URDF angle moves the link from straight down
    /// towards +x, which is this crate's sign convention, so the authors' `q_hip` is `q1` and
    /// their `q_knee` is `q2` (their RaiSim stance `q_hip ~ 1.05`, `q_knee ~ -2.14` rad gives
    /// `h ~ 0.22 m` with the foot under the hip).
    /// [`Robot::from_urdf_file`] on the shared URDF reproduces this robot.
    pub fn authors() -> Self {
        let hip_2_mass = 0.7835;
        let upper_leg_mass = 0.221;
        let leg_iyy = 0.000990817;
        Self {
            name: "authors".into(),
            base_mass: 0.7835,
            thigh: Link {
                mass: hip_2_mass + upper_leg_mass,
                length: 0.23,
                com: 0.0,
                inertia: 0.000940592 + leg_iyy,
            },
            calf: Link {
                mass: 0.221,
                length: 0.23,
                com: 0.0,
                inertia: leg_iyy,
            },
            foot_radius: 0.015,
            foot_friction: 2.0,
            hip: authors_joint(-180.0, 180.0),
            knee: authors_joint(-160.0, 160.0),
            gains: PdGains { kp: 70.0, kd: 2.5 },
            control_period: 0.001,
            gravity: crate::GRAVITY,
            effects: Effects::default(),
        }
    }

    /// A built-in robot or a file: `default` or `seed` (the seed paper's robot), `authors` (the
    /// authors' RaiSim robot), or a path ending in `.toml` or `.urdf`.
    pub fn load(spec: &str) -> Result<Self, ModelError> {
        match spec {
            "default" | "seed" => Ok(Self::seed()),
            "authors" => Ok(Self::authors()),
            path => {
                let lower = path.to_ascii_lowercase();
                if lower.ends_with(".toml") {
                    Self::from_toml_file(path)
                } else if lower.ends_with(".urdf") {
                    Self::from_urdf_file(path)
                } else {
                    Err(ModelError::InvalidField {
                        field: "robot".into(),
                        reason: format!(
                            "`{spec}` is neither `default`, `seed`, `authors` nor a .toml or .urdf file"
                        ),
                    })
                }
            }
        }
    }

    /// [`Robot::load`] for a spec written in a file (a driver config, say): a relative path is
    /// taken relative to `base`, the directory of that file (`None`: the working directory).
    /// The built-in names are never paths.
    pub fn load_relative(spec: &str, base: Option<&Path>) -> Result<Self, ModelError> {
        match base {
            Some(dir)
                if !matches!(spec, "default" | "seed" | "authors")
                    && Path::new(spec).is_relative() =>
            {
                Self::load(&dir.join(spec).to_string_lossy())
            }
            _ => Self::load(spec),
        }
    }

    /// Parse a robot from TOML text (the format [`Robot::to_toml_string`] writes) and validate
    /// it. Unknown and missing fields are errors that name the field.
    pub fn from_toml_str(text: &str) -> Result<Self, ModelError> {
        Self::parse_toml(text, "<string>")
    }

    /// Read a robot TOML file and validate it.
    pub fn from_toml_file(path: impl AsRef<Path>) -> Result<Self, ModelError> {
        let path = path.as_ref();
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ModelError::Io {
            path: shown.clone(),
            source,
        })?;
        Self::parse_toml(&text, &shown)
    }

    fn parse_toml(text: &str, shown: &str) -> Result<Self, ModelError> {
        let robot: Robot = toml::from_str(text).map_err(|e| ModelError::Toml {
            path: shown.to_string(),
            message: match dotted_field(text, &e) {
                Some(field) => format!("field `{field}`: {}", e.to_string().trim_end()),
                None => e.to_string().trim_end().to_string(),
            },
        })?;
        robot.validate()?;
        Ok(robot)
    }

    /// The robot as TOML text (all fields, effects included), readable by
    /// [`Robot::from_toml_str`].
    pub fn to_toml_string(&self) -> Result<String, ModelError> {
        toml::to_string(self).map_err(|e| ModelError::Toml {
            path: "<string>".into(),
            message: e.to_string(),
        })
    }

    /// Write the robot as a TOML file.
    pub fn save_toml(&self, path: impl AsRef<Path>) -> Result<(), ModelError> {
        let path = path.as_ref();
        let text = self.to_toml_string()?;
        std::fs::write(path, text).map_err(|source| ModelError::Io {
            path: path.display().to_string(),
            source,
        })
    }

    /// Load the leg from a URDF file (with the `urdf-rs` crate) and validate it.
    ///
    /// Expected chain: a prismatic joint along z (the guide) whose child is the base carriage,
    /// a revolute hip joint, then a revolute knee joint, both with a pitch axis along +-y. Links
    /// rigidly fixed to a moving link are merged into it (masses summed, centres of mass
    /// combined, pitch inertias moved to the merged centre of mass with the parallel-axis
    /// theorem); links fixed to the world are not part of the moving mass. Links without an
    /// inertial origin have their centre of mass at their frame origin (the joint). Link lengths
    /// come from the knee joint origin (thigh) and the foot sphere collision centre (calf); the
    /// foot radius is that sphere's. Joint limits and efforts are taken when the URDF gives
    /// them; otherwise the authors' values (see [`Robot::authors`]). The controller settings,
    /// which a URDF does not hold, are the authors' (Kp 70, Kd 2.5, 1 ms, no armature).
    pub fn from_urdf_file(path: impl AsRef<Path>) -> Result<Self, ModelError> {
        let robot = crate::urdf::robot_from_urdf_file(path.as_ref())?;
        robot.validate()?;
        Ok(robot)
    }

    /// Check every field; the error names the dotted field (e.g. `thigh.mass`).
    ///
    /// Rules: all numbers finite; masses and lengths positive; centre of mass within the link
    /// (`0 <= com <= length`); inertias, rotor inertias and gains non-negative; joint limits
    /// ordered (`lower < upper`); gear ratio, torque limits, foot radius, foot friction, control
    /// period and gravity positive; `peak_torque >= torque_limit`; the foot radius shorter than
    /// the calf; the effects valid and `effects.state_delay` a whole number of control periods.
    pub fn validate(&self) -> Result<(), ModelError> {
        if self.name.trim().is_empty() {
            return Err(invalid("name", "must not be empty"));
        }
        positive("base_mass", self.base_mass)?;
        for (prefix, link) in [("thigh", &self.thigh), ("calf", &self.calf)] {
            positive(&format!("{prefix}.mass"), link.mass)?;
            positive(&format!("{prefix}.length"), link.length)?;
            finite(&format!("{prefix}.com"), link.com)?;
            if link.com < 0.0 || link.com > link.length {
                return Err(invalid(
                    &format!("{prefix}.com"),
                    &format!("{} m is outside the link (0..={} m)", link.com, link.length),
                ));
            }
            non_negative(&format!("{prefix}.inertia"), link.inertia)?;
        }
        positive("foot_radius", self.foot_radius)?;
        if self.foot_radius >= self.calf.length {
            return Err(invalid(
                "foot_radius",
                "must be shorter than the calf (calf.length)",
            ));
        }
        positive("foot_friction", self.foot_friction)?;
        for (prefix, joint) in [("hip", &self.hip), ("knee", &self.knee)] {
            finite(&format!("{prefix}.lower"), joint.lower)?;
            finite(&format!("{prefix}.upper"), joint.upper)?;
            if joint.lower >= joint.upper {
                return Err(invalid(
                    &format!("{prefix}.upper"),
                    &format!(
                        "{} rad must be greater than {prefix}.lower ({} rad)",
                        joint.upper, joint.lower
                    ),
                ));
            }
            positive(&format!("{prefix}.gear_ratio"), joint.gear_ratio)?;
            non_negative(&format!("{prefix}.rotor_inertia"), joint.rotor_inertia)?;
            positive(&format!("{prefix}.torque_limit"), joint.torque_limit)?;
            finite(&format!("{prefix}.peak_torque"), joint.peak_torque)?;
            if joint.peak_torque < joint.torque_limit {
                return Err(invalid(
                    &format!("{prefix}.peak_torque"),
                    &format!(
                        "{} N m is below {prefix}.torque_limit ({} N m)",
                        joint.peak_torque, joint.torque_limit
                    ),
                ));
            }
        }
        non_negative("gains.kp", self.gains.kp)?;
        non_negative("gains.kd", self.gains.kd)?;
        positive("control_period", self.control_period)?;
        positive("gravity", self.gravity)?;
        for name in EFFECT_NAMES {
            let value = self.effects.get(name)?;
            let mut probe = Effects::default();
            probe.set(name, value).map_err(|e| match e {
                ModelError::Effect { reason, .. } => invalid(&format!("effects.{name}"), &reason),
                other => other,
            })?;
        }
        let periods = self.effects.state_delay / self.control_period;
        if (periods - periods.round()).abs() > 1e-6 {
            return Err(invalid(
                "effects.state_delay",
                &format!(
                    "{} s is not a whole number of control periods ({} s)",
                    self.effects.state_delay, self.control_period
                ),
            ));
        }
        Ok(())
    }

    /// The state delay as a whole number of control periods.
    pub fn state_delay_ticks(&self) -> usize {
        let periods = self.effects.state_delay / self.control_period;
        if periods.is_finite() && periods > 0.0 {
            periods.round() as usize
        } else {
            0
        }
    }

    /// A copy of this robot with other effects.
    pub fn with_effects(&self, effects: Effects) -> Result<Self, ModelError> {
        let robot = Self {
            effects,
            ..self.clone()
        };
        robot.validate()?;
        Ok(robot)
    }
}

/// The dotted path (`gains.kp`) of the field a TOML "missing field" / "unknown field" error is
/// about: the field name from the message, prefixed by the table header in force at the error.
fn dotted_field(text: &str, e: &toml::de::Error) -> Option<String> {
    let msg = e.message();
    let rest = msg
        .strip_prefix("missing field `")
        .or_else(|| msg.strip_prefix("unknown field `"))?;
    let name = &rest[..rest.find('`')?];
    let at = e.span()?.start.min(text.len());
    let upto = text.get(..at)?;
    let here = text.get(at..)?.lines().next().unwrap_or("");
    // A missing field points at its table header; an unknown one at the key inside the table.
    let header = std::iter::once(here)
        .filter(|l| l.trim_start().starts_with('['))
        .chain(
            upto.lines()
                .rev()
                .filter(|l| l.trim_start().starts_with('[')),
        )
        .next();
    match header {
        Some(h) => {
            let table = h
                .trim()
                .trim_start_matches('[')
                .trim_end_matches(']')
                .trim();
            Some(format!("{table}.{name}"))
        }
        None => Some(name.to_string()),
    }
}

/// A joint of the authors' robot: no armature, 20 N m.
fn authors_joint(lower_deg: f64, upper_deg: f64) -> Joint {
    Joint {
        lower: lower_deg.to_radians(),
        upper: upper_deg.to_radians(),
        gear_ratio: 9.0,
        rotor_inertia: 0.0,
        torque_limit: 20.0,
        peak_torque: 20.0,
    }
}

pub(crate) fn authors_joint_defaults(knee: bool) -> Joint {
    if knee {
        authors_joint(-160.0, 160.0)
    } else {
        authors_joint(-180.0, 180.0)
    }
}

fn invalid(field: &str, reason: &str) -> ModelError {
    ModelError::InvalidField {
        field: field.to_string(),
        reason: reason.to_string(),
    }
}

fn finite(field: &str, value: f64) -> Result<(), ModelError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(invalid(field, &format!("{value} is not a finite number")))
    }
}

fn positive(field: &str, value: f64) -> Result<(), ModelError> {
    finite(field, value)?;
    if value > 0.0 {
        Ok(())
    } else {
        Err(invalid(field, &format!("{value} must be positive")))
    }
}

fn non_negative(field: &str, value: f64) -> Result<(), ModelError> {
    finite(field, value)?;
    if value >= 0.0 {
        Ok(())
    } else {
        Err(invalid(field, &format!("{value} must be non-negative")))
    }
}
