//! Dense-layer kernels: a portable form, an AVX2+FMA form and an AVX-512F form, chosen once at
//! load time.
//!
//! Layout (fixed at load): a layer with `out >= 2` outputs is stored column-major with the
//! output dimension padded to a multiple of 8 (`w[j * out_pad + o]`), so one input broadcast
//! times one contiguous column updates 8 outputs per FMA; several input columns are accumulated
//! in independent registers to hide FMA latency. A layer with one output is a dot product over
//! the input padded to a multiple of 8. Padding weights and biases are zero, so padded
//! activations stay zero (every activation maps 0 to 0). The accumulators start at the bias, and
//! a hidden layer's activation is applied on the registers before the one store of its outputs
//! (no separate pass over memory between layers).
//!
//! Block structure (found at load): for each chunk of 8 outputs the layer keeps the range of
//! inputs holding its nonzero weights. When those ranges cover at most half of the weights (the
//! block-diagonal hidden layers of an averaged ensemble, `grf_train.models.ensemble`), the layer
//! is stored compact, chunk after chunk (each chunk's rows of 8 weights over its own range
//! only), and each chunk sums over its range; the zeros it skips add nothing to the dense sum.
//! Compact storage matters beyond the multiply-adds saved: the two stages run back to back every
//! tick, and a dense 4-member bridge (34 KB) next to stage 1 (32 KB) overflows a 48 KB L1 data
//! cache, so every update reloaded weights from L2 (about 250 ns of a 900 ns update, measured on
//! a 2-core AVX-512 machine); compact, that bridge takes 12 KB. An ensemble of eight narrow
//! members goes further: [`crate::lanes`] runs it one member per SIMD lane, with these
//! kernels as its reference and its fallback.
//!
//! Every weight, bias and activation buffer starts on a 64-byte boundary (`Aligned`), so no
//! 8-value load or store crosses a cache line and the speed does not depend on where the
//! allocator put a buffer (on a 2-core AMD Zen 3 host, stage 1 went from 450-490 to 405-435 ns,
//! medians of three alternating `grf-infer bench` runs).

use crate::act::Activation;

/// One 64-byte cache line of f32 values (the alignment unit of [`Aligned`]).
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(64))]
struct Line([f32; 16]);

/// A fixed-length f32 buffer starting on a 64-byte boundary: no 32-byte load or store of the
/// kernels at a multiple of 8 values crosses a cache line, and the layout (hence the speed)
/// does not depend on where the allocator put the buffer.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Aligned {
    lines: Vec<Line>,
    len: usize,
}

impl Aligned {
    /// `len` zeros.
    pub(crate) fn zeros(len: usize) -> Aligned {
        Aligned {
            lines: vec![Line([0.0; 16]); len.div_ceil(16)],
            len,
        }
    }

    /// A copy of `v`.
    pub(crate) fn from_slice(v: &[f32]) -> Aligned {
        let mut a = Aligned::zeros(v.len());
        a.copy_from_slice(v);
        a
    }
}

impl std::ops::Deref for Aligned {
    type Target = [f32];
    fn deref(&self) -> &[f32] {
        // SAFETY: `Line` is `repr(C)` over `[f32; 16]` (size 64, no padding), so the lines are
        // `16 * lines.len() >= len` contiguous, initialised f32 values.
        unsafe { std::slice::from_raw_parts(self.lines.as_ptr().cast::<f32>(), self.len) }
    }
}

impl std::ops::DerefMut for Aligned {
    fn deref_mut(&mut self) -> &mut [f32] {
        // SAFETY: as in `deref`, with unique access through `&mut self`.
        unsafe { std::slice::from_raw_parts_mut(self.lines.as_mut_ptr().cast::<f32>(), self.len) }
    }
}

/// Storage of one layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    /// Column-major, outputs padded to 8.
    Cols,
    /// One row (one output), inputs padded to 8.
    Dot,
}

/// One dense layer, preprocessed for the kernels.
#[derive(Debug, Clone)]
pub(crate) struct Layer {
    pub in_dim: usize,
    /// Input length read from the input buffer (multiple of 8).
    pub in_pad: usize,
    /// Output length written to the output buffer (multiple of 8).
    pub out_pad: usize,
    pub kind: Kind,
    /// `Cols`: `in_dim * out_pad` (dense) or, when `sparse`, chunk `c`'s rows of 8 weights for
    /// the inputs of `spans[c]` from `starts[c]` on; `Dot`: `in_pad`.
    pub w: Aligned,
    /// `out_pad` entries (zero padding).
    pub b: Aligned,
    /// `Cols`: per chunk of 8 outputs, the inputs `[lo, hi)` holding its nonzero weights
    /// (`(0, 0)` for a chunk of zeros); `Dot`: empty.
    pub spans: Vec<(usize, usize)>,
    /// True when the spans hold at most half of the dense work (`in_dim` inputs for each of
    /// the `out_pad / 8` chunks): `w` is then compact and the kernels sum each chunk over its
    /// span only.
    pub sparse: bool,
    /// `sparse` only: where chunk `c`'s block starts in `w` (`8 * (hi - lo)` weights).
    pub starts: Vec<usize>,
}

/// Round up to a multiple of 8.
pub(crate) fn pad8(n: usize) -> usize {
    n.div_ceil(8) * 8
}

