//! Allocation-free two-stage MLP ground-reaction-force estimator loading safetensors weights
//! trained in torch (format `grf-mlp/1`, see `docs/weights-format.md`).
//!
//! - [`Mlp`]: the f32 engine (column-major padded weights, AVX2+FMA kernels behind runtime
//!   detection with a portable fallback, a fast swish with a tested error bound); averaged
//!   ensembles of eight narrow members run one member per SIMD lane ([`lanes`]).
//! - [`ModelFile`]: the loader (typed [`LoadError`]s, never panics on bad bytes).
//! - [`TwoStageEstimator`]: stage 1 on joint-state histories plus the optional Sim2Real bridge,
//!   implementing [`GrfEstimator`]; see [`two_stage`] for warm-up and bad-input rules;
//!   [`drift`]: the bridge's thermal-drift correction and its run-time state.
//! - [`capi`]: the C ABI (`libgrf_infer.so` / `.a`, header `include/grf_infer.h`).
//! - [`bench`](mod@bench): timing helpers for any [`GrfEstimator`]; [`alloc_probe`]: the
//!   per-thread allocation count behind the no-allocation tests; [`report`]: the command-line
//!   tools' error reports.

#![warn(missing_docs)]

pub mod act;
pub mod alloc_probe;
pub mod bench;
pub mod capi;
pub mod drift;
pub mod error;
pub mod estimate;
pub mod features;
pub mod kernel;
pub mod lanes;
pub mod mlp;
pub mod model;
pub mod prior;
pub mod report;
pub mod two_stage;

pub use act::Activation;
pub use drift::ThermalDrift;
pub use error::LoadError;
pub use estimate::{Estimate, GrfEstimator};
pub use features::{BridgeFeatures, Ring, Signal, Stage1Features, Window};
pub use kernel::Isa;
pub use leg_model::JointState;
pub use mlp::{LinearSpec, Mlp};
pub use model::{BridgeNet, FORMAT, ModelFile, Stage1Net};
pub use prior::StaticMapPrior;
pub use two_stage::TwoStageEstimator;

/// Stage-1 layer sizes of the paper (14 inputs, 9 linear layers of 32, 1 output).
pub const PAPER_STAGE1_SIZES: [usize; 10] = [14, 32, 32, 32, 32, 32, 32, 32, 32, 1];
/// Bridge layer sizes of the paper (20 inputs, 6 hidden layers of 8, 1 output).
pub const PAPER_BRIDGE_SIZES: [usize; 8] = [20, 8, 8, 8, 8, 8, 8, 1];
