//! Ensembles of narrow networks evaluated one member per SIMD lane.
//!
//! An averaged ensemble (`grf_train.models.ensemble`) is one wide MLP whose hidden layers are
//! block diagonal: member `m` owns a block of units in every hidden layer, and the members meet
//! only at the shared input and the summed output. The chunked kernels ([`crate::kernel`])
//! compute such a layer block by block: each output chunk broadcasts its inputs from memory and
//! sums its partial products in a tree. With eight members of at most eight units, this module
//! turns the layout around: the vector `h[u]` holds unit `u` of all eight members, one per lane,
//! so a hidden layer is `h'[u] = act(b[u] + sum_j w[u][j] * h[j])` on whole vectors, with the
//! activations kept in registers from layer to layer (no broadcast, no store, no tree sum).
//! The bridge's default ensemble (8 members of 6 x 8 swish units plus the skip's pair) is the
//! case this layout is for; `grf-infer bench` times it against the chunked kernels in one run.
//!
//! The members are found at load from the zero pattern alone (`Lanes::detect`): hidden units
//! joined by a nonzero weight between consecutive hidden layers belong to one member (connected
//! components). Eight members of one shape (the most common one, at most 8 units per layer;
//! narrower layers are padded with zero units, which every activation keeps at zero) go into
//! the lanes. Every other hidden unit (e.g. the two units carrying the bridge's linear skip,
//! `grf_train.bridge.add_linear_skip`) forms the *rest*, at most 8 units per layer, carried in
//! one more vector alongside the lanes (its units broadcast from that register); otherwise the
//! network stays with the chunked kernels. Nothing in the file marks an ensemble. The result is
//! the same function up to f32 rounding (the sums run in another order): tested against the
//! chunked kernels here and against torch in `tests/python/test_train_bridge.py`.

use crate::act::Activation;
use crate::kernel::Aligned;
use crate::mlp::LinearSpec;

/// Members evaluated together: one per lane of a 256-bit vector of f32.
pub const LANES: usize = 8;

/// An ensemble of [`LANES`] members laid out one member per lane, plus the rest of the network.
#[derive(Debug, Clone)]
pub(crate) struct Lanes {
    /// Network inputs (normalised values are read from the input buffer).
    pub n_in: usize,
    /// Hidden layers.
    pub depth: usize,
    /// First layer: for input `k` and unit `u`, the 8 members' weights at `(k * 8 + u) * 8`.
    pub w_in: Aligned,
    /// First layer's biases: unit `u`'s 8 members at `u * 8`.
    pub b_in: Aligned,
    /// Hidden-to-hidden layer `t` (`0..depth - 1`): unit `u` from unit `j` at
    /// `((t * 8 + u) * 8 + j) * 8`.
    pub w_hid: Aligned,
    /// Their biases: layer `t`, unit `u` at `(t * 8 + u) * 8`.
    pub b_hid: Aligned,
    /// Output weights: unit `u`'s 8 members at `u * 8`.
    pub w_out: Aligned,
    /// The rest's width in each hidden layer (at most 8 each, 0 for none).
    pub rest_width: Vec<usize>,
    /// The rest's first layer: input `k`'s weights to its units at `k * 8`.
    pub r_in: Aligned,
    /// The rest's biases: hidden layer `t`'s units at `t * 8`.
    pub r_b: Aligned,
    /// The rest's hidden-to-hidden layer `t`: from unit `j` to its units at `(t * 8 + j) * 8`.
    pub r_hid: Aligned,
    /// The rest's output weights.
    pub r_out: Aligned,
    /// The output bias.
    pub b_out: f32,
}

/// Disjoint sets over hidden units (path halving, union by index).
struct Sets(Vec<usize>);

impl Sets {
    fn find(&mut self, mut i: usize) -> usize {
        while self.0[i] != i {
            self.0[i] = self.0[self.0[i]];
            i = self.0[i];
        }
        i
    }

