//! Loading `grf-mlp/1` safetensors files (docs/weights-format.md). Never panics on bad bytes.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use safetensors::{Dtype, SafeTensors};

use crate::act::Activation;
use crate::drift::ThermalDrift;
use crate::error::LoadError;
use crate::features::{BridgeFeatures, Stage1Features};
use crate::mlp::{LinearSpec, Mlp};
use crate::prior::StaticMapPrior;

/// The format name stored in the `format` metadata key.
pub const FORMAT: &str = "grf-mlp/1";

/// The stage-1 network with its feature specification.
#[derive(Debug, Clone)]
pub struct Stage1Net {
    /// The network (14 inputs for the authors' features).
    pub mlp: Mlp,
    /// Which joint-state values at which lags form its input.
    pub features: Stage1Features,
    /// Physics prior added to the network's output (`stage1.prior`), if any.
    pub prior: Option<StaticMapPrior>,
    /// Floor of the estimate (`stage1.output_min`), N, if any: a point foot can only push, so
    /// files written by `train-stage1` floor the vertical GRF at 0. A non-finite estimate is
    /// passed through unchanged (it marks the estimate invalid).
    pub output_min: Option<f32>,
}

impl Stage1Net {
    /// Stage 1 of the paper's shapes ([`crate::PAPER_STAGE1_SIZES`], swish, the authors' 14
    /// feature columns, no prior or floor) with deterministic random weights: the benchmarks'
    /// network where no file gives one.
    pub fn paper_random(seed: u64) -> Result<Stage1Net, LoadError> {
        Ok(Stage1Net {
            mlp: Mlp::random(&crate::PAPER_STAGE1_SIZES, Activation::Swish, seed)?,
            features: Stage1Features::authors(),
            prior: None,
            output_min: None,
        })
    }

    /// Evaluate on the network's input buffer (fill [`Mlp::input_mut`] first): the network's
    /// output plus the prior, floored at `output_min`, N. No allocation.
    #[inline]
    pub fn run(&mut self) -> f32 {
        let p = self.prior.map(|p| p.eval(self.mlp.input()));
        let y = self.mlp.run();
        let y = match p {
            Some(p) => (y as f64 + p) as f32,
            None => y,
        };
        match self.output_min {
            Some(m) if y < m => m,
            _ => y,
        }
    }
}

/// An optional force-valued metadata entry (`stage1.output_min`, `bridge.stance_min`): absent,
/// or a finite number, N.
fn optional_force(
    metadata: &BTreeMap<String, String>,
    key: &str,
) -> Result<Option<f32>, LoadError> {
    metadata
        .get(key)
        .map(|text| parse_force(key, text))
        .transpose()
}

/// Parse a force-valued metadata entry: a finite number, N.
fn parse_force(key: &str, text: &str) -> Result<f32, LoadError> {
    let err = |reason: String| LoadError::Metadata {
        key: key.into(),
        reason,
    };
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|_| err(format!("{text:?} is not a number (N)")))?;
    if !v.is_finite() {
        return Err(err(format!("{v} is not a finite force (N)")));
    }
    Ok(v as f32)
}

/// The Sim2Real bridge network with its feature specification.
#[derive(Debug, Clone)]
pub struct BridgeNet {
    /// The network (`count` inputs).
    pub mlp: Mlp,
    /// The window of stage-1 outputs it reads.
    pub features: BridgeFeatures,
    /// Stance gate (`bridge.stance_min`), N, if any: the bridge answers only while every
    /// stage-1 value in its window is at least this. Otherwise (flight, or a window reaching
    /// back into one) the two-stage estimate is the newest stage-1 estimate: a bridge trained
    /// on stance data would only extrapolate there.
    pub stance_min: Option<f32>,
    /// Slow-drift correction (`bridge.drift`), if any: a thermal state driven by the stage-1
    /// estimate whose correction is added to the network's output while the gate is open.
    /// Its state lives with whoever feeds the bridge ([`crate::TwoStageEstimator`],
    /// [`BridgeNet::series`]).
    pub drift: Option<ThermalDrift>,
}

impl BridgeNet {
    /// A bridge without a stance gate or drift correction.
    pub fn new(mlp: Mlp, features: BridgeFeatures) -> Self {
        Self {
            mlp,
            features,
            stance_min: None,
            drift: None,
        }
    }

