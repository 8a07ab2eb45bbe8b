//! Criterion benchmarks: stage 1, bridge and the full update with the paper's architectures,
//! and the default ensemble bridge's shape in its two kernels (random weights;
//! `grf-infer bench --model M1.safetensors` uses the authors' weights).

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use grf_infer::bench::demo_states;
use grf_infer::{Activation, BridgeNet, GrfEstimator, Mlp, Stage1Net, TwoStageEstimator};

fn nets() -> (Stage1Net, BridgeNet) {
    (
        Stage1Net::paper_random(1).unwrap(),
        BridgeNet::paper_random(2).unwrap(),
    )
}

fn benches(c: &mut Criterion) {
    let (mut s1, mut b) = nets();
    let x1: Vec<f32> = (0..14).map(|j| 0.1 * j as f32 - 0.5).collect();
    c.bench_function("stage1 forward (14-32x8-1, swish)", |bench| {
        bench.iter(|| {
            s1.mlp.input_mut().copy_from_slice(black_box(&x1));
            black_box(s1.mlp.run())
        })
    });
    let x2: Vec<f32> = (0..20).map(|j| 40.0 + j as f32 * 0.1).collect();
    c.bench_function("bridge forward (20-8x6-1, swish)", |bench| {
        bench.iter(|| {
            b.mlp.input_mut().copy_from_slice(black_box(&x2));
            black_box(b.mlp.run())
        })
    });
    // The default bridge's shape: 8 members of 6 x 8 plus the skip's pair, 40 inputs.
    let mut ens = Mlp::random_ensemble(40, 8, &[8; 6], 2, Activation::Swish, 3).unwrap();
    let x3: Vec<f32> = (0..40).map(|j| 40.0 + j as f32 * 0.1).collect();
    for (name, lanes) in [
        (
            "ensemble bridge forward (40-66x6-1, 8 members in lanes)",
            true,
        ),
        (
            "ensemble bridge forward (40-66x6-1, chunked kernels)",
            false,
        ),
    ] {
        ens.set_lane_kernel(lanes);
        c.bench_function(name, |bench| {
            bench.iter(|| {
                ens.input_mut().copy_from_slice(black_box(&x3));
                black_box(ens.run())
            })
        });
    }
    let states = demo_states(4096);
    let mut est = TwoStageEstimator::from_parts(s1, Some(b)).unwrap();
    let mut k = 0usize;
    c.bench_function("two-stage update", |bench| {
        bench.iter(|| {
            k = (k + 1) % states.len();
            black_box(est.update(black_box(&states[k])))
        })
    });
}

criterion_group!(infer, benches);
criterion_main!(infer);