impl Layer {
    /// Build from a torch-layout weight `[out, in]` (row-major) and bias `[out]`.
    pub(crate) fn from_torch(out_dim: usize, in_dim: usize, w: &[f32], b: &[f32]) -> Layer {
        let in_pad = pad8(in_dim);
        let out_pad = pad8(out_dim);
        let mut bias = vec![0.0f32; out_pad];
        bias[..out_dim].copy_from_slice(&b[..out_dim]);
        if out_dim == 1 {
            let mut row = vec![0.0f32; in_pad];
            row[..in_dim].copy_from_slice(&w[..in_dim]);
            Layer {
                in_dim,
                in_pad,
                out_pad,
                kind: Kind::Dot,
                w: Aligned::from_slice(&row),
                b: Aligned::from_slice(&bias),
                spans: Vec::new(),
                sparse: false,
                starts: Vec::new(),
            }
        } else {
            let mut cols = vec![0.0f32; in_dim * out_pad];
            for o in 0..out_dim {
                for j in 0..in_dim {
                    cols[j * out_pad + o] = w[o * in_dim + j];
                }
            }
            let spans: Vec<(usize, usize)> = (0..out_pad / 8)
                .map(|c| {
                    let nonzero = |j: &usize| {
                        cols[j * out_pad + 8 * c..j * out_pad + 8 * c + 8]
                            .iter()
                            .any(|v| *v != 0.0)
                    };
                    match ((0..in_dim).find(nonzero), (0..in_dim).rev().find(nonzero)) {
                        (Some(lo), Some(hi)) => (lo, hi + 1),
                        _ => (0, 0),
                    }
                })
                .collect();
            let covered: usize = spans.iter().map(|(lo, hi)| hi - lo).sum();
            let sparse = 2 * covered <= in_dim * (out_pad / 8);
            let (w, starts) = if sparse {
                let mut compact = Vec::with_capacity(8 * covered);
                let mut starts = Vec::with_capacity(spans.len());
                for (c, &(lo, hi)) in spans.iter().enumerate() {
                    starts.push(compact.len());
                    for j in lo..hi {
                        compact
                            .extend_from_slice(&cols[j * out_pad + 8 * c..j * out_pad + 8 * c + 8]);
                    }
                }
                (compact, starts)
            } else {
                (cols, Vec::new())
            };
            Layer {
                in_dim,
                in_pad,
                out_pad,
                kind: Kind::Cols,
                w: Aligned::from_slice(&w),
                b: Aligned::from_slice(&bias),
                sparse,
                spans,
                starts,
            }
        }
    }
}

/// Sum `S` accumulator sets into the first, as a tree (depth `log2 S` instead of `S - 1`, on
/// the critical path of every layer). Inlined into the ISA kernels, which pass their vector add.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // pairs of register sets, indexed on purpose
fn tree_sum<T: Copy, const R: usize, const S: usize>(
    acc: &mut [[T; R]; S],
    add: impl Fn(T, T) -> T,
) {
    let mut width = S;
    while width > 1 {
        let half = width / 2;
        for s in 0..half {
            for r in 0..R {
                acc[s][r] = add(acc[s][r], acc[s + half][r]);
            }
        }
        if width % 2 == 1 {
            for r in 0..R {
                acc[0][r] = add(acc[0][r], acc[width - 1][r]);
            }
        }
        width = half;
    }
}

/// Instruction set used by the forward pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    /// Plain Rust (auto-vectorised by the compiler for the baseline target).
    Portable,
    /// x86-64 AVX2 + FMA via `std::arch`.
    Avx2Fma,
    /// x86-64 AVX-512F (plus AVX2 + FMA for 8-wide remainders) via `std::arch`.
    Avx512,
}

impl Isa {
    /// The best instruction set this CPU supports (runtime detection).
    pub fn detect() -> Isa {
        if Isa::Avx512.supported() {
            Isa::Avx512
        } else if Isa::Avx2Fma.supported() {
            Isa::Avx2Fma
        } else {
            Isa::Portable
        }
    }

    /// Every instruction set this build knows, best first.
    pub const ALL: [Isa; 3] = [Isa::Avx512, Isa::Avx2Fma, Isa::Portable];

    /// True when this CPU can run this instruction set (runtime detection).
    pub fn supported(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            let avx2 = std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma");
            match self {
                Isa::Portable => true,
                Isa::Avx2Fma => avx2,
                Isa::Avx512 => avx2 && std::arch::is_x86_feature_detected!("avx512f"),
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            self == Isa::Portable
        }
    }

    /// Short name for reports.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Portable => "portable",
            Isa::Avx2Fma => "avx2+fma",
            Isa::Avx512 => "avx512f",
        }
    }
}

/// Run the layers on `a` (input, `layers[0].in_pad` long, zero padded); buffers are at least the
/// widest padded layer long. Returns the single output of the last layer.
#[inline]
pub(crate) fn forward(
    isa: Isa,
    layers: &[Layer],
    act: Activation,
    a: &mut [f32],
    b: &mut [f32],
) -> f32 {
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Isa::Avx2Fma` is only selected after runtime detection of AVX2 and FMA
        // (`Isa::detect` / `Isa::supported` at construction).
        Isa::Avx2Fma => unsafe { avx2::forward(layers, act, a, b) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Isa::Avx512` is only selected after runtime detection of AVX-512F, AVX2, FMA.
        Isa::Avx512 => unsafe { avx512::forward(layers, act, a, b) },
        _ => portable::forward(layers, act, a, b),
    }
}

#[cfg(target_arch = "x86_64")]
pub(crate) use avx2::{act8, splat, splat_source};

mod portable {
    use super::{Kind, Layer};
    use crate::act::Activation;

    pub(super) fn forward(layers: &[Layer], act: Activation, a: &mut [f32], b: &mut [f32]) -> f32 {
        let (mut src, mut dst) = (a, b);
        let last = layers.len().saturating_sub(1);
        for (i, l) in layers.iter().enumerate() {
            layer(l, src, dst);
            if i < last {
                for v in dst[..l.out_pad].iter_mut() {
                    *v = act.apply(*v);
                }
            }
            std::mem::swap(&mut src, &mut dst);
        }
        src.first().copied().unwrap_or(f32::NAN)
    }