    /// The paper's bridge ([`crate::PAPER_BRIDGE_SIZES`], swish, 20 x 20 ms) with deterministic
    /// random weights, no gate or drift: the benchmarks' bridge where no file gives one.
    pub fn paper_random(seed: u64) -> Result<BridgeNet, LoadError> {
        Ok(BridgeNet::new(
            Mlp::random(&crate::PAPER_BRIDGE_SIZES, Activation::Swish, seed)?,
            BridgeFeatures::paper(),
        ))
    }

    /// Run on the window already in `mlp`'s input (oldest first, newest last), applying the
    /// stance gate, N; no drift correction. No allocation.
    #[inline]
    pub fn run(&mut self) -> f32 {
        match self.gate_closed() {
            Some(newest) => newest,
            None => self.mlp.run(),
        }
    }

    /// Like [`BridgeNet::run`], with the drift correction at thermal state `theta` added to the
    /// network's output (none without a drift, or while the gate is closed), N. No allocation.
    #[inline]
    pub fn run_at(&mut self, theta: f64) -> f64 {
        if let Some(newest) = self.gate_closed() {
            return newest as f64;
        }
        let input = self.mlp.input();
        let newest = input[input.len() - 1];
        let delta = self.drift.map_or(0.0, |d| d.correction(theta, newest));
        self.mlp.run() as f64 + delta
    }

    /// The newest window value when the stance gate is closed (the estimate is stage 1's).
    #[inline]
    fn gate_closed(&self) -> Option<f32> {
        let m = self.stance_min?;
        let input = self.mlp.input();
        (window_min(input) < m).then_some(input[input.len() - 1])
    }
}

/// The lowest value of `v` (`f32::INFINITY` when empty), without a data-dependent exit (the
/// early-exit loop was a visible share of the update's profile) and in eight independent
/// running minima, so the comparisons do not form one chain as long as the window. NaN is
/// never the minimum (`f32::min`), as with `v < m` per value; the result is the same as one
/// running minimum's (the minimum does not depend on the order).
#[inline]
fn window_min(v: &[f32]) -> f32 {
    let mut lanes = [f32::INFINITY; 8];
    let mut chunks = v.chunks_exact(8);
    for c in &mut chunks {
        for (l, &x) in lanes.iter_mut().zip(c) {
            *l = l.min(x);
        }
    }
    for (l, &x) in lanes.iter_mut().zip(chunks.remainder()) {
        *l = l.min(x);
    }
    lanes.iter().fold(f32::INFINITY, |a, &l| a.min(l))
}

/// A parsed weights file: stage 1, the bridge, or both, and the raw metadata.
#[derive(Debug, Clone)]
pub struct ModelFile {
    /// Stage 1, if the file holds it.
    pub stage1: Option<Stage1Net>,
    /// The bridge, if the file holds it.
    pub bridge: Option<BridgeNet>,
    /// All `__metadata__` entries.
    pub metadata: BTreeMap<String, String>,
}

const STAGES: [&str; 2] = ["stage1", "bridge"];
const NORMS: [&str; 4] = ["in_mean", "in_std", "out_mean", "out_std"];

#[derive(Default)]
struct StageTensors<'a> {
    weights: BTreeMap<usize, safetensors::tensor::TensorView<'a>>,
    biases: BTreeMap<usize, safetensors::tensor::TensorView<'a>>,
    norm: HashMap<&'static str, safetensors::tensor::TensorView<'a>>,
}

fn to_f32(name: &str, t: &safetensors::tensor::TensorView<'_>) -> Result<Vec<f32>, LoadError> {
    if t.dtype() != Dtype::F32 {
        return Err(LoadError::Dtype {
            name: name.to_string(),
            found: format!("{:?}", t.dtype()),
        });
    }
    let data = t.data();
    let n = t.shape().iter().try_fold(1usize, |a, &d| a.checked_mul(d));
    if n.and_then(|n| n.checked_mul(4)) != Some(data.len()) {
        return Err(LoadError::Shape {
            name: name.to_string(),
            expected: "4 bytes of data per element".into(),
            found: t.shape().to_vec(),
        });
    }
    Ok(data
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect())
}

fn classify(name: &str) -> Option<(usize, Part)> {
    let (stage_idx, rest) = STAGES.iter().enumerate().find_map(|(i, s)| {
        name.strip_prefix(s)
            .and_then(|r| r.strip_prefix('.'))
            .map(|r| (i, r))
    })?;
    if let Some(r) = rest.strip_prefix("layers.") {
        let (idx, kind) = r.split_once('.')?;
        if idx.is_empty()
            || !idx.bytes().all(|b| b.is_ascii_digit())
            || (idx.len() > 1 && idx.starts_with('0'))
        {
            return None;
        }
        let i: usize = idx.parse().ok()?;
        return match kind {
            "weight" => Some((stage_idx, Part::Weight(i))),
            "bias" => Some((stage_idx, Part::Bias(i))),
            _ => None,
        };
    }
    let norm = rest.strip_prefix("norm.")?;
    NORMS
        .iter()
        .find(|n| **n == norm)
        .map(|n| (stage_idx, Part::Norm(n)))
}

