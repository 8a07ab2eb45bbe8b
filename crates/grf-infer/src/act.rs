//! Activation functions: names, exact references and the fast f32 forms the engine uses.
//!
//! The fast forms share one exponential ([`exp_fast`]): `e^x = 2^(m/8) 2^(g/8)` with `m` the
//! nearest integer to `8 x log2(e)`, `2^(m/8)` from an 8-entry table (one register in the SIMD
//! forms) with `m >> 3` added to its exponent bits, and a cubic for `2^(g/8)`: a swish takes 7
//! multiplies and multiply-adds, on the two ports the layers' multiply-adds also need. Swish is
//! `x / (1 + e^-x)` with one exact division; its error bound is in [`swish_fast`] and tested.

/// The activation applied after every linear layer except the last.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    /// SiLU: `x * sigmoid(x)`.
    Swish,
    /// `x / (1 + |x|)`.
    Softsign,
    /// Hyperbolic tangent.
    Tanh,
    /// `max(0, x)`.
    Relu,
    /// No activation.
    Identity,
}

impl Activation {
    /// Parse the metadata name (`swish` | `silu` | `softsign` | `tanh` | `relu` | `identity`).
    pub fn parse(name: &str) -> Option<Activation> {
        match name {
            "swish" | "silu" => Some(Activation::Swish),
            "softsign" => Some(Activation::Softsign),
            "tanh" => Some(Activation::Tanh),
            "relu" => Some(Activation::Relu),
            "identity" | "linear" => Some(Activation::Identity),
            _ => None,
        }
    }

    /// The metadata name.
    pub fn name(self) -> &'static str {
        match self {
            Activation::Swish => "swish",
            Activation::Softsign => "softsign",
            Activation::Tanh => "tanh",
            Activation::Relu => "relu",
            Activation::Identity => "identity",
        }
    }

    /// The fast f32 form used by the engine (scalar; the SIMD forms compute the same formula).
    #[inline(always)]
    pub fn apply(self, x: f32) -> f32 {
        match self {
            Activation::Swish => swish_fast(x),
            Activation::Softsign => x / (1.0 + x.abs()),
            Activation::Tanh => tanh_fast(x),
            Activation::Relu => {
                // NaN propagates (as in torch).
                if x < 0.0 { 0.0 } else { x }
            }
            Activation::Identity => x,
        }
    }

    /// The exact reference in f64.
    pub fn reference(self, x: f64) -> f64 {
        match self {
            Activation::Swish => x / (1.0 + (-x).exp()),
            Activation::Softsign => x / (1.0 + x.abs()),
            Activation::Tanh => x.tanh(),
            Activation::Relu => x.max(0.0),
            Activation::Identity => x,
        }
    }
}

pub(crate) const LOG2E: f32 = std::f32::consts::LOG2_E;
/// Beyond this magnitude swish is `max(x, 0)` to f32 precision (`|swish - max(x,0)| < 1e-36`).
pub(crate) const SWISH_LINEAR: f32 = 87.0;
pub(crate) const EXP_MIN: f32 = -87.0;
pub(crate) const EXP_MAX: f32 = 87.0;
/// `1.5 * 2^23`: adding it to `|t| < 2^22` rounds `t` to an integer `m` and leaves `m` (two's
/// complement) in the low mantissa bits.
pub(crate) const ROUND_MAGIC: f32 = 12_582_912.0;
/// `2^(i/8)` for `i = 0..8`: the table of the fast exponential (one 8-lane register, indexed
/// by the low three bits of the rounded `8 x log2(e)`).
pub(crate) const EXP2_EIGHTHS: [f32; 8] = [
    1.0,
    1.090_507_7,
    1.189_207_1,
    1.296_839_6,
    std::f32::consts::SQRT_2,
    1.542_210_8,
    1.681_792_8,
    1.834_008,
];
/// `2^(g/8) = 1 + c0 g + c1 g^2 + c2 g^3` on `|g| <= 1/2`: relative minimax (Lawson), max
/// relative error 2.6e-8 in exact arithmetic, 9e-8 evaluated in f32.
pub(crate) const EXP2_C: [f32; 3] = [0.086_643_405, 0.003_754_025_6, 0.000_108_391_06];

/// `2^(g/8)` for `|g| <= 1/2`: `(1 + c0 g) + (c1 + c2 g) g^2` (Estrin: two multiply-adds deep
/// instead of three; the same order as the SIMD forms).
#[inline(always)]
pub(crate) fn exp2_poly(g: f32) -> f32 {
    let c = &EXP2_C;
    let a = c[0] * g + 1.0;
    let b = c[2] * g + c[1];
    b * (g * g) + a
}

/// Fast `e^x` in f32: `2^(m/8) * 2^(g/8)` with `8 x log2(e) = m + g`, `m` an integer, `|g| <=
/// 1/2`; `2^(m/8) = 2^(m >> 3) * 2^((m & 7) / 8)`, a table entry with `m >> 3` added to its
/// exponent bits. Relative error below `2e-7 + 8e-8 |x|` on `[-87, 87]` (tested; the second term
/// is the rounding of `x log2(e)`); arguments outside are clamped. NaN stays NaN.
#[inline(always)]
pub fn exp_fast(x: f32) -> f32 {
    let x = x.clamp(EXP_MIN, EXP_MAX);
    let t = x * (8.0 * LOG2E);
    let m = t.round_ties_even();
    let g = t - m;
    // |m| <= 1004 after the clamp: m >> 3 in [-126, 125], a normal power of two.
    let m = m as i32;
    let entry = EXP2_EIGHTHS[(m & 7) as usize].to_bits();
    let scale = f32::from_bits(entry.wrapping_add(((m >> 3) << 23) as u32));
    exp2_poly(g) * scale
}

/// Fast swish (SiLU) `x / (1 + e^-x)` in f32; `max(x, 0)` beyond `|x| > 87`.
///
/// Absolute error against the exact function is below `2.5e-7 max(1, |swish(x)|)` (tested
/// over `[-100, 100]`), i.e. about 2 ulp of the result for `|x| >= 1`.
#[inline(always)]
pub fn swish_fast(x: f32) -> f32 {
    if x.abs() > SWISH_LINEAR {
        return if x > 0.0 { x } else { 0.0 };
    }
    x / (1.0 + exp_fast(-x))
}

/// Fast tanh in f32: `sign(x) (1 - t) / (1 + t)`, `t = e^(-2|x|)` (absolute error < 3e-7).
#[inline(always)]
pub fn tanh_fast(x: f32) -> f32 {
    let t = exp_fast(-2.0 * x.abs());
    ((1.0 - t) / (1.0 + t)).copysign(x)
}
