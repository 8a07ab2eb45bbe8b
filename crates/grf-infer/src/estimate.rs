//! The estimator interface shared by the learned estimator and the model-based observers.

use leg_model::JointState;

/// One GRF estimate, produced once per control tick.
///
/// Values are vertical ground reaction force in newtons (N), positive pushing the foot up.
/// When `valid` is false the numbers are NaN, so they cannot be used by accident.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Stage-1 estimate (simulation-trained network, or an observer's estimate), N.
    pub stage1: f64,
    /// Stage-2 (Sim2Real bridge) estimate, N; NaN when the estimator has no bridge or the
    /// estimate is invalid. Equal to `stage1` while the bridge's stance gate is closed
    /// (`BridgeNet::stance_min`: a stage-1 value in its window below the gate).
    pub bridged: f64,
    /// False when the input (or the network output) was not finite: the values are NaN then.
    pub valid: bool,
    /// True once every history window the estimate depends on holds real, finite samples
    /// (no warm-up pre-fill, no held-over sample after a bad input).
    pub warm: bool,
}

impl Estimate {
    /// An invalid estimate: all values NaN, `valid = false`.
    pub const INVALID: Estimate = Estimate {
        stage1: f64::NAN,
        bridged: f64::NAN,
        valid: false,
        warm: false,
    };

    /// The best available value, N: the bridged estimate when it is finite, else stage 1.
    pub fn best(&self) -> f64 {
        if self.bridged.is_finite() {
            self.bridged
        } else {
            self.stage1
        }
    }
}

/// Anything that turns one joint-state sample per tick into a GRF estimate.
///
/// Implementations must not allocate, lock or do I/O in [`GrfEstimator::update`]: it runs on the
/// 1 kHz control loop.
pub trait GrfEstimator {
    /// Consume the joint state of this tick and return the estimate for this tick.
    fn update(&mut self, s: &JointState) -> Estimate;
    /// Forget all history, as if freshly constructed.
    fn reset(&mut self);
}