    fn layer(l: &Layer, x: &[f32], y: &mut [f32]) {
        match l.kind {
            Kind::Cols if l.sparse => {
                let y = &mut y[..l.out_pad];
                y.copy_from_slice(&l.b);
                for (c, (&(lo, hi), &at)) in l.spans.iter().zip(&l.starts).enumerate() {
                    let yc = &mut y[8 * c..8 * c + 8];
                    let block = &l.w[at..at + 8 * (hi - lo)];
                    for (row, &xj) in block.chunks_exact(8).zip(&x[lo..hi]) {
                        for (yo, wo) in yc.iter_mut().zip(row) {
                            *yo += wo * xj;
                        }
                    }
                }
            }
            Kind::Cols => {
                let y = &mut y[..l.out_pad];
                y.copy_from_slice(&l.b);
                for (j, col) in l.w.chunks_exact(l.out_pad).enumerate() {
                    let xj = x[j];
                    for (yo, wo) in y.iter_mut().zip(col) {
                        *yo += wo * xj;
                    }
                }
            }
            Kind::Dot => {
                let mut acc = [0.0f32; 8];
                for (xc, wc) in x[..l.in_pad].chunks_exact(8).zip(l.w.chunks_exact(8)) {
                    for k in 0..8 {
                        acc[k] += xc[k] * wc[k];
                    }
                }
                let s = ((acc[0] + acc[4]) + (acc[1] + acc[5]))
                    + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
                let y = &mut y[..l.out_pad];
                y.fill(0.0);
                y[0] = s + l.b[0];
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{Kind, Layer};
    use crate::act::{Activation, EXP_MIN, EXP2_C, EXP2_EIGHTHS, LOG2E, ROUND_MAGIC, SWISH_LINEAR};
    use std::arch::x86_64::*;

    /// # Safety
    /// The CPU must support AVX2 and FMA; buffers as documented on `super::forward`.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn forward(
        layers: &[Layer],
        act: Activation,
        a: &mut [f32],
        b: &mut [f32],
    ) -> f32 {
        let (mut src, mut dst) = (a, b);
        let last = layers.len().saturating_sub(1);
        for (i, l) in layers.iter().enumerate() {
            assert!(src.len() >= l.in_pad && dst.len() >= l.out_pad);
            // SAFETY: lengths checked above; weights sized by `Layer::from_torch`.
            unsafe {
                // Hidden layers apply the activation on registers before the store.
                let hidden = (i < last).then_some(act);
                match l.kind {
                    Kind::Cols => cols(l, src.as_ptr(), dst.as_mut_ptr(), hidden),
                    Kind::Dot => {
                        dot(l, src.as_ptr(), dst.as_mut_ptr());
                        if i < last {
                            activate(act, dst.as_mut_ptr(), l.out_pad);
                        }
                    }
                }
            }
            std::mem::swap(&mut src, &mut dst);
        }
        src.first().copied().unwrap_or(f32::NAN)
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn cols(l: &Layer, x: *const f32, y: *mut f32, act: Option<Activation>) {
        let chunks = l.out_pad / 8;
        let mut c = 0;
        // SAFETY: every tile stays inside `out_pad` columns; x holds `in_dim` values and every
        // span lies inside `0..in_dim`.
        unsafe {
            if l.sparse {
                for c in 0..chunks {
                    chunk(l, c, x, y, act);
                }
                return;
            }
            while c + 4 <= chunks {
                tile::<4, 2>(l, c, x, y, act);
                c += 4;
            }
            while c + 2 <= chunks {
                tile::<2, 4>(l, c, x, y, act);
                c += 2;
            }
            if c < chunks {
                tile::<1, 4>(l, c, x, y, act);
            }
        }
    }

    /// Chunk `c` of a compact (`sparse`) layer: its 8 outputs over the inputs of its span,
    /// then `act`.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(super) unsafe fn chunk(
        l: &Layer,
        c: usize,
        x: *const f32,
        y: *mut f32,
        act: Option<Activation>,
    ) {
        let (lo, hi) = l.spans[c];
        // SAFETY: chunk c's block of 8 (hi - lo) weights starts at starts[c] inside `w`; x holds
        // in_dim >= hi values; 8 c + 8 <= out_pad.
        unsafe {
            let w = l.w.as_ptr().add(l.starts[c]);
            rows::<1, 4>(
                w,
                8,
                x.add(lo),
                hi - lo,
                l.b.as_ptr().add(8 * c),
                y.add(8 * c),
                act,
            );
        }
    }

    /// `R` chunks of 8 outputs of a dense layer, starting at chunk `c`, over all its inputs,
    /// then `act`.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(super) unsafe fn tile<const R: usize, const S: usize>(
        l: &Layer,
        c: usize,
        x: *const f32,
        y: *mut f32,
        act: Option<Activation>,
    ) {
        let off = 8 * c;
        // SAFETY: column j of the outputs off..off + 8 R starts at j * out_pad + off, inside
        // `w` (in_dim * out_pad) for j < in_dim; off + 8 R <= out_pad.
        unsafe {
            let w = l.w.as_ptr().add(off);
            rows::<R, S>(
                w,
                l.out_pad,
                x,
                l.in_dim,
                l.b.as_ptr().add(off),
                y.add(off),
                act,
            );
        }
    }

    /// `y[..8 R] = act(b[..8 R] + sum_j x[j] w[j ld..j ld + 8 R])` for `j < n` (`None`: no
    /// activation), with `S` independent accumulator sets to hide the FMA latency.
    ///
    /// # Safety
    /// `w` holds `(n - 1) ld + 8 R` values, `x` holds `n`, `b` and `y` hold `8 R`.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    #[allow(clippy::needless_range_loop)] // fixed-size register tiles, indexed on purpose
    pub(super) unsafe fn rows<const R: usize, const S: usize>(
        w: *const f32,
        ld: usize,
        x: *const f32,
        n: usize,
        b: *const f32,
        y: *mut f32,
        act: Option<Activation>,
    ) {
        // SAFETY: j < n throughout, as the caller guarantees.
        unsafe {
            // The bias starts the first accumulator set (one add less on the critical path).
            let mut acc = [[_mm256_setzero_ps(); R]; S];
            for r in 0..R {
                acc[0][r] = _mm256_loadu_ps(b.add(8 * r));
            }
            let mut j = 0;
            // Blocks of 8 inputs: each input broadcast from registers (one 4-value load per
            // half block, then an in-lane shuffle per input) instead of one broadcast load
            // each, which leaves the load ports to the weights. The same inputs go into the
            // same accumulator sets in the same order as below (S divides 8). Only for tiles of
            // several chunks, where the weight loads per input outnumber the one broadcast.
            if R > 1 && 8 % S == 0 {
                while j + 8 <= n {
                    let halves = [splat_source(x.add(j)), splat_source(x.add(j + 4))];
                    for e in 0..8 {
                        let xs = splat(halves[e / 4], e % 4);
                        let s = e % S;
                        let col = w.add((j + e) * ld);
                        for r in 0..R {
                            acc[s][r] =
                                _mm256_fmadd_ps(_mm256_loadu_ps(col.add(8 * r)), xs, acc[s][r]);
                        }
                    }
                    j += 8;
                }
            }
            while j + S <= n {
                for s in 0..S {
                    let xs = _mm256_set1_ps(*x.add(j + s));
                    let col = w.add((j + s) * ld);
                    for r in 0..R {
                        acc[s][r] = _mm256_fmadd_ps(_mm256_loadu_ps(col.add(8 * r)), xs, acc[s][r]);
                    }
                }
                j += S;
            }
            while j < n {
                let xs = _mm256_set1_ps(*x.add(j));
                let col = w.add(j * ld);
                for r in 0..R {
                    acc[0][r] = _mm256_fmadd_ps(_mm256_loadu_ps(col.add(8 * r)), xs, acc[0][r]);
                }
                j += 1;
            }
            super::tree_sum(&mut acc, |a, b| _mm256_add_ps(a, b));
            for r in 0..R {
                _mm256_storeu_ps(y.add(8 * r), act8(act, acc[0][r]));
            }
        }
    }

    /// The 4 values at `p` in both 128-bit lanes, for [`splat`]: one load for 4 broadcasts.
    ///
    /// # Safety
    /// `p` holds 4 values.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(crate) unsafe fn splat_source(p: *const f32) -> __m256 {
        // SAFETY: p holds 4 values (unaligned load).
        let mut v = unsafe { _mm256_broadcast_ps(&_mm_loadu_ps(p)) };
        // Through an empty `asm!` block the optimiser cannot see into, so that it does not
        // turn the shuffles of `splat` back into one broadcast load per value.
        // SAFETY: an empty instruction sequence on one register operand.
        unsafe { std::arch::asm!("/* {0} */", inout(ymm_reg) v, options(pure, nomem, nostack)) };
        v
    }