enum Part {
    Weight(usize),
    Bias(usize),
    Norm(&'static str),
}

fn meta_get<'m>(meta: &'m BTreeMap<String, String>, key: &str) -> Result<&'m str, LoadError> {
    meta.get(key)
        .map(String::as_str)
        .ok_or_else(|| LoadError::Metadata {
            key: key.to_string(),
            reason: "missing".into(),
        })
}

fn build_mlp(
    stage: &str,
    t: &StageTensors<'_>,
    meta: &BTreeMap<String, String>,
) -> Result<Mlp, LoadError> {
    let n = t
        .weights
        .keys()
        .next_back()
        .map_or(0, |m| m + 1)
        .max(t.biases.keys().next_back().map_or(0, |m| m + 1));
    let mut linears = Vec::with_capacity(n);
    for i in 0..n {
        let wname = format!("{stage}.layers.{i}.weight");
        let bname = format!("{stage}.layers.{i}.bias");
        let (w, b) = match (t.weights.get(&i), t.biases.get(&i)) {
            (Some(w), Some(b)) => (w, b),
            (None, None) => {
                return Err(LoadError::MissingLayer {
                    stage: stage.to_string(),
                    index: i,
                });
            }
            (None, Some(_)) => return Err(LoadError::MissingTensor(wname)),
            (Some(_), None) => return Err(LoadError::MissingTensor(bname)),
        };
        let (out_dim, in_dim) = match w.shape() {
            [o, i] => (*o, *i),
            s => {
                return Err(LoadError::Shape {
                    name: wname,
                    expected: "[out, in] (2-D)".into(),
                    found: s.to_vec(),
                });
            }
        };
        if b.shape() != [out_dim] {
            return Err(LoadError::Shape {
                name: bname,
                expected: format!("[{out_dim}]"),
                found: b.shape().to_vec(),
            });
        }
        linears.push(LinearSpec {
            out_dim,
            in_dim,
            weight: to_f32(&wname, w)?,
            bias: to_f32(&bname, b)?,
        });
    }
    let n_in = linears.first().map_or(0, |l| l.in_dim);
    type NormPair = Option<(Vec<f32>, Vec<f32>)>;
    let pair = |a: &'static str, b: &'static str, size: usize| -> Result<NormPair, LoadError> {
        match (t.norm.get(a), t.norm.get(b)) {
            (None, None) => Ok(None),
            (Some(_), None) => Err(LoadError::MissingTensor(format!("{stage}.norm.{b}"))),
            (None, Some(_)) => Err(LoadError::MissingTensor(format!("{stage}.norm.{a}"))),
            (Some(m), Some(s)) => {
                for (name, v) in [(a, m), (b, s)] {
                    if v.shape() != [size] {
                        return Err(LoadError::Shape {
                            name: format!("{stage}.norm.{name}"),
                            expected: format!("[{size}]"),
                            found: v.shape().to_vec(),
                        });
                    }
                }
                Ok(Some((
                    to_f32(&format!("{stage}.norm.{a}"), m)?,
                    to_f32(&format!("{stage}.norm.{b}"), s)?,
                )))
            }
        }
    };
    let in_norm = pair("in_mean", "in_std", n_in)?;
    let out_norm = pair("out_mean", "out_std", 1)?.map(|(m, s)| (m[0], s[0]));
    let act_key = format!("{stage}.activation");
    let act_name = meta_get(meta, &act_key)?;
    let act = Activation::parse(act_name).ok_or_else(|| LoadError::UnknownActivation {
        stage: stage.to_string(),
        found: act_name.to_string(),
    })?;
    Mlp::new(stage, &linears, act, in_norm, out_norm)
}

