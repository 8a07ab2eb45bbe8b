//! Behaviour of the two-stage estimator: features, warm-up, bad input, batch = online, ISAs.

mod common;

use common::*;
use grf_infer::bench::demo_states;
use grf_infer::{Activation, GrfEstimator, Isa, JointState, Mlp, ModelFile, TwoStageEstimator};

/// f64 reference of an MLP from torch-layout tensors.
fn reference(ts: &[T], stage: &str, act: Activation, x: &[f64]) -> f64 {
    let mut h: Vec<f64> = x.to_vec();
    let n = ts
        .iter()
        .filter(|t| t.name.starts_with(&format!("{stage}.layers.")) && t.name.ends_with("weight"))
        .count();
    for i in 0..n {
        let w = ts
            .iter()
            .find(|t| t.name == format!("{stage}.layers.{i}.weight"))
            .unwrap();
        let b = ts
            .iter()
            .find(|t| t.name == format!("{stage}.layers.{i}.bias"))
            .unwrap();
        let (o, k) = (w.shape[0], w.shape[1]);
        if i > 0 {
            h = h.iter().map(|v| act.reference(*v)).collect();
        }
        h = (0..o)
            .map(|r| {
                b.data[r] as f64 + (0..k).map(|c| w.data[r * k + c] as f64 * h[c]).sum::<f64>()
            })
            .collect();
    }
    h[0]
}

fn tensors() -> Vec<T> {
    let mut ts = stage("stage1", &[14, 32, 32, 32, 32, 32, 32, 32, 32, 1], 1);
    ts.extend(stage("bridge", &[20, 8, 8, 8, 8, 8, 8, 1], 100));
    ts
}

fn features(states: &[JointState], t: usize) -> Vec<f64> {
    let at = |lag: usize| states[t.saturating_sub(lag)];
    let mut x = Vec::new();
    for k in 0..4 {
        for lag in [0, 20, 40] {
            let s = at(lag);
            x.push([s.q[0], s.q[1], s.dq[0], s.dq[1]][k]);
        }
    }
    x.push(states[t].tau[0]);
    x.push(states[t].tau[1]);
    x
}

#[test]
fn matches_f64_reference_in_authors_column_order() {
    let ts = tensors();
    let mut est = TwoStageEstimator::from_bytes(&file(&ts, two_stage_meta())).unwrap();
    let states = demo_states(1200);
    let mut y1 = Vec::new();
    for (t, s) in states.iter().enumerate() {
        let e = est.update(s);
        assert!(e.valid);
        assert_eq!(e.warm, t + 1 >= 41 + 380, "tick {t}");
        // Inputs are rounded to f32 as the engine (and torch) sees them.
        let x: Vec<f64> = features(&states, t)
            .iter()
            .map(|v| *v as f32 as f64)
            .collect();
        let r1 = reference(&ts, "stage1", Activation::Swish, &x);
        assert!(
            (e.stage1 - r1).abs() < 1e-5,
            "tick {t}: {} vs {r1}",
            e.stage1
        );
        y1.push(e.stage1 as f32 as f64);
        let xb: Vec<f64> = (0..20)
            .map(|k| y1[t.saturating_sub((19 - k) * 20)])
            .collect();
        let rb = reference(&ts, "bridge", Activation::Swish, &xb);
        assert!(
            (e.bridged - rb).abs() < 1e-5,
            "tick {t}: {} vs {rb}",
            e.bridged
        );
    }
}

#[test]
fn every_activation_and_odd_widths_match_reference() {
    for act in ["swish", "softsign", "tanh", "relu", "identity"] {
        for sizes in [
            vec![14, 1],
            vec![14, 3, 1],
            vec![14, 37, 9, 16, 1],
            vec![14, 64, 64, 1],
            // a one-wide hidden layer: a dot product followed by the activation
            vec![14, 1, 5, 1],
        ] {
            let ts = stage("stage1", &sizes, 7);
            let m = meta(&[
                ("format", "grf-mlp/1"),
                ("stage1.activation", act),
                ("stage1.features", S1_FEATURES),
            ]);
            let mut model = ModelFile::from_bytes(&file(&ts, m)).unwrap();
            let s1 = model.stage1.as_mut().unwrap();
            let a = Activation::parse(act).unwrap();
            for isa in Isa::ALL.into_iter().filter(|i| i.supported()) {
                assert!(s1.mlp.set_isa(isa));
                for seed in 0..20 {
                    let x = vals(14, 1000 + seed, 3.0);
                    let y = s1.mlp.forward(&x).unwrap() as f64;
                    let x64: Vec<f64> = x.iter().map(|v| *v as f64).collect();
                    let r = reference(&ts, "stage1", a, &x64);
                    assert!(
                        (y - r).abs() < 2e-5 * r.abs().max(1.0),
                        "{act} {sizes:?} {isa:?}: {y} vs {r}"
                    );
                }
            }
        }
    }
}

