//! The dense MLP engine in f32: sizes fixed at construction, no allocation in the forward pass.

use crate::act::Activation;
use crate::error::LoadError;
use crate::kernel::{self, Aligned, Isa, Layer, pad8};
use crate::lanes::{LANES, Lanes};
use leg_model::rng::SplitMix64;

/// Upper bound on any layer width (inputs or outputs); larger networks are rejected at load.
pub const MAX_WIDTH: usize = 4096;
/// Upper bound on the number of linear layers.
pub const MAX_LAYERS: usize = 512;

/// One linear layer in torch layout, as read from a file: `weight` is `[out, in]` row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearSpec {
    /// Output count.
    pub out_dim: usize,
    /// Input count.
    pub in_dim: usize,
    /// `out_dim * in_dim` weights, row-major (torch `nn.Linear.weight`).
    pub weight: Vec<f32>,
    /// `out_dim` biases.
    pub bias: Vec<f32>,
}

/// A multilayer perceptron `y = denorm(L_n(act(... act(L_0(norm(x))))))` with one output.
///
/// The activation follows every linear layer except the last. Input normalisation is
/// `(x - mean) * (1 / std)` with the reciprocal taken at load (no division on the tick; within
/// one rounding of torch's `(x - mean) / std`), output de-normalisation `y * std + mean` (both
/// optional, in f32).
#[derive(Debug, Clone)]
pub struct Mlp {
    layers: Vec<Layer>,
    sizes: Vec<usize>,
    act: Activation,
    /// `(mean, 1 / std)` per input.
    in_norm: Option<(Vec<f32>, Vec<f32>)>,
    out_norm: Option<(f32, f32)>,
    a: Aligned,
    b: Aligned,
    isa: Isa,
    /// The one-member-per-lane layout, when the network is such an ensemble ([`crate::lanes`]).
    lanes: Option<Lanes>,
    /// Whether the forward pass uses `lanes` (on CPUs with AVX2 and FMA).
    use_lanes: bool,
}

fn check_finite(name: &str, v: &[f32]) -> Result<(), LoadError> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(LoadError::NonFinite {
            name: name.to_string(),
            index,
            value: v[index],
        }),
        None => Ok(()),
    }
}

fn check_std(name: &str, v: &[f32]) -> Result<(), LoadError> {
    check_finite(name, v)?;
    match v.iter().position(|x| *x <= 0.0) {
        Some(index) => Err(LoadError::BadStd {
            name: name.to_string(),
            index,
            value: v[index],
        }),
        None => Ok(()),
    }
}

impl Mlp {
    /// Build from linear layers (torch layout), an activation and optional normalisation
    /// (`in_norm = (mean, std)` with one entry per input; `out_norm = (mean, std)`).
    ///
    /// `stage` names the network in errors (`stage1`, `bridge`). Checks: at least one layer,
    /// chained sizes, one output, widths <= [`MAX_WIDTH`], finite weights, std > 0.
    pub fn new(
        stage: &str,
        linears: &[LinearSpec],
        act: Activation,
        in_norm: Option<(Vec<f32>, Vec<f32>)>,
        out_norm: Option<(f32, f32)>,
    ) -> Result<Mlp, LoadError> {
        if linears.is_empty() {
            return Err(LoadError::MissingStage(stage.to_string()));
        }
        if linears.len() > MAX_LAYERS {
            return Err(LoadError::Shape {
                name: format!("{stage}.layers"),
                expected: format!("at most {MAX_LAYERS} layers"),
                found: vec![linears.len()],
            });
        }
        let mut layers = Vec::with_capacity(linears.len());
        let mut sizes = vec![linears[0].in_dim];
        let last = linears.len() - 1;
        for (i, l) in linears.iter().enumerate() {
            let wname = format!("{stage}.layers.{i}.weight");
            let bname = format!("{stage}.layers.{i}.bias");
            let prev = sizes[i];
            if l.in_dim != prev || l.in_dim == 0 || l.in_dim > MAX_WIDTH {
                return Err(LoadError::Shape {
                    name: wname,
                    expected: if i == 0 {
                        format!("[out, in] with 1 <= in <= {MAX_WIDTH}")
                    } else {
                        format!("[out, {prev}] (the previous layer has {prev} outputs)")
                    },
                    found: vec![l.out_dim, l.in_dim],
                });
            }
            let out_ok = if i == last {
                l.out_dim == 1
            } else {
                l.out_dim >= 1 && l.out_dim <= MAX_WIDTH
            };
            if !out_ok || l.weight.len() != l.out_dim * l.in_dim {
                return Err(LoadError::Shape {
                    name: wname,
                    expected: if i == last {
                        format!("[1, {prev}] (the last layer has one output, N)")
                    } else {
                        format!("[out, {prev}] with 1 <= out <= {MAX_WIDTH}")
                    },
                    found: vec![l.out_dim, l.in_dim],
                });
            }
            if l.bias.len() != l.out_dim {
                return Err(LoadError::Shape {
                    name: bname,
                    expected: format!("[{}]", l.out_dim),
                    found: vec![l.bias.len()],
                });
            }
            check_finite(&wname, &l.weight)?;
            check_finite(&bname, &l.bias)?;
            layers.push(Layer::from_torch(l.out_dim, l.in_dim, &l.weight, &l.bias));
            sizes.push(l.out_dim);
        }
        let n_in = sizes[0];
        if let Some((m, s)) = &in_norm {
            for (name, v) in [("in_mean", m), ("in_std", s)] {
                if v.len() != n_in {
                    return Err(LoadError::Shape {
                        name: format!("{stage}.norm.{name}"),
                        expected: format!("[{n_in}]"),
                        found: vec![v.len()],
                    });
                }
            }
            check_finite(&format!("{stage}.norm.in_mean"), m)?;
            check_std(&format!("{stage}.norm.in_std"), s)?;
        }
        if let Some((m, s)) = out_norm {
            check_finite(&format!("{stage}.norm.out_mean"), &[m])?;
            check_std(&format!("{stage}.norm.out_std"), &[s])?;
        }
        let lanes = Lanes::detect(linears);
        let width = layers
            .iter()
            .map(|l| l.in_pad.max(l.out_pad))
            .max()
            .unwrap_or(8);
        Ok(Mlp {
            layers,
            sizes,
            act,
            in_norm: in_norm.map(|(m, s)| (m, s.iter().map(|v| 1.0 / v).collect())),
            out_norm,
            a: Aligned::zeros(width),
            b: Aligned::zeros(width),
            isa: Isa::detect(),
            use_lanes: lanes.is_some(),
            lanes,
        })
    }

