//! The dense MLP engine in f32: sizes fixed at construction, no allocation in the forward pass.

use crate::act::Activation;
use crate::error::LoadError;
use crate::kernel::{self, Isa, Layer, pad8};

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
/// `(x - mean) / std`, output de-normalisation `y * std + mean` (both optional, in f32 as torch).
#[derive(Debug, Clone)]
pub struct Mlp {
    layers: Vec<Layer>,
    sizes: Vec<usize>,
    act: Activation,
    in_norm: Option<(Vec<f32>, Vec<f32>)>,
    out_norm: Option<(f32, f32)>,
    a: Vec<f32>,
    b: Vec<f32>,
    isa: Isa,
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
        let width = layers
            .iter()
            .map(|l| l.in_pad.max(l.out_pad))
            .max()
            .unwrap_or(8);
        Ok(Mlp {
            layers,
            sizes,
            act,
            in_norm,
            out_norm,
            a: vec![0.0; width],
            b: vec![0.0; width],
            isa: Isa::detect(),
        })
    }

    /// A network of the given sizes (`[in, hidden..., 1]`) with deterministic pseudo-random
    /// weights (uniform, torch's default `nn.Linear` scale `1/sqrt(in)`); for benchmarks and tests.
    pub fn random(sizes: &[usize], act: Activation, seed: u64) -> Result<Mlp, LoadError> {
        let mut rng = SplitMix(seed);
        let linears: Vec<LinearSpec> = sizes
            .windows(2)
            .map(|w| {
                let (i, o) = (w[0], w[1]);
                let k = 1.0 / (i.max(1) as f32).sqrt();
                LinearSpec {
                    out_dim: o,
                    in_dim: i,
                    weight: (0..o * i).map(|_| rng.uniform() * k).collect(),
                    bias: (0..o).map(|_| rng.uniform() * k).collect(),
                }
            })
            .collect();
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
        if let Some((mean, std)) = &self.in_norm {
            for ((x, m), s) in self.a[..n].iter_mut().zip(mean).zip(std) {
                *x = (*x - *m) / *s;
            }
        }
        let pad = pad8(n);
        self.a[n..pad].fill(0.0);
        let y = kernel::forward(self.isa, &self.layers, self.act, &mut self.a, &mut self.b);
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

/// SplitMix64: a tiny deterministic generator for random benchmark weights.
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [-1, 1).
    fn uniform(&mut self) -> f32 {
        ((self.next() >> 40) as f32 / (1u64 << 23) as f32) - 1.0
    }
}