    fn union(&mut self, a: usize, b: usize) {
        let (a, b) = (self.find(a), self.find(b));
        if a != b {
            self.0[a.max(b)] = a.min(b);
        }
    }
}

impl Lanes {
    /// The lane layout of `linears` (validated torch-layout layers, the last with one output),
    /// or `None` when the network is not such an ensemble: fewer than two hidden layers, fewer
    /// than [`LANES`] members of one shape at most 8 units wide, or a rest wider than 8 units
    /// in some hidden layer.
    pub(crate) fn detect(linears: &[LinearSpec]) -> Option<Lanes> {
        let depth = linears.len().checked_sub(1)?;
        if depth < 2 {
            return None;
        }
        let widths: Vec<usize> = linears[..depth].iter().map(|l| l.out_dim).collect();
        // Wider layers cannot hold 8 members of at most 8 units and a rest of at most 8; the
        // bound also keeps the search linear in the file size.
        if widths.iter().any(|&w| w > LANES * LANES + LANES) {
            return None;
        }
        let offset: Vec<usize> = widths
            .iter()
            .scan(0, |acc, &w| {
                let at = *acc;
                *acc += w;
                Some(at)
            })
            .collect();
        let total: usize = widths.iter().sum();
        let mut sets = Sets((0..total).collect());
        for t in 1..depth {
            let l = &linears[t];
            for i in 0..l.out_dim {
                for j in 0..l.in_dim {
                    if l.weight[i * l.in_dim + j] != 0.0 {
                        sets.union(offset[t] + i, offset[t - 1] + j);
                    }
                }
            }
        }
        let root: Vec<usize> = (0..total).map(|u| sets.find(u)).collect();
        // A member has a unit in every hidden layer, so at least `depth` units: only such
        // components (at most total / depth of them) get a shape, their units per layer.
        let mut size = vec![0usize; total];
        for &r in &root {
            size[r] += 1;
        }
        let mut candidate = vec![usize::MAX; total];
        let mut roots: Vec<usize> = Vec::new();
        for &r in &root {
            if size[r] >= depth && candidate[r] == usize::MAX {
                candidate[r] = roots.len();
                roots.push(r);
            }
        }
        let mut shapes = vec![vec![0usize; depth]; roots.len()];
        for (t, &w) in widths.iter().enumerate() {
            for i in 0..w {
                let c = candidate[root[offset[t] + i]];
                if c != usize::MAX {
                    shapes[c][t] += 1;
                }
            }
        }
        let fits = |s: &Vec<usize>| s.iter().all(|n| (1..=LANES).contains(n));
        // The most common shape among the components that fit in the lanes (the first on ties).
        let count = |s: &Vec<usize>| shapes.iter().filter(|t| *t == s).count();
        let common = shapes
            .iter()
            .filter(|s| fits(s))
            .rev()
            .max_by_key(|s| count(s))?;
        let lane: Vec<usize> = (0..roots.len())
            .filter(|&c| shapes[c] == *common)
            .take(LANES)
            .collect();
        if lane.len() < LANES {
            return None;
        }
        // Each lane member's units per layer, and the rest (every other unit), in unit order.
        let mut lane_of = vec![usize::MAX; roots.len()];
        for (m, &c) in lane.iter().enumerate() {
            lane_of[c] = m;
        }
        let mut members = vec![vec![Vec::new(); depth]; LANES];
        let mut rest = vec![Vec::new(); depth];
        for (t, &w) in widths.iter().enumerate() {
            for i in 0..w {
                let c = candidate[root[offset[t] + i]];
                match lane_of.get(c) {
                    Some(&m) if m != usize::MAX => members[m][t].push(i),
                    _ => rest[t].push(i),
                }
            }
        }
        if rest.iter().any(|units: &Vec<usize>| units.len() > LANES) {
            return None;
        }

        let w = |t: usize, i: usize, j: usize| linears[t].weight[i * linears[t].in_dim + j];
        let n_in = linears[0].in_dim;
        let last = &linears[depth];
        let mut out = Lanes {
            n_in,
            depth,
            w_in: Aligned::zeros(n_in * LANES * LANES),
            b_in: Aligned::zeros(LANES * LANES),
            w_hid: Aligned::zeros((depth - 1) * LANES * LANES * LANES),
            b_hid: Aligned::zeros((depth - 1) * LANES * LANES),
            w_out: Aligned::zeros(LANES * LANES),
            rest_width: rest.iter().map(Vec::len).collect(),
            r_in: Aligned::zeros(n_in * LANES),
            r_b: Aligned::zeros(depth * LANES),
            r_hid: Aligned::zeros((depth - 1) * LANES * LANES),
            r_out: Aligned::zeros(LANES),
            b_out: last.bias[0],
        };
        for (m, units) in members.iter().enumerate() {
            for (u, &i) in units[0].iter().enumerate() {
                for k in 0..n_in {
                    out.w_in[(k * LANES + u) * LANES + m] = w(0, i, k);
                }
                out.b_in[u * LANES + m] = linears[0].bias[i];
            }
            for t in 1..depth {
                for (u, &i) in units[t].iter().enumerate() {
                    for (v, &j) in units[t - 1].iter().enumerate() {
                        out.w_hid[(((t - 1) * LANES + u) * LANES + v) * LANES + m] = w(t, i, j);
                    }
                    out.b_hid[((t - 1) * LANES + u) * LANES + m] = linears[t].bias[i];
                }
            }
            for (u, &i) in units[depth - 1].iter().enumerate() {
                out.w_out[u * LANES + m] = w(depth, 0, i);
            }
        }
        for (t, units) in rest.iter().enumerate() {
            for (r, &i) in units.iter().enumerate() {
                if t == 0 {
                    for k in 0..n_in {
                        out.r_in[k * LANES + r] = w(0, i, k);
                    }
                } else {
                    for (v, &j) in rest[t - 1].iter().enumerate() {
                        out.r_hid[((t - 1) * LANES + v) * LANES + r] = w(t, i, j);
                    }
                }
                out.r_b[t * LANES + r] = linears[t].bias[i];
            }
        }
        for (r, &i) in rest[depth - 1].iter().enumerate() {
            out.r_out[r] = w(depth, 0, i);
        }
        Some(out)
    }
}