    /// A network of the given sizes (`[in, hidden..., 1]`) with deterministic pseudo-random
    /// weights (uniform, torch's default `nn.Linear` scale `1/sqrt(in)`); for benchmarks and tests.
    pub fn random(sizes: &[usize], act: Activation, seed: u64) -> Result<Mlp, LoadError> {
        Mlp::new("random", &random_layers(sizes, seed), act, None, None)
    }

    /// An averaged-ensemble-shaped network with deterministic pseudo-random weights, laid out
    /// as `grf_train.models.ensemble` writes one: `members` blocks of the given hidden `widths`
    /// (one weight block per member and layer, zeros between members), plus one more block of
    /// `extra` units per hidden layer connected only among themselves (as the two units of the
    /// bridge's linear skip); one output. For benchmarks and tests.
    pub fn random_ensemble(
        n_in: usize,
        members: usize,
        widths: &[usize],
        extra: usize,
        act: Activation,
        seed: u64,
    ) -> Result<Mlp, LoadError> {
        let linears = random_ensemble_layers(n_in, members, widths, extra, seed);
        Mlp::new("random", &linears, act, None, None)
    }

    /// Number of inputs.
    pub fn in_dim(&self) -> usize {
        self.sizes[0]
    }

    /// Layer sizes `[in, out_0, ..., 1]`.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    /// The activation between layers.
    pub fn activation(&self) -> Activation {
        self.act
    }

    /// Multiply-adds per evaluation (excluding padding).
    pub fn macs(&self) -> usize {
        self.sizes.windows(2).map(|w| w[0] * w[1]).sum()
    }

    /// The instruction set in use.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// Members evaluated one per SIMD lane ([`crate::lanes`]): [`LANES`] when the network is
    /// such an ensemble and the lane kernel is on, else 0. The lane kernel needs AVX2 and FMA;
    /// with [`Isa::Portable`] the chunked kernels run instead.
    pub fn lane_members(&self) -> usize {
        if self.active_lanes().is_some() {
            LANES
        } else {
            0
        }
    }

    /// The lane layout when the forward pass uses it: an ensemble, the lane kernel on, and an
    /// instruction set with AVX2 and FMA.
    #[inline]
    fn active_lanes(&self) -> Option<&Lanes> {
        let simd = matches!(self.isa, Isa::Avx2Fma | Isa::Avx512);
        self.lanes.as_ref().filter(|_| self.use_lanes && simd)
    }

