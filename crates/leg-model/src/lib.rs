//! # leg-model
//!
//! The shared description of the seed paper's 2-DoF point-foot leg (An & Lee, PeerJ CS 2023):
//! a base carriage on a passive vertical linear guide, a hip pitch joint and a belt-driven knee
//! pitch joint, and a ball foot on flat ground.
//!
//! Everything downstream (the rapier simulator, the estimators, the observers, the driver and the
//! close-the-loop identification) reads the robot from here, so that one file describes one leg.
//!
//! Conventions (SI units throughout):
//! - `q1` hip angle, 0 = thigh straight down, positive rotates the thigh forward (+x);
//! - `q2` knee angle relative to the thigh;
//! - `h = l1 cos q1 + l2 cos(q1 + q2)` is the hip height above the foot centre;
//! - the GRF is the force the ground exerts on the foot, `grf` its vertical (+z, up) component;
//! - the foot is a ball of radius `r` at the calf tip that rolls in stance (the contact point
//!   moves by `r` times the calf rotation), see [`kinematics`];
//! - the authors' URDF joints turn about -y, so a positive URDF angle swings the link from
//!   straight down towards +x, as `q1`/`q2` here: their RaiSim `q_hip` is `q1` and `q_knee` is
//!   `q2` (stance `q_hip ~ +1.05`, `q_knee ~ -2.14` rad: `h ~ 0.22 m`, foot under the hip). Their
//!   RaiSim GRF is reproduced by [`dynamics::implied_grf_joint`] on [`Robot::authors`] to
//!   about 3 mN RMS.
//!
//! Modules: [`robot`] (parameters, built-in robots, TOML/URDF loading, validation),
//! [`effects`] (the vocabulary of physical effects), [`kinematics`] (FK, IK, Jacobian),
//! [`dynamics`] (mass matrix, bias forces, implied GRF), [`trajectory`] (hip-height references),
//! [`state`] (joint state samples), [`rng`] (seeded random numbers for every crate).

pub mod dynamics;
pub mod effects;
pub mod error;
pub mod kinematics;
pub mod rng;
pub mod robot;
pub mod state;
pub mod trajectory;
mod urdf;

pub use effects::Effects;
pub use error::ModelError;
pub use robot::Robot;
pub use state::JointState;
pub use trajectory::Trajectory;

/// Standard gravity, m/s^2.
pub const GRAVITY: f64 = 9.81;
