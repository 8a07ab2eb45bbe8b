//! The two-stage estimator: stage 1 on joint-state histories, then the optional Sim2Real bridge
//! on the history of stage-1 outputs.
//!
//! # Warm-up
//! On the first finite sample after construction or [`GrfEstimator::reset`], both histories are
//! filled with that sample (and its stage-1 output), so estimates are produced from the first
//! tick on. `Estimate::warm` stays false until every value in both windows is a real sample:
//! `max_lag + 1` good ticks for stage 1 (41 for the authors' 40 ms lag), plus `(count - 1) *
//! interval` ticks for the bridge (380 for 20 x 20 ms).
//!
//! # Stance gate
//! A bridge with `stance_min` ([`BridgeNet::stance_min`]) answers only while its whole window
//! of stage-1 outputs is at least that force; otherwise the two-stage estimate is the newest
//! stage-1 estimate (in flight, with stage 1 floored at 0 N, that is 0 N).
//!
//! # Drift correction
//! A bridge with a `bridge.drift` ([`crate::drift`]) gets a thermal state, advanced by every
//! finite stage-1 output from 0 at construction or [`GrfEstimator::reset`] (a cold motor) and
//! held over invalid samples; its correction is added to the bridged estimate while the stance
//! gate is open.
//!
//! # Bad input
//! A joint state with a NaN or Inf component gives [`Estimate::INVALID`] (values NaN, `valid =
//! false`) and is not pushed: the last finite sample is pushed again in its place (sample and
//! hold, keeping the lags aligned in time) and the last finite stage-1 output likewise. Estimates
//! are valid again from the next finite sample on; `warm` is false until the windows hold only
//! real samples again. A finite input that makes a network output non-finite is treated the
//! same way (the bad output is never pushed into the bridge history). Bad samples before any
//! finite one are simply skipped.

use std::collections::BTreeMap;
use std::path::Path;

use leg_model::JointState;

use crate::error::LoadError;
use crate::estimate::{Estimate, GrfEstimator};
use crate::features::{Ring, Signal, Window};
use crate::kernel::Isa;
use crate::model::{BridgeNet, ModelFile, Stage1Net};

/// Stage 1 plus optional bridge, with preallocated histories; `update` never allocates.
#[derive(Debug, Clone)]
pub struct TwoStageEstimator {
    s1: Stage1Net,
    bridge: Option<BridgeNet>,
    /// Joint-state history as f32 components (q1, q2, dq1, dq2, tau1, tau2).
    hist: Ring<[f32; Signal::COUNT]>,
    /// Per stage-1 input column, how far its value sits before the end of the newest row in
    /// `hist`'s flat storage ([`Ring::flat`]): `(lag + 1) COUNT - component` values, lag in
    /// ticks.
    plan: Vec<usize>,
    /// The bridge's window of stage-1 outputs.
    yhist: Window,
    seeded: bool,
    y_seeded: bool,
    last_y: f32,
    /// Thermal state of the bridge's drift correction (dimensionless; 0 when cold).
    theta: f64,
    good: usize,
    need: usize,
    metadata: BTreeMap<String, String>,
}

impl TwoStageEstimator {
    /// Build from a stage-1 network and an optional bridge (periods must agree).
    pub fn from_parts(
        s1: Stage1Net,
        bridge: Option<BridgeNet>,
    ) -> Result<TwoStageEstimator, LoadError> {
        let max_lag = s1.features.max_lag;
        let hist = Ring::new(max_lag + 1, [0.0f32; Signal::COUNT]);
        let plan = s1
            .features
            .columns
            .iter()
            .map(|(sig, lag)| ((*lag).min(max_lag) + 1) * Signal::COUNT - sig.index())
            .collect();
        let mut e = TwoStageEstimator {
            s1,
            bridge: None,
            hist,
            plan,
            yhist: Window::new(1, 1),
            seeded: false,
            y_seeded: false,
            last_y: 0.0,
            theta: 0.0,
            good: 0,
            need: 0,
            metadata: BTreeMap::new(),
        };
        e.set_bridge(bridge)?;
        Ok(e)
    }