    /// Turn the lane kernel on or off (e.g. to compare with the chunked kernels); returns false
    /// when the network is not such an ensemble.
    pub fn set_lane_kernel(&mut self, on: bool) -> bool {
        self.use_lanes = on && self.lanes.is_some();
        self.lanes.is_some()
    }

    /// Select the instruction set (e.g. [`Isa::Portable`] to compare); returns false and keeps
    /// the current one when this CPU cannot run it.
    pub fn set_isa(&mut self, isa: Isa) -> bool {
        if isa.supported() {
            self.isa = isa;
            true
        } else {
            false
        }
    }

    /// The input values written since the last [`Mlp::run`] (`in_dim` values, raw units); after
    /// a run the buffer holds scratch.
    #[inline]
    pub fn input(&self) -> &[f32] {
        &self.a[..self.sizes[0]]
    }

    /// The input buffer (`in_dim` values, raw units before normalisation). Fill it completely
    /// before each [`Mlp::run`]: the forward pass reuses it as scratch.
    #[inline]
    pub fn input_mut(&mut self) -> &mut [f32] {
        let n = self.sizes[0];
        &mut self.a[..n]
    }

    /// Evaluate on the input buffer; no allocation. Output in the network's output unit (N).
    #[inline]
    pub fn run(&mut self) -> f32 {
        let n = self.sizes[0];
        if let Some((mean, inv_std)) = &self.in_norm {
            for ((x, m), r) in self.a[..n].iter_mut().zip(mean).zip(inv_std) {
                *x = (*x - *m) * *r;
            }
        }
        let pad = pad8(n);
        self.a[n..pad].fill(0.0);
        let y = match self.active_lanes() {
            #[cfg(target_arch = "x86_64")]
            Some(lanes) => {
                // SAFETY: `active_lanes` only answers with an instruction set selected after
                // runtime detection of AVX2 and FMA; the input buffer holds in_dim values.
                unsafe { crate::lanes::forward_avx2(lanes, self.act, self.a.as_ptr()) }
            }
            _ => kernel::forward(self.isa, &self.layers, self.act, &mut self.a, &mut self.b),
        };
        match self.out_norm {
            Some((m, s)) => y * s + m,
            None => y,
        }
    }

    /// Evaluate on `x` (`in_dim` values); `None` when `x` has the wrong length.
    pub fn forward(&mut self, x: &[f32]) -> Option<f32> {
        if x.len() != self.sizes[0] {
            return None;
        }
        self.input_mut().copy_from_slice(x);
        Some(self.run())
    }
}

/// The layers of [`Mlp::random`] (torch layout).
pub(crate) fn random_layers(sizes: &[usize], seed: u64) -> Vec<LinearSpec> {
    let mut rng = SplitMix64::new(seed);
    sizes
        .windows(2)
        .map(|w| {
            let (i, o) = (w[0], w[1]);
            let k = 1.0 / (i.max(1) as f32).sqrt();
            LinearSpec {
                out_dim: o,
                in_dim: i,
                weight: (0..o * i).map(|_| rng.symmetric_f32() * k).collect(),
                bias: (0..o).map(|_| rng.symmetric_f32() * k).collect(),
            }
        })
        .collect()
}

/// The layers of [`Mlp::random_ensemble`] (torch layout).
pub(crate) fn random_ensemble_layers(
    n_in: usize,
    members: usize,
    widths: &[usize],
    extra: usize,
    seed: u64,
) -> Vec<LinearSpec> {
    let mut rng = SplitMix64::new(seed);
    let block: Vec<usize> = widths.iter().map(|w| members * w + extra).collect();
    // The block a hidden unit of a layer of member width `w` belongs to (`members`: extra).
    let owner = |unit: usize, w: usize| {
        if unit < members * w {
            unit / w
        } else {
            members
        }
    };
    let depth = widths.len();
    if depth == 0 {
        return random_layers(&[n_in, 1], seed);
    }
    (0..=depth)
        .map(|t| {
            let (o, i) = match t {
                0 => (block[0], n_in),
                t if t == depth => (1, block[t - 1]),
                t => (block[t], block[t - 1]),
            };
            let k = 2.0 / (i.max(1) as f32).sqrt();
            let mut weight = vec![0.0f32; o * i];
            for r in 0..o {
                for c in 0..i {
                    let joined =
                        t == 0 || t == depth || owner(r, widths[t]) == owner(c, widths[t - 1]);
                    if joined {
                        weight[r * i + c] = rng.symmetric_f32() * k;
                    }
                }
            }
            LinearSpec {
                out_dim: o,
                in_dim: i,
                weight,
                bias: (0..o).map(|_| rng.symmetric_f32() * 0.5).collect(),
            }
        })
        .collect()
}