/// The network's output before de-normalisation, on the normalised input `x`.
///
/// # Safety
/// The CPU must support AVX2 and FMA; `x` holds `lanes.n_in` values.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn forward_avx2(lanes: &Lanes, act: Activation, x: *const f32) -> f32 {
    // One copy of the kernel per activation, so that the activation is inlined and the
    // activations stay in registers (a run-time choice spilled them to the stack).
    // SAFETY: as documented above, passed on.
    unsafe {
        match act {
            Activation::Swish => forward_with::<SWISH>(lanes, x),
            Activation::Softsign => forward_with::<SOFTSIGN>(lanes, x),
            Activation::Tanh => forward_with::<TANH>(lanes, x),
            Activation::Relu => forward_with::<RELU>(lanes, x),
            Activation::Identity => forward_with::<IDENTITY>(lanes, x),
        }
    }
}

#[cfg(target_arch = "x86_64")]
const SWISH: u8 = 0;
#[cfg(target_arch = "x86_64")]
const SOFTSIGN: u8 = 1;
#[cfg(target_arch = "x86_64")]
const TANH: u8 = 2;
#[cfg(target_arch = "x86_64")]
const RELU: u8 = 3;
#[cfg(target_arch = "x86_64")]
const IDENTITY: u8 = 4;

#[cfg(target_arch = "x86_64")]
/// The activation a kernel copy was made for.
const fn activation(code: u8) -> Activation {
    match code {
        SWISH => Activation::Swish,
        SOFTSIGN => Activation::Softsign,
        TANH => Activation::Tanh,
        RELU => Activation::Relu,
        _ => Activation::Identity,
    }
}

