//! Typed errors of the simulator.

use leg_model::ModelError;
use thiserror::Error;

/// Everything that can go wrong when building or running a simulation.
#[derive(Debug, Error)]
pub enum SimError {
    /// The robot, an effect or a trajectory is invalid (the message names the field).
    #[error(transparent)]
    Model(#[from] ModelError),
    /// A parameter of the simulator itself is invalid.
    #[error("simulator parameter `{name}`: {reason}")]
    Parameter {
        /// The parameter name.
        name: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The rapier multibody could not be built (a joint was refused).
    #[error("cannot build the rapier model: {0}")]
    Build(&'static str),
    /// The state became non-finite or left the physically possible range.
    #[error("run {run}: simulation diverged at t = {t} s ({what})")]
    Diverged {
        /// Run index in the dataset (0 for a single run).
        run: usize,
        /// Simulated time, s.
        t: f64,
        /// Which quantity.
        what: &'static str,
    },
    /// A dataset was asked for more samples than its trajectories provide.
    #[error("asked for {requested} samples but the trajectories give only {available}")]
    NotEnoughSamples {
        /// Requested rows.
        requested: usize,
        /// Rows the trajectories provide at the control period.
        available: usize,
    },
    /// The caller stopped the simulation (its stop flag was set) before it finished.
    #[error("simulation stopped before it finished")]
    Stopped,
}