impl ModelFile {
    /// Parse a weights file from memory.
    pub fn from_bytes(bytes: &[u8]) -> Result<ModelFile, LoadError> {
        let (_, header) =
            SafeTensors::read_metadata(bytes).map_err(|e| LoadError::Container(e.to_string()))?;
        let st =
            SafeTensors::deserialize(bytes).map_err(|e| LoadError::Container(e.to_string()))?;
        let metadata: BTreeMap<String, String> = header
            .metadata()
            .as_ref()
            .map(|m| m.iter().map(|(k, v)| (k.clone(), v.clone())).collect())
            .unwrap_or_default();
        match metadata.get("format") {
            Some(f) if f == FORMAT => {}
            Some(f) => return Err(LoadError::Format(format!("{f:?}"))),
            None => return Err(LoadError::Format("no `format` key".into())),
        }
        let mut stages: [StageTensors<'_>; 2] = Default::default();
        for (name, view) in st.iter() {
            let (s, part) =
                classify(name).ok_or_else(|| LoadError::UnexpectedTensor(name.to_string()))?;
            match part {
                Part::Weight(i) => {
                    stages[s].weights.insert(i, view);
                }
                Part::Bias(i) => {
                    stages[s].biases.insert(i, view);
                }
                Part::Norm(n) => {
                    stages[s].norm.insert(n, view);
                }
            }
        }
        let present = |t: &StageTensors<'_>| {
            !(t.weights.is_empty() && t.biases.is_empty() && t.norm.is_empty())
        };
        let [t1, t2] = &stages;
        let stage1 = if present(t1) {
            let mlp = build_mlp("stage1", t1, &metadata)?;
            let features = Stage1Features::parse(meta_get(&metadata, "stage1.features")?)?;
            if features.columns.len() != mlp.in_dim() {
                return Err(LoadError::Features {
                    stage: "stage1".into(),
                    reason: format!(
                        "the spec gives {} input columns but stage1.layers.0 takes {}",
                        features.columns.len(),
                        mlp.in_dim()
                    ),
                });
            }
            let prior = match metadata.get("stage1.prior") {
                Some(json) => Some(StaticMapPrior::parse(json, &features)?),
                None => None,
            };
            let output_min = optional_force(&metadata, "stage1.output_min")?;
            Some(Stage1Net {
                mlp,
                features,
                prior,
                output_min,
            })
        } else {
            None
        };
        let bridge = if present(t2) {
            let mlp = build_mlp("bridge", t2, &metadata)?;
            let features = BridgeFeatures::parse(meta_get(&metadata, "bridge.features")?)?;
            if features.count != mlp.in_dim() {
                return Err(LoadError::Features {
                    stage: "bridge".into(),
                    reason: format!(
                        "count {} but bridge.layers.0 takes {} inputs",
                        features.count,
                        mlp.in_dim()
                    ),
                });
            }
            let stance_min = optional_force(&metadata, "bridge.stance_min")?;
            let drift = metadata
                .get(crate::drift::KEY)
                .map(|json| ThermalDrift::parse(json, features.period_ms))
                .transpose()?;
            Some(BridgeNet {
                mlp,
                features,
                stance_min,
                drift,
            })
        } else {
            None
        };
        if let (Some(a), Some(b)) = (&stage1, &bridge)
            && a.features.period_ms != b.features.period_ms
        {
            {
                return Err(LoadError::Features {
                    stage: "bridge".into(),
                    reason: format!(
                        "period_ms {} differs from stage1's {}",
                        b.features.period_ms, a.features.period_ms
                    ),
                });
            }
        }
        if stage1.is_none() && bridge.is_none() {
            return Err(LoadError::MissingStage("stage1".into()));
        }
        Ok(ModelFile {
            stage1,
            bridge,
            metadata,
        })
    }

    /// Read and parse a weights file; errors name the file.
    pub fn from_file(path: impl AsRef<Path>) -> Result<ModelFile, LoadError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| LoadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        ModelFile::from_bytes(&bytes).map_err(|e| e.in_file(path))
    }
}

#[cfg(test)]
mod tests {
    use super::window_min;

    #[test]
    fn window_min_is_the_running_minimum_with_nan_never_chosen() {
        for n in 0..=41usize {
            for nan_at in [None, Some(0), Some(n / 2), Some(n.saturating_sub(1))] {
                let mut v: Vec<f32> = (0..n)
                    .map(|i| 40.0 + ((i * 7919) % 13) as f32 - 0.5 * i as f32)
                    .collect();
                if let (Some(k), true) = (nan_at, n > 0) {
                    v[k] = f32::NAN;
                }
                let want = v.iter().fold(f32::INFINITY, |a, &x| a.min(x));
                assert_eq!(
                    window_min(&v).to_bits(),
                    want.to_bits(),
                    "n {n} nan {nan_at:?}"
                );
            }
        }
        assert_eq!(window_min(&[f32::NAN; 9]), f32::INFINITY);
    }
}