    /// Value `e` (`0..4`) of a [`splat_source`] in all 8 lanes (one in-lane shuffle).
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(crate) fn splat(v: __m256, e: usize) -> __m256 {
        match e {
            0 => _mm256_permute_ps::<0x00>(v),
            1 => _mm256_permute_ps::<0x55>(v),
            2 => _mm256_permute_ps::<0xAA>(v),
            _ => _mm256_permute_ps::<0xFF>(v),
        }
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn dot(l: &Layer, x: *const f32, y: *mut f32) {
        let chunks = l.in_pad / 8;
        let w = l.w.as_ptr();
        // SAFETY: chunks * 8 == in_pad == w.len(); x holds in_pad values; y holds out_pad (8).
        unsafe {
            let mut a0 = _mm256_setzero_ps();
            let mut a1 = _mm256_setzero_ps();
            let mut k = 0;
            while k + 2 <= chunks {
                a0 = _mm256_fmadd_ps(
                    _mm256_loadu_ps(w.add(8 * k)),
                    _mm256_loadu_ps(x.add(8 * k)),
                    a0,
                );
                a1 = _mm256_fmadd_ps(
                    _mm256_loadu_ps(w.add(8 * k + 8)),
                    _mm256_loadu_ps(x.add(8 * k + 8)),
                    a1,
                );
                k += 2;
            }
            if k < chunks {
                a0 = _mm256_fmadd_ps(
                    _mm256_loadu_ps(w.add(8 * k)),
                    _mm256_loadu_ps(x.add(8 * k)),
                    a0,
                );
            }
            let s = _mm256_add_ps(a0, a1);
            let lo = _mm256_castps256_ps128(s);
            let hi = _mm256_extractf128_ps::<1>(s);
            let q = _mm_add_ps(lo, hi);
            let q = _mm_add_ps(q, _mm_movehl_ps(q, q));
            let q = _mm_add_ss(q, _mm_shuffle_ps::<0b01>(q, q));
            let v = _mm_cvtss_f32(q) + *l.b.as_ptr();
            _mm256_storeu_ps(y, _mm256_setzero_ps());
            for o in 8..l.out_pad {
                *y.add(o) = 0.0;
            }
            *y = v;
        }
    }

    /// `2^(g/8)` (Estrin), as `act::exp2_poly`.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    fn exp2_poly8(g: __m256) -> __m256 {
        let c = |i: usize| _mm256_set1_ps(EXP2_C[i]);
        let a = _mm256_fmadd_ps(c(0), g, _mm256_set1_ps(1.0));
        let b = _mm256_fmadd_ps(c(2), g, c(1));
        let g2 = _mm256_mul_ps(g, g);
        _mm256_fmadd_ps(b, g2, a)
    }