#[test]
fn normalisation_applied() {
    let mut ts = stage("stage1", &[14, 16, 1], 4);
    let mean = vals(14, 5, 2.0);
    let std: Vec<f32> = vals(14, 6, 1.0).iter().map(|v| 0.5 + v.abs()).collect();
    ts.push(t("stage1.norm.in_mean", &[14], mean.clone()));
    ts.push(t("stage1.norm.in_std", &[14], std.clone()));
    ts.push(t("stage1.norm.out_mean", &[1], vec![40.0]));
    ts.push(t("stage1.norm.out_std", &[1], vec![12.5]));
    let m = meta(&[
        ("format", "grf-mlp/1"),
        ("stage1.activation", "tanh"),
        ("stage1.features", S1_FEATURES),
    ]);
    let mut model = ModelFile::from_bytes(&file(&ts, m)).unwrap();
    let mlp = &mut model.stage1.as_mut().unwrap().mlp;
    let x = vals(14, 77, 3.0);
    let xn: Vec<f64> = x
        .iter()
        .zip(&mean)
        .zip(&std)
        .map(|((x, m), s)| ((x - m) / s) as f64)
        .collect();
    let r = reference(&ts, "stage1", Activation::Tanh, &xn) * 12.5 + 40.0;
    let y = mlp.forward(&x).unwrap() as f64;
    assert!((y - r).abs() < 1e-4, "{y} vs {r}");
    assert!(mlp.forward(&x[..13]).is_none());
}

#[test]
fn isa_paths_agree() {
    let mut a = TwoStageEstimator::from_bytes(&paper_file()).unwrap();
    let mut b = a.clone();
    assert!(b.set_isa(Isa::Portable));
    for s in demo_states(2000) {
        let (x, y) = (a.update(&s), b.update(&s));
        assert!(
            (x.stage1 - y.stage1).abs() < 1e-5 && (x.bridged - y.bridged).abs() < 1e-5,
            "{x:?} {y:?}"
        );
    }
}

#[test]
fn bad_input_is_flagged_and_recovers() {
    let mut est = TwoStageEstimator::from_bytes(&paper_file()).unwrap();
    let mut clean = est.clone();
    let states = demo_states(3000);
    // Bad samples before any finite one are skipped.
    let nan = JointState {
        q: [f64::NAN, 0.0],
        ..JointState::default()
    };
    let e = est.update(&nan);
    assert!(!e.valid && e.stage1.is_nan() && e.bridged.is_nan() && !e.warm);
    for s in &states[..1000] {
        est.update(s);
        clean.update(s);
    }
    assert!(est.update(&states[1000]).warm);
    clean.update(&states[1000]);
    // A burst of bad samples: invalid, then valid again immediately, warm after the windows refill.
    for k in 0..5 {
        let mut s = states[1001 + k];
        s.tau[k % 2] = if k % 2 == 0 { f64::INFINITY } else { f64::NAN };
        let e = est.update(&s);
        assert!(!e.valid && e.stage1.is_nan(), "{e:?}");
        clean.update(&states[1001 + k]);
    }
    let mut first_warm = None;
    for (i, s) in states[1006..].iter().enumerate() {
        let e = est.update(s);
        let c = clean.update(s);
        assert!(e.valid && e.stage1.is_finite() && e.bridged.is_finite());
        if e.warm && first_warm.is_none() {
            first_warm = Some(i);
        }
        // Stage 1 is exact again once the 40 ms window no longer holds held-over samples.
        if i >= 41 {
            assert!((e.stage1 - c.stage1).abs() < 1e-9, "tick {i}");
        }
        if i >= 41 + 380 {
            assert!((e.bridged - c.bridged).abs() < 1e-9, "tick {i}");
        }
    }
    assert_eq!(first_warm, Some(41 + 380 - 1));
    // Huge but finite inputs: output flagged invalid if it overflows; never panics.
    let huge = JointState {
        q: [1e38, -1e38],
        dq: [1e38, 1e38],
        tau: [1e38, 1e38],
    };
    let e = est.update(&huge);
    assert!(!e.valid || (e.stage1.is_finite() && e.bridged.is_finite()));
}

#[test]
fn batch_equals_online_and_reset() {
    let mut est = TwoStageEstimator::from_bytes(&paper_file()).unwrap();
    let states = demo_states(900);
    let batch = est.estimate_batch(&states);
    est.reset();
    for (s, b) in states.iter().zip(&batch) {
        assert_eq!(est.update(s), *b);
    }
    // After reset the first estimate equals the first batch estimate.
    est.reset();
    assert_eq!(est.update(&states[0]), batch[0]);
}

#[test]
fn rows_and_bridge_series() {
    let mut m = ModelFile::from_bytes(&paper_file()).unwrap();
    let states = demo_states(500);
    let mut est = TwoStageEstimator::from_model(m.clone()).unwrap();
    let online = est.estimate_batch(&states);
    let rows: Vec<f64> = (0..states.len())
        .flat_map(|t| features(&states, t))
        .collect();
    let s1 = m.stage1.as_mut().unwrap();
    let y = s1.eval_rows(&rows, 14).unwrap();
    for (a, b) in y.iter().zip(&online) {
        assert_eq!(*a, b.stage1);
    }
    assert!(s1.eval_rows(&rows, 13).is_err());
    assert!(s1.eval_rows(&rows[..20], 14).is_err());
    let mut bad = rows[..28].to_vec();
    bad[3] = f64::NAN;
    let yb = s1.eval_rows(&bad, 14).unwrap();
    assert!(yb[0].is_nan() && yb[1].is_finite());
    let series = m.bridge.as_mut().unwrap().series(&y);
    for (a, b) in series.iter().zip(&online) {
        assert_eq!(*a, b.bridged);
    }
}

#[test]
fn random_mlp_is_deterministic() {
    let mut a = Mlp::random(&[14, 32, 1], Activation::Swish, 3).unwrap();
    let mut b = Mlp::random(&[14, 32, 1], Activation::Swish, 3).unwrap();
    let x = vals(14, 1, 1.0);
    assert_eq!(a.forward(&x), b.forward(&x));
}