    /// Build from a parsed file; it must hold stage 1 (the bridge is optional).
    pub fn from_model(m: ModelFile) -> Result<TwoStageEstimator, LoadError> {
        let s1 = m
            .stage1
            .ok_or_else(|| LoadError::MissingStage("stage1".into()))?;
        let mut e = TwoStageEstimator::from_parts(s1, m.bridge)?;
        e.metadata = m.metadata;
        Ok(e)
    }

    /// Load from safetensors bytes.
    pub fn from_bytes(bytes: &[u8]) -> Result<TwoStageEstimator, LoadError> {
        TwoStageEstimator::from_model(ModelFile::from_bytes(bytes)?)
    }

    /// Load from a safetensors file; errors name the file.
    pub fn from_file(path: impl AsRef<Path>) -> Result<TwoStageEstimator, LoadError> {
        let path = path.as_ref();
        let m = ModelFile::from_file(path)?;
        TwoStageEstimator::from_model(m).map_err(|e| e.in_file(path))
    }

    /// Replace (or remove) the bridge, e.g. with one trained separately; resets the histories.
    pub fn set_bridge(&mut self, bridge: Option<BridgeNet>) -> Result<(), LoadError> {
        if let Some(b) = &bridge
            && b.features.period_ms != self.s1.features.period_ms
        {
            {
                return Err(LoadError::Features {
                    stage: "bridge".into(),
                    reason: format!(
                        "period_ms {} differs from stage1's {}",
                        b.features.period_ms, self.s1.features.period_ms
                    ),
                });
            }
        }
        let span = bridge.as_ref().map_or(0, |b| b.features.span());
        self.yhist = bridge.as_ref().map_or(Window::new(1, 1), |b| {
            Window::new(b.features.count, b.features.step)
        });
        self.need = self.s1.features.max_lag + 1 + span;
        self.bridge = bridge;
        self.reset();
        Ok(())
    }

    /// Stage 1.
    pub fn stage1(&self) -> &Stage1Net {
        &self.s1
    }

    /// Stage 1, mutable (e.g. to evaluate precomputed rows).
    pub fn stage1_mut(&mut self) -> &mut Stage1Net {
        &mut self.s1
    }

    /// The bridge, if any.
    pub fn bridge(&self) -> Option<&BridgeNet> {
        self.bridge.as_ref()
    }

    /// The bridge, mutable.
    pub fn bridge_mut(&mut self) -> Option<&mut BridgeNet> {
        self.bridge.as_mut()
    }

    /// The file's metadata (empty when built from parts).
    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.metadata
    }

    /// The thermal state of the bridge's drift correction (0 without one, or when cold).
    pub fn drift_state(&self) -> f64 {
        self.theta
    }

    /// Good ticks needed before `warm` is true.
    pub fn warmup_ticks(&self) -> usize {
        self.need
    }

    /// Select the instruction set of both networks; false if this CPU cannot run it.
    pub fn set_isa(&mut self, isa: Isa) -> bool {
        let ok = self.s1.mlp.set_isa(isa);
        match &mut self.bridge {
            Some(b) => ok && b.mlp.set_isa(isa),
            None => ok,
        }
    }

    #[inline]
    fn invalid(&mut self) -> Estimate {
        self.good = 0;
        if self.seeded {
            let held = self.hist.ago(0);
            self.hist.push(held);
        }
        if self.y_seeded {
            self.yhist.push(self.last_y);
        }
        Estimate::INVALID
    }

    /// Run the whole log through [`GrfEstimator::update`] from a reset, one estimate per sample
    /// (offline evaluation; allocates the result). Leaves the state after the last sample.
    pub fn estimate_batch(&mut self, states: &[JointState]) -> Vec<Estimate> {
        self.reset();
        states.iter().map(|s| self.update(s)).collect()
    }
}