    /// `e^(k x)` for `|k x| <= 87` (caller clamps or masks), as `act::exp_fast`.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    fn exp_scaled8(x: __m256, k: f32) -> __m256 {
        let (p, scale) = exp_parts8(x, k);
        _mm256_mul_ps(p, scale)
    }

    /// `e^(k x)` as its two factors `(2^(g/8), 2^(m/8))`, for `|k x| <= 87` (as `exp_scaled8`):
    /// `m` rounded by the magic number, `2^((m & 7)/8)` picked from the table register by the
    /// low bits of the rounded sum (`vpermps` reads only those), `m >> 3` added to its exponent.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    fn exp_parts8(x: __m256, k: f32) -> (__m256, __m256) {
        let kl = _mm256_set1_ps(8.0 * k * LOG2E);
        let magic = _mm256_set1_ps(ROUND_MAGIC);
        let tm = _mm256_fmadd_ps(x, kl, magic);
        let m = _mm256_sub_ps(tm, magic);
        let g = _mm256_fmsub_ps(x, kl, m);
        let bits = _mm256_castps_si256(tm);
        // SAFETY: EXP2_EIGHTHS holds 8 values (unaligned load).
        let table = unsafe { _mm256_loadu_ps(EXP2_EIGHTHS.as_ptr()) };
        let entry = _mm256_castps_si256(_mm256_permutevar8x32_ps(table, bits));
        // (m << 20) with m's low 3 bits cleared is (m >> 3) << 23 (the magic's own bits shift
        // out); sign bit included, so the integer add also lowers the exponent for m < 0.
        let high = _mm256_and_si256(
            _mm256_slli_epi32::<20>(bits),
            _mm256_set1_epi32(0xFF80_0000_u32 as i32),
        );
        let scale = _mm256_castsi256_ps(_mm256_add_epi32(entry, high));
        (exp2_poly8(g), scale)
    }

    /// Swish on 8 lanes: `x / (1 + e^-x)`, `max(x, 0)` where `|x| > 87` (blend, off the
    /// critical path); NaN propagates.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    fn swish8(x: __m256) -> __m256 {
        let sign = _mm256_set1_ps(-0.0);
        let big =
            _mm256_cmp_ps::<_CMP_GT_OQ>(_mm256_andnot_ps(sign, x), _mm256_set1_ps(SWISH_LINEAR));
        // 1 + e^-x as one fused multiply-add of the polynomial and the power of two (one
        // rounding and one step less on the critical path than multiply, then add).
        let (p, scale) = exp_parts8(x, -1.0);
        let s = _mm256_div_ps(x, _mm256_fmadd_ps(p, scale, _mm256_set1_ps(1.0)));
        _mm256_blendv_ps(s, _mm256_max_ps(_mm256_setzero_ps(), x), big)
    }

    /// `act` on 8 lanes (`None`: unchanged).
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(crate) fn act8(act: Option<Activation>, x: __m256) -> __m256 {
        let one = _mm256_set1_ps(1.0);
        let sign = _mm256_set1_ps(-0.0);
        match act {
            None | Some(Activation::Identity) => x,
            Some(Activation::Swish) => swish8(x),
            Some(Activation::Softsign) => {
                _mm256_div_ps(x, _mm256_add_ps(one, _mm256_andnot_ps(sign, x)))
            }
            Some(Activation::Tanh) => {
                let ax = _mm256_andnot_ps(sign, x);
                let ax = _mm256_min_ps(_mm256_set1_ps(-EXP_MIN / 2.0), ax);
                let t = exp_scaled8(ax, -2.0);
                let r = _mm256_div_ps(_mm256_sub_ps(one, t), _mm256_add_ps(one, t));
                _mm256_or_ps(r, _mm256_and_ps(x, sign))
            }
            // max(0, x) returns x when x is NaN: NaN propagates as in torch.
            Some(Activation::Relu) => _mm256_max_ps(_mm256_setzero_ps(), x),
        }
    }

    /// `act` in place on `n` values (`n` a multiple of 8).
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn activate(act: Activation, y: *mut f32, n: usize) {
        let mut i = 0;
        // SAFETY: n is a multiple of 8 and y holds n values.
        unsafe {
            while i < n {
                let p = y.add(i);
                _mm256_storeu_ps(p, act8(Some(act), _mm256_loadu_ps(p)));
                i += 8;
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{Kind, Layer, avx2};
    use crate::act::{Activation, EXP2_C, EXP2_EIGHTHS, LOG2E, ROUND_MAGIC, SWISH_LINEAR};
    use std::arch::x86_64::*;

    /// # Safety
    /// The CPU must support AVX-512F, AVX2 and FMA; buffers as documented on `super::forward`.
    #[target_feature(enable = "avx512f,avx2,fma")]
    pub(super) unsafe fn forward(
        layers: &[Layer],
        act: Activation,
        a: &mut [f32],
        b: &mut [f32],
    ) -> f32 {
        let (mut src, mut dst) = (a, b);
        let last = layers.len().saturating_sub(1);
        for (i, l) in layers.iter().enumerate() {
            assert!(src.len() >= l.in_pad && dst.len() >= l.out_pad);
            // SAFETY: lengths checked above; weights sized by `Layer::from_torch`.
            unsafe {
                // Hidden layers apply the activation on registers before the store.
                let hidden = (i < last).then_some(act);
                match l.kind {
                    Kind::Cols => cols(l, src.as_ptr(), dst.as_mut_ptr(), hidden),
                    Kind::Dot => {
                        avx2::dot(l, src.as_ptr(), dst.as_mut_ptr());
                        if i < last {
                            avx2::activate(act, dst.as_mut_ptr(), l.out_pad);
                        }
                    }
                }
            }
            std::mem::swap(&mut src, &mut dst);
        }
        src.first().copied().unwrap_or(f32::NAN)
    }

    #[target_feature(enable = "avx512f,avx2,fma")]
    unsafe fn cols(l: &Layer, x: *const f32, y: *mut f32, act: Option<Activation>) {
        // SAFETY: tiles and chunks stay inside `out_pad`; x holds `in_dim` values and every
        // span lies inside `0..in_dim`.
        unsafe {
            if l.sparse {
                // Compact blocks are 8 wide: one AVX2 chunk each.
                for c in 0..l.out_pad / 8 {
                    avx2::chunk(l, c, x, y, act);
                }
                return;
            }
            // 16-wide chunks, then an 8-wide remainder with AVX2.
            let chunks16 = l.out_pad / 16;
            let mut c = 0;
            while c + 2 <= chunks16 {
                tile::<2, 4>(l, c, x, y, act);
                c += 2;
            }
            if c < chunks16 {
                tile::<1, 4>(l, c, x, y, act);
                c += 1;
            }
            if c * 16 < l.out_pad {
                avx2::tile::<1, 4>(l, c * 2, x, y, act);
            }
        }
    }

    /// `R` chunks of 16 outputs of a dense layer starting at 16-chunk `c`, `S` accumulator
    /// sets over all its inputs, then `act`.
    #[target_feature(enable = "avx512f,avx2,fma")]
    #[inline]
    #[allow(clippy::needless_range_loop)] // fixed-size register tiles, indexed on purpose
    unsafe fn tile<const R: usize, const S: usize>(
        l: &Layer,
        c: usize,
        x: *const f32,
        y: *mut f32,
        act: Option<Activation>,
    ) {
        let ld = l.out_pad;
        let n = l.in_dim;
        let w = l.w.as_ptr();
        let off = c * 16;
        // SAFETY: j < in_dim, off + 16R <= out_pad: inside `w` (in_dim * out_pad) and `y`/`b`.
        unsafe {
            // The bias starts the first accumulator set (one add less on the critical path).
            let mut acc = [[_mm512_setzero_ps(); R]; S];
            for r in 0..R {
                acc[0][r] = _mm512_loadu_ps(l.b.as_ptr().add(off + 16 * r));
            }
            let mut j = 0;
            while j + S <= n {
                for s in 0..S {
                    let xs = _mm512_set1_ps(*x.add(j + s));
                    let col = w.add((j + s) * ld + off);
                    for r in 0..R {
                        acc[s][r] =
                            _mm512_fmadd_ps(_mm512_loadu_ps(col.add(16 * r)), xs, acc[s][r]);
                    }
                }
                j += S;
            }
            while j < n {
                let xs = _mm512_set1_ps(*x.add(j));
                let col = w.add(j * ld + off);
                for r in 0..R {
                    acc[0][r] = _mm512_fmadd_ps(_mm512_loadu_ps(col.add(16 * r)), xs, acc[0][r]);
                }
                j += 1;
            }
            super::tree_sum(&mut acc, |a, b| _mm512_add_ps(a, b));
            for r in 0..R {
                _mm512_storeu_ps(y.add(off + 16 * r), act16(act, acc[0][r]));
            }
        }
    }

    /// Swish on 16 lanes, the same formula as `avx2::swish8` (the table in the low half of a
    /// 16-lane `vpermps` index space, read twice).
    #[target_feature(enable = "avx512f,avx2,fma")]
    #[inline]
    fn swish16(x: __m512) -> __m512 {
        let c = |i: usize| _mm512_set1_ps(EXP2_C[i]);
        let big = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(_mm512_abs_ps(x), _mm512_set1_ps(SWISH_LINEAR));
        let kl = _mm512_set1_ps(-8.0 * LOG2E);
        let magic = _mm512_set1_ps(ROUND_MAGIC);
        let tm = _mm512_fmadd_ps(x, kl, magic);
        let m = _mm512_sub_ps(tm, magic);
        let g = _mm512_fmsub_ps(x, kl, m);
        let bits = _mm512_castps_si512(tm);
        let t = &EXP2_EIGHTHS;
        let table = _mm512_setr_ps(
            t[0], t[1], t[2], t[3], t[4], t[5], t[6], t[7], t[0], t[1], t[2], t[3], t[4], t[5],
            t[6], t[7],
        );
        // vpermps reads 4 index bits: entries 8..16 repeat 0..8, so the low 3 bits pick.
        let entry = _mm512_castps_si512(_mm512_permutexvar_ps(bits, table));
        let high = _mm512_and_si512(
            _mm512_slli_epi32::<20>(bits),
            _mm512_set1_epi32(0xFF80_0000_u32 as i32),
        );
        let scale = _mm512_castsi512_ps(_mm512_add_epi32(entry, high));
        let a = _mm512_fmadd_ps(c(0), g, _mm512_set1_ps(1.0));
        let b = _mm512_fmadd_ps(c(2), g, c(1));
        let p = _mm512_fmadd_ps(b, _mm512_mul_ps(g, g), a);
        let s = _mm512_div_ps(x, _mm512_fmadd_ps(p, scale, _mm512_set1_ps(1.0)));
        _mm512_mask_blend_ps(big, s, _mm512_max_ps(_mm512_setzero_ps(), x))
    }

    /// `act` on 16 lanes (`None`: unchanged); swish, ReLU and identity 16 wide, the others as
    /// two 8-lane halves.
    #[target_feature(enable = "avx512f,avx2,fma")]
    #[inline]
    fn act16(act: Option<Activation>, x: __m512) -> __m512 {
        match act {
            None | Some(Activation::Identity) => x,
            Some(Activation::Swish) => swish16(x),
            // max(0, x) returns x when x is NaN: NaN propagates as in torch.
            Some(Activation::Relu) => _mm512_max_ps(_mm512_setzero_ps(), x),
            Some(other) => {
                let lo = avx2::act8(Some(other), _mm512_castps512_ps256(x));
                let hi = _mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(_mm512_castps_pd(x)));
                let hi = avx2::act8(Some(other), hi);
                let v = _mm512_castpd256_pd512(_mm256_castps_pd(lo));
                _mm512_castpd_ps(_mm512_insertf64x4::<1>(v, _mm256_castps_pd(hi)))
            }
        }
    }

    /// Swish in place on `n` values (`n` a multiple of 8): the activation pass the layers fuse,
    /// for the error-bound tests.
    #[cfg(test)]
    #[target_feature(enable = "avx512f,avx2,fma")]
    pub(super) unsafe fn swish(y: *mut f32, n: usize) {
        let mut i = 0;
        // SAFETY: y holds n values; the tail of 8 goes through AVX2.
        unsafe {
            while i + 16 <= n {
                let p = y.add(i);
                _mm512_storeu_ps(p, swish16(_mm512_loadu_ps(p)));
                i += 16;
            }
            if i < n {
                avx2::activate(Activation::Swish, y.add(i), n - i);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Apply `act` to `xs` with the given ISA through a one-layer identity network path.
    fn activate_with(isa: Isa, act: Activation, xs: &[f32]) -> Vec<f32> {
        #[cfg(target_arch = "x86_64")]
        if isa == Isa::Avx512 && act == Activation::Swish {
            // 16-wide body plus the 8-wide AVX2 tail: pad to 8, run, cut.
            let mut buf = xs.to_vec();
            buf.resize(xs.len().div_ceil(8) * 8, 0.0);
            // SAFETY: only called when detected; buf length is a multiple of 8.
            unsafe { avx512::swish(buf.as_mut_ptr(), buf.len()) };
            buf.truncate(xs.len());
            return buf;
        }
        let isa = if isa == Isa::Avx512 {
            Isa::Avx2Fma
        } else {
            isa
        };
        let mut out = Vec::with_capacity(xs.len());
        for chunk in xs.chunks(8) {
            let mut buf = [0.0f32; 8];
            buf[..chunk.len()].copy_from_slice(chunk);
            match isa {
                #[cfg(target_arch = "x86_64")]
                // SAFETY: only called when detected.
                Isa::Avx2Fma => unsafe { avx2::activate(act, buf.as_mut_ptr(), 8) },
                _ => buf.iter_mut().for_each(|v| *v = act.apply(*v)),
            }
            out.extend_from_slice(&buf[..chunk.len()]);
        }
        out
    }

    fn grid() -> Vec<f32> {
        let mut xs: Vec<f32> = (0..=2_000_000).map(|i| -100.0 + i as f32 * 1e-4).collect();
        xs.extend([
            0.0,
            -0.0,
            1e-30,
            -1e-30,
            86.9,
            87.1,
            -86.9,
            -87.1,
            1e30,
            -1e30,
            f32::MAX,
            f32::MIN,
        ]);
        xs
    }

    #[test]
    fn swish_error_bound_all_isas() {
        let xs = grid();
        for isa in Isa::ALL.into_iter().filter(|i| i.supported()) {
            let ys = activate_with(isa, Activation::Swish, &xs);
            let mut worst = 0.0f64;
            for (x, y) in xs.iter().zip(&ys) {
                let r = Activation::Swish.reference(*x as f64);
                let r = if r.is_nan() { 0.0 } else { r };
                let err = (*y as f64 - r).abs() / r.abs().max(1.0);
                worst = worst.max(err);
                assert!(err <= 2.5e-7, "{isa:?} swish({x}) = {y}, exact {r}");
            }
            eprintln!("{isa:?}: max swish error {worst:.3e} (relative to max(1, |swish|))");
        }
    }

    #[test]
    fn other_activations_close_all_isas() {
        let xs = grid();
        for act in [
            Activation::Softsign,
            Activation::Tanh,
            Activation::Relu,
            Activation::Identity,
        ] {
            for isa in Isa::ALL.into_iter().filter(|i| i.supported()) {
                let ys = activate_with(isa, act, &xs);
                for (x, y) in xs.iter().zip(&ys) {
                    let r = act.reference(*x as f64);
                    let err = (*y as f64 - r).abs() / r.abs().max(1.0);
                    assert!(err <= 3e-7, "{isa:?} {act:?}({x}) = {y}, exact {r}");
                }
            }
        }
    }

    /// An averaged-ensemble shape: 40 inputs -> 34 (dense) -> 34 -> 34 (4 blocks of 8 and a
    /// 2 x 2 block, as `grf_train.models.ensemble` plus the linear skip) -> 1.
    fn ensemble_layers() -> Vec<(usize, usize, Vec<f32>, Vec<f32>)> {
        let mut seed = 7u32;
        let mut rnd = move || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (seed >> 8) as f32 / (1u32 << 24) as f32 - 0.5
        };
        let block = |o: usize, j: usize| (o < 32 && o / 8 == j / 8) || (o >= 32 && j >= 32);
        let mut layers = Vec::new();
        let dense: Vec<f32> = (0..34 * 40).map(|_| rnd()).collect();
        layers.push((34, 40, dense, (0..34).map(|_| rnd()).collect()));
        for _ in 0..2 {
            let w = (0..34 * 34)
                .map(|k| if block(k / 34, k % 34) { rnd() } else { 0.0 })
                .collect();
            layers.push((34, 34, w, (0..34).map(|_| rnd()).collect()));
        }
        layers.push((1, 34, (0..34).map(|_| rnd()).collect(), vec![rnd()]));
        layers
    }

    #[test]
    fn block_diagonal_layers_sum_only_their_blocks_and_match_the_dense_sum() {
        let spec = ensemble_layers();
        let layers: Vec<Layer> = spec
            .iter()
            .map(|(o, i, w, b)| Layer::from_torch(*o, *i, w, b))
            .collect();
        assert!(!layers[0].sparse && layers[1].sparse && layers[2].sparse);
        assert_eq!(
            layers[1].spans,
            vec![(0, 8), (8, 16), (16, 24), (24, 32), (32, 34)]
        );
        assert_eq!(layers[1].starts, vec![0, 64, 128, 192, 256]);
        assert_eq!(
            layers[1].w.len(),
            4 * 64 + 2 * 8,
            "compact: the blocks only"
        );
        let x: Vec<f32> = (0..40).map(|k| (k as f32 * 0.37).sin() * 2.0).collect();
        // f64 reference over every weight, zeros included.
        let mut a: Vec<f64> = x.iter().map(|v| *v as f64).collect();
        for (n, (o, i, w, b)) in spec.iter().enumerate() {
            let mut z: Vec<f64> = (0..*o)
                .map(|r| b[r] as f64 + (0..*i).map(|j| w[r * i + j] as f64 * a[j]).sum::<f64>())
                .collect();
            if n + 1 < spec.len() {
                z.iter_mut()
                    .for_each(|v| *v = Activation::Swish.reference(*v));
            }
            a = z;
        }
        for isa in Isa::ALL.into_iter().filter(|i| i.supported()) {
            let mut buf_a = vec![0.0f32; 48];
            let mut buf_b = vec![0.0f32; 48];
            buf_a[..40].copy_from_slice(&x);
            let y = forward(isa, &layers, Activation::Swish, &mut buf_a, &mut buf_b);
            assert!(
                (y as f64 - a[0]).abs() <= 1e-5 * a[0].abs().max(1.0),
                "{isa:?}: {y} vs {}",
                a[0]
            );
        }
    }

    /// `rows::<R, S>` without activation, emulated in scalar f32 with the documented order:
    /// the bias starts set 0, input `j` goes into set `j % S` while a whole group of `S`
    /// remains, the rest into set 0, every product fused (`mul_add`), then the sets' tree sum.
    fn rows_in_order(w: &[f32], ld: usize, x: &[f32], b: &[f32], s: usize, o: usize) -> f32 {
        let n = x.len();
        let mut acc = vec![0.0f32; s];
        acc[0] = b[o];
        let whole = n / s * s;
        for (j, xj) in x.iter().enumerate() {
            let set = if j < whole { j % s } else { 0 };
            acc[set] = w[j * ld + o].mul_add(*xj, acc[set]);
        }
        let mut width = s;
        while width > 1 {
            let half = width / 2;
            for k in 0..half {
                acc[k] += acc[k + half];
            }
            if width % 2 == 1 {
                acc[0] += acc[width - 1];
            }
            width = half;
        }
        acc[0]
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn dense_tiles_sum_in_the_documented_order_bit_for_bit() {
        if !Isa::Avx2Fma.supported() {
            return;
        }
        let mut seed = 11u32;
        let mut rnd = move || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (seed >> 8) as f32 / (1u32 << 24) as f32 - 0.5
        };
        // Input counts with and without whole blocks of 8 and remainders of every kind.
        for n in [1, 3, 7, 8, 13, 14, 20, 32, 40] {
            let ld = 32;
            let w: Vec<f32> = (0..n * ld).map(|_| rnd()).collect();
            let x: Vec<f32> = (0..n).map(|_| 4.0 * rnd()).collect();
            let b: Vec<f32> = (0..ld).map(|_| rnd()).collect();
            let check = |got: &[f32], r: usize, s: usize| {
                for (o, g) in got.iter().enumerate().take(8 * r) {
                    let want = rows_in_order(&w, ld, &x, &b, s, o);
                    assert_eq!(g.to_bits(), want.to_bits(), "n {n} R {r} S {s} output {o}");
                }
            };
            let mut y = [0.0f32; 32];
            // SAFETY: AVX2 and FMA checked above; w holds n ld values, x n, b and y 32.
            unsafe {
                let (wp, xp, bp, yp) = (w.as_ptr(), x.as_ptr(), b.as_ptr(), y.as_mut_ptr());
                avx2::rows::<4, 2>(wp, ld, xp, n, bp, yp, None);
                check(&y, 4, 2);
                avx2::rows::<2, 4>(wp, ld, xp, n, bp, yp, None);
                check(&y, 2, 4);
                avx2::rows::<1, 4>(wp, ld, xp, n, bp, yp, None);
                check(&y, 1, 4);
                avx2::rows::<2, 3>(wp, ld, xp, n, bp, yp, None);
                check(&y, 2, 3);
            }
        }
    }

    #[test]
    fn nan_propagates() {
        for act in [
            Activation::Swish,
            Activation::Softsign,
            Activation::Tanh,
            Activation::Relu,
            Activation::Identity,
        ] {
            for isa in Isa::ALL.into_iter().filter(|i| i.supported()) {
                let ys = activate_with(isa, act, &[f32::NAN, 1.0]);
                assert!(ys[0].is_nan(), "{isa:?} {act:?}");
            }
        }
    }

    #[test]
    fn exp_fast_relative_error() {
        for i in 0..=1_740_000 {
            let x = -87.0 + i as f32 * 1e-4;
            let r = (x as f64).exp();
            let e = crate::act::exp_fast(x) as f64;
            assert!(
                ((e - r) / r).abs() <= 2e-7 + 8e-8 * x.abs() as f64,
                "exp({x}) = {e}, exact {r}"
            );
        }
    }
}
