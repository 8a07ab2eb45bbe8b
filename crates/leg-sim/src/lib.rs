//! # leg-sim
//!
//! rapier2d simulation of the seed paper's 2-DoF point-foot leg on a vertical guide, with the
//! 1 kHz joint PD controller and injectable physical and sensing effects.
//!
//! - [`Plant`]: physics only. `Plant::new(&robot, h0)?` builds the leg standing still at hip
//!   height `h0` (m above the foot centre); `plant.step(tau_commanded: [f64; 2]) -> PlantState`
//!   advances one control period (`robot.control_period`, 1 ms) and returns
//!   `PlantState { t, q, dq, z, dz, grf: [fx, fz], contact }` (SI units). Physical effects
//!   (joint Coulomb and viscous friction, guide friction, torque scale, the thermal torque-constant
//!   drift, extra base mass, knee backlash) act inside. See [`plant`] for the model and solver
//!   settings.
//! - [`PlantBatch`]: many independent legs of one robot in one rapier world, stepped together
//!   (each leg's state bit for bit what a [`Plant`] of its own gives); the dataset runner's
//!   worlds.
//! - [`Sensors`]: sensing effects (state delay, encoder noise, load-cell lag, noise and zero
//!   drift), usable
//!   on their own by the driver's simulated motors.
//! - [`simulate_run`] / [`simulate_dataset`]: the PD controller on Plant + Sensors, producing the
//!   project's measured-log columns; datasets run in parallel with rayon, [`BATCH_LEGS`] runs
//!   per rapier world on each thread, and are bit-for-bit deterministic for a seed (whatever the
//!   thread count or batch size). [`simulate_reference`] runs the same loop on an explicit sampled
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
pub use plant::{LIFT_CLEARANCE, Plant, PlantBatch, PlantConfig, PlantState};
pub use run::{
    BATCH_LEGS, COLUMNS, PlannedRun, RunData, SimOptions, plan_dataset, reference_into,
    reference_rate, run_seed, simulate_dataset, simulate_dataset_with, simulate_planned,
    simulate_planned_batched, simulate_planned_streamed, simulate_reference, simulate_run,
};
pub use sensors::{Measured, Sensors};
pub use sets::{SET_NAMES, trajectory_set, trajectory_set_within};
pub use thermal::Thermal;