/// [`forward_avx2`] for the activation coded `A`.
///
/// # Safety
/// As [`forward_avx2`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
#[allow(clippy::needless_range_loop)] // fixed-size register sets, indexed on purpose
unsafe fn forward_with<const A: u8>(lanes: &Lanes, x: *const f32) -> f32 {
    use crate::kernel::act8;
    use std::arch::x86_64::*;
    let act = const { activation(A) };
    // SAFETY: every offset below stays inside the buffers sized in `Lanes::detect` (all of
    // them 64-byte aligned, every offset a multiple of 8 values); x holds n_in values.
    unsafe {
        let at = |buf: &Aligned, i: usize| _mm256_load_ps(buf.as_ptr().add(i));
        let mut h = [_mm256_setzero_ps(); LANES];
        // The rest's units, one per lane of `r`.
        let mut r = _mm256_setzero_ps();
        // First layer: four units at a time with two accumulator sets over the inputs; the
        // rest rides along with the first four.
        for half in 0..2 {
            let mut acc = [[_mm256_setzero_ps(); 4]; 2];
            let mut racc = [_mm256_setzero_ps(); 2];
            for u in 0..4 {
                acc[0][u] = at(&lanes.b_in, (4 * half + u) * LANES);
            }
            racc[0] = at(&lanes.r_b, 0);
            let mut k = 0;
            // Blocks of 8 inputs broadcast from registers, as `kernel`'s dense tiles do (the
            // same inputs into the same sets in the same order as the loop below).
            while k + 8 <= lanes.n_in {
                let halves = [
                    crate::kernel::splat_source(x.add(k)),
                    crate::kernel::splat_source(x.add(k + 4)),
                ];
                for e in 0..8 {
                    let xs = crate::kernel::splat(halves[e / 4], e % 4);
                    let s = e % 2;
                    for u in 0..4 {
                        let wv = at(&lanes.w_in, ((k + e) * LANES + 4 * half + u) * LANES);
                        acc[s][u] = _mm256_fmadd_ps(wv, xs, acc[s][u]);
                    }
                    if half == 0 {
                        racc[s] = _mm256_fmadd_ps(at(&lanes.r_in, (k + e) * LANES), xs, racc[s]);
                    }
                }
                k += 8;
            }
            while k + 2 <= lanes.n_in {
                for s in 0..2 {
                    let xs = _mm256_set1_ps(*x.add(k + s));
                    for u in 0..4 {
                        let wv = at(&lanes.w_in, ((k + s) * LANES + 4 * half + u) * LANES);
                        acc[s][u] = _mm256_fmadd_ps(wv, xs, acc[s][u]);
                    }
                    if half == 0 {
                        racc[s] = _mm256_fmadd_ps(at(&lanes.r_in, (k + s) * LANES), xs, racc[s]);
                    }
                }
                k += 2;
            }
            if k < lanes.n_in {
                let xs = _mm256_set1_ps(*x.add(k));
                for u in 0..4 {
                    let wv = at(&lanes.w_in, (k * LANES + 4 * half + u) * LANES);
                    acc[0][u] = _mm256_fmadd_ps(wv, xs, acc[0][u]);
                }
                if half == 0 {
                    racc[0] = _mm256_fmadd_ps(at(&lanes.r_in, k * LANES), xs, racc[0]);
                }
            }
            for u in 0..4 {
                h[4 * half + u] = act8(Some(act), _mm256_add_ps(acc[0][u], acc[1][u]));
            }
            if half == 0 {
                r = act8(Some(act), _mm256_add_ps(racc[0], racc[1]));
            }
        }
        // Hidden layers: whole vectors, activations kept in registers; the rest broadcasts
        // its few units from its register.
        // Input-major, so that each input dies after its column and the activations find
        // registers free (16 in AVX2: 8 accumulators, the inputs and the activation's
        // temporaries).
        for t in 0..lanes.depth - 1 {
            let mut acc = [_mm256_setzero_ps(); LANES];
            for u in 0..LANES {
                acc[u] = at(&lanes.b_hid, (t * LANES + u) * LANES);
            }
            for j in 0..LANES {
                for u in 0..LANES {
                    let wv = at(&lanes.w_hid, ((t * LANES + u) * LANES + j) * LANES);
                    acc[u] = _mm256_fmadd_ps(wv, h[j], acc[u]);
                }
            }
            let mut racc = at(&lanes.r_b, (t + 1) * LANES);
            for j in 0..lanes.rest_width[t] {
                let rj = _mm256_permutevar8x32_ps(r, _mm256_set1_epi32(j as i32));
                racc = _mm256_fmadd_ps(at(&lanes.r_hid, (t * LANES + j) * LANES), rj, racc);
            }
            r = act8(Some(act), racc);
            for u in 0..LANES {
                h[u] = act8(Some(act), acc[u]);
            }
        }
        let mut acc = [_mm256_setzero_ps(); 2];
        for u in 0..LANES {
            acc[u % 2] = _mm256_fmadd_ps(at(&lanes.w_out, u * LANES), h[u], acc[u % 2]);
        }
        acc[0] = _mm256_fmadd_ps(at(&lanes.r_out, 0), r, acc[0]);
        let s = _mm256_add_ps(acc[0], acc[1]);
        let q = _mm_add_ps(_mm256_castps256_ps128(s), _mm256_extractf128_ps::<1>(s));
        let q = _mm_add_ps(q, _mm_movehl_ps(q, q));
        let q = _mm_add_ss(q, _mm_shuffle_ps::<0b01>(q, q));
        _mm_cvtss_f32(q) + lanes.b_out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Mlp;
    use crate::kernel::Isa;

    // `Mlp::random_ensemble`'s layers (the lanes are built from torch-layout layers).
    use crate::mlp::random_ensemble_layers as ensemble;

    fn outputs(mlp: &mut Mlp, lanes: bool, n_in: usize) -> Vec<f32> {
        assert!(mlp.set_lane_kernel(lanes));
        (0..200)
            .map(|k| {
                let x: Vec<f32> = (0..n_in)
                    .map(|j| 3.0 * ((k * 31 + j * 7) as f32 * 0.173).sin())
                    .collect();
                mlp.forward(&x).unwrap_or(f32::NAN)
            })
            .collect()
    }

    fn assert_same(specs: &[LinearSpec], act: Activation) {
        let n_in = specs[0].in_dim;
        let mut mlp = Mlp::new("test", specs, act, None, None).unwrap();
        if !Isa::Avx2Fma.supported() {
            return;
        }
        assert_eq!(mlp.lane_members(), LANES, "{act:?}: the lanes are used");
        let (lanes, chunked) = (
            outputs(&mut mlp, true, n_in),
            outputs(&mut mlp, false, n_in),
        );
        assert_eq!(mlp.lane_members(), 0);
        for (k, (a, b)) in lanes.iter().zip(&chunked).enumerate() {
            assert!(
                (a - b).abs() <= 2e-6 * b.abs().max(1.0),
                "{act:?} input {k}: lanes {a} chunked {b}"
            );
        }
    }

    #[test]
    fn eight_members_with_a_carry_pair_run_in_lanes_as_the_chunked_kernels_do() {
        for act in [
            Activation::Swish,
            Activation::Relu,
            Activation::Tanh,
            Activation::Softsign,
            Activation::Identity,
        ] {
            assert_same(&ensemble(40, 8, &[8; 6], 2, 1), act);
        }
    }

    #[test]
    fn narrower_and_uneven_members_and_no_rest_also_run_in_lanes() {
        assert_same(&ensemble(20, 8, &[5, 3, 8], 0, 2), Activation::Swish);
        assert_same(&ensemble(7, 8, &[1, 1], 8, 3), Activation::Swish);
        // Odd input count (the first layer's remainder input).
        assert_same(&ensemble(13, 8, &[8, 8], 1, 4), Activation::Swish);
    }

    #[test]
    fn more_than_eight_members_put_the_others_in_the_rest_when_it_fits() {
        // Nine members of 4: eight in the lanes, the ninth (4 units) in the rest.
        assert_same(&ensemble(10, 9, &[4, 4, 4], 0, 5), Activation::Swish);
    }

    #[test]
    fn other_networks_are_not_taken_for_ensembles() {
        let dense = |sizes: &[usize]| crate::mlp::random_layers(sizes, 9);
        for (what, specs) in [
            ("a dense network", dense(&crate::PAPER_STAGE1_SIZES)),
            ("one hidden layer", dense(&[20, 64, 1])),
            ("seven members", ensemble(20, 7, &[8; 4], 2, 6)),
            ("members wider than 8", ensemble(20, 8, &[9, 9], 0, 7)),
            ("a rest wider than 8", ensemble(20, 8, &[8, 8], 9, 8)),
            (
                "sixteen members of 8 (a rest of 64)",
                ensemble(20, 16, &[8, 8], 0, 10),
            ),
        ] {
            assert!(Lanes::detect(&specs).is_none(), "{what}");
            let mut mlp = Mlp::new("test", &specs, Activation::Swish, None, None).unwrap();
            assert_eq!(mlp.lane_members(), 0, "{what}");
            assert!(!mlp.set_lane_kernel(true), "{what}");
        }
    }

    #[test]
    fn the_comparison_sees_every_member() {
        if !Isa::Avx2Fma.supported() {
            return;
        }
        let specs = ensemble(12, 8, &[8; 3], 2, 12);
        let lanes = Lanes::detect(&specs).expect("an ensemble");
        let mut chunked = Mlp::new("test", &specs, Activation::Swish, None, None).unwrap();
        chunked.set_lane_kernel(false);
        let x: Vec<f32> = (0..12).map(|j| j as f32 * 0.3 - 1.0).collect();
        let want = chunked.forward(&x).unwrap();
        // SAFETY: AVX2 and FMA checked above; x holds n_in values.
        let run = |l: &Lanes| unsafe { forward_avx2(l, Activation::Swish, x.as_ptr()) };
        assert!((run(&lanes) - want).abs() < 1e-5);
        for m in 0..LANES {
            let mut dropped = lanes.clone();
            for u in 0..LANES {
                dropped.w_out[u * LANES + m] = 0.0;
            }
            assert!(
                (run(&dropped) - want).abs() > 1e-4,
                "member {m} dropped unnoticed"
            );
        }
        let mut no_rest = lanes.clone();
        no_rest.r_out.fill(0.0);
        assert!(
            (run(&no_rest) - want).abs() > 1e-4,
            "rest dropped unnoticed"
        );
    }

    #[test]
    fn the_search_stays_linear_on_deep_or_wide_networks() {
        // 511 hidden layers of 72 units with zero hidden weights: 36,792 components of one
        // unit each, none a member (none has a unit in every layer, so none gets a shape).
        let mut deep = crate::mlp::random_layers(&[20, 72, 1], 13);
        let zero = LinearSpec {
            out_dim: 72,
            in_dim: 72,
            weight: vec![0.0; 72 * 72],
            bias: vec![0.0; 72],
        };
        deep.splice(1..1, std::iter::repeat_n(zero, 510));
        assert_eq!(deep.len(), 512);
        assert!(Lanes::detect(&deep).is_none());
        // 8 members of 8 plus 9 more units: too wide at once.
        assert!(Lanes::detect(&ensemble(20, 8, &[8, 8], 9, 14)).is_none());
        // The deep ensemble of the right shape is found.
        assert!(Lanes::detect(&ensemble(20, 8, &[4; 100], 2, 15)).is_some());
    }

    #[test]
    fn portable_isa_uses_the_chunked_kernels() {
        let mut mlp = Mlp::new(
            "test",
            &ensemble(16, 8, &[8; 3], 2, 11),
            Activation::Swish,
            None,
            None,
        )
        .unwrap();
        assert!(mlp.set_isa(Isa::Portable));
        assert_eq!(mlp.lane_members(), 0);
    }
}
