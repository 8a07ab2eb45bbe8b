//! # leg-sim
//!
//! rapier2d simulation of the seed paper's 2-DoF point-foot leg on a vertical guide, with the
//! 1 kHz joint PD controller and injectable physical and sensing effects.
//!
//! - [`Plant`]: physics only. `Plant::new(&robot, h0)?` builds the leg standing still at hip
//!   height `h0` (m above the foot centre); `plant.step(tau_commanded: [f64; 2]) -> PlantState`
//!   advances one control period (`robot.control_period`, 1 ms) and returns
//!   `PlantState { t, q, dq, z, dz, grf: [fx, fz], contact }` (SI units). Physical effects
//!   (joint Coulomb and viscous friction, guide friction, torque scale, the thermal torque-constant drift,
//!   extra base mass, knee backlash) act inside. See [`plant`] for the model and solver settings.
//! - [`Sensors`]: sensing effects (state delay, encoder noise, load-cell lag, noise and zero drift), usable
//!   on their own by the driver's simulated motors.
//! - [`simulate_run`] / [`simulate_dataset`]: the PD controller on Plant + Sensors, producing the
//!   project's measured-log columns; datasets run in parallel with rayon and are bit-for-bit
//!   deterministic for a seed. [`simulate_reference`] runs the same loop on an explicit sampled
//!   hip-height reference (e.g. to replay a logged motion); [`simulate_lifted`] runs it on the
//!   lifted leg (carriage held, foot in the air) tracking a joint-space reference.

#![warn(missing_docs)]

pub mod error;
pub mod lifted;
pub mod plant;
pub mod run;
pub mod sensors;
pub mod sets;
pub mod thermal;

pub use error::SimError;
pub use lifted::{lifted_into, simulate_lifted};
pub use plant::{LIFT_CLEARANCE, Plant, PlantConfig, PlantState};
pub use run::{
    COLUMNS, PlannedRun, RunData, SimOptions, plan_dataset, reference_into, reference_rate,
    run_seed, simulate_dataset, simulate_dataset_with, simulate_planned, simulate_reference,
    simulate_run,
};
pub use sensors::{Measured, Sensors};
pub use sets::{SET_NAMES, trajectory_set, trajectory_set_within};
pub use thermal::Thermal;