impl Stage1Net {
    /// Evaluate precomputed feature rows (row-major, `n_cols` = the network's inputs, e.g. the
    /// first 14 columns of the authors' RaiSim CSV). A row with a non-finite value gives NaN.
    pub fn eval_rows(&mut self, rows: &[f64], n_cols: usize) -> Result<Vec<f64>, LoadError> {
        let n_in = self.mlp.in_dim();
        if n_cols != n_in {
            return Err(LoadError::Input(format!(
                "rows have {n_cols} columns, stage 1 takes {n_in}"
            )));
        }
        if !rows.len().is_multiple_of(n_cols) {
            return Err(LoadError::Input(format!(
                "{} values do not split into rows of {n_cols}",
                rows.len()
            )));
        }
        Ok(rows
            .chunks_exact(n_cols)
            .map(|row| {
                if row.iter().all(|v| v.is_finite()) {
                    for (d, v) in self.mlp.input_mut().iter_mut().zip(row) {
                        *d = *v as f32;
                    }
                    self.run() as f64
                } else {
                    f64::NAN
                }
            })
            .collect())
    }
}

impl BridgeNet {
    /// Run the bridge alone over a series of stage-1 outputs (one per tick), with the same
    /// history rules as the online estimator: pre-filled with the first finite value, a
    /// non-finite value gives NaN and the last finite value is held in its place; the drift's
    /// thermal state (if any) starts cold at the first value and holds over non-finite ones.
    pub fn series(&mut self, y: &[f64]) -> Vec<f64> {
        let f = self.features;
        let mut ring = Window::new(f.count, f.step);
        let mut seeded = false;
        let mut last = 0.0f32;
        let mut theta = 0.0f64;
        y.iter()
            .map(|&v| {
                if !v.is_finite() {
                    if seeded {
                        ring.push(last);
                    }
                    return f64::NAN;
                }
                let v = v as f32;
                if seeded {
                    ring.push(v);
                } else {
                    ring.fill(v);
                    seeded = true;
                }
                last = v;
                if let Some(d) = &self.drift {
                    d.step(&mut theta, v);
                }
                for (d, v) in self.mlp.input_mut().iter_mut().zip(ring.values()) {
                    *d = *v;
                }
                let out = self.run_at(theta);
                if out.is_finite() { out } else { f64::NAN }
            })
            .collect()
    }
}

impl GrfEstimator for TwoStageEstimator {
    #[inline]
    fn update(&mut self, s: &JointState) -> Estimate {
        if !s.is_finite() {
            return self.invalid();
        }
        let c = Signal::components(s);
        if self.seeded {
            self.hist.push(c);
        } else {
            self.hist.fill(c);
            self.seeded = true;
        }
        let (flat, end) = self.hist.flat();
        let input = self.s1.mlp.input_mut();
        for (d, &back) in input.iter_mut().zip(self.plan.iter()) {
            *d = flat[end - back];
        }
        let y = self.s1.run();
        if !y.is_finite() {
            return self.invalid();
        }
        if self.y_seeded {
            self.yhist.push(y);
        } else {
            self.yhist.fill(y);
            self.y_seeded = true;
        }
        self.last_y = y;
        let bridged = match &mut self.bridge {
            Some(b) => {
                if let Some(d) = &b.drift {
                    d.step(&mut self.theta, y);
                }
                for (d, v) in b.mlp.input_mut().iter_mut().zip(self.yhist.values()) {
                    *d = *v;
                }
                let b = b.run_at(self.theta);
                if !b.is_finite() {
                    self.good = 0;
                    return Estimate::INVALID;
                }
                b
            }
            None => f64::NAN,
        };
        self.good = self.good.saturating_add(1);
        Estimate {
            stage1: y as f64,
            bridged,
            valid: true,
            warm: self.good >= self.need,
        }
    }

    fn reset(&mut self) {
        self.seeded = false;
        self.y_seeded = false;
        self.good = 0;
        self.last_y = 0.0;
        self.theta = 0.0;
    }
}
