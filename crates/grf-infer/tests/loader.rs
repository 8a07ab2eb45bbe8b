//! Bad files give typed errors that say what and where; good files load.

mod common;

use common::*;
use grf_infer::{LoadError, ModelFile, TwoStageEstimator};

fn err(bytes: &[u8]) -> (LoadError, String) {
    let e = ModelFile::from_bytes(bytes).unwrap_err();
    let s = e.to_string();
    (e, s)
}

fn paper_tensors() -> Vec<T> {
    let mut ts = stage("stage1", &[14, 32, 32, 32, 32, 32, 32, 32, 32, 1], 1);
    ts.extend(stage("bridge", &[20, 8, 8, 8, 8, 8, 8, 1], 100));
    ts
}

#[test]
fn loads_paper_architectures() {
    let m = ModelFile::from_bytes(&paper_file()).unwrap();
    let s1 = m.stage1.as_ref().unwrap();
    assert_eq!(s1.mlp.sizes(), &[14, 32, 32, 32, 32, 32, 32, 32, 32, 1]);
    assert_eq!(s1.mlp.macs(), 7648);
    assert_eq!(s1.features.max_lag, 40);
    let b = m.bridge.as_ref().unwrap();
    assert_eq!(b.mlp.macs(), 488);
    assert_eq!((b.features.count, b.features.step), (20, 20));
    let e = TwoStageEstimator::from_model(m).unwrap();
    assert_eq!(e.warmup_ticks(), 41 + 380);
}

#[test]
fn truncated_and_corrupt() {
    let good = paper_file();
    for cut in [0, 4, 8, 20, good.len() / 2, good.len() - 1] {
        let (e, s) = err(&good[..cut]);
        assert!(matches!(e, LoadError::Container(_)), "cut {cut}: {s}");
    }
    let mut bad = good.clone();
    bad[10] = b'}';
    assert!(matches!(err(&bad).0, LoadError::Container(_)));
    let mut huge = good.clone();
    huge[..8].copy_from_slice(&u64::MAX.to_le_bytes());
    assert!(matches!(err(&huge).0, LoadError::Container(_)));
}

#[test]
fn format_key() {
    let mut m = two_stage_meta();
    m.remove("format");
    assert!(matches!(
        err(&file(&paper_tensors(), m)).0,
        LoadError::Format(_)
    ));
    let mut m = two_stage_meta();
    m.insert("format".into(), "grf-mlp/9".into());
    let (e, s) = err(&file(&paper_tensors(), m));
    assert!(
        matches!(e, LoadError::Format(_)) && s.contains("grf-mlp/9"),
        "{s}"
    );
}

#[test]
fn shape_mismatch_names_tensor() {
    let mut ts = paper_tensors();
    ts[4] = t("stage1.layers.2.weight", &[32, 31], vals(32 * 31, 5, 0.1));
    let (e, s) = err(&file(&ts, two_stage_meta()));
    assert!(matches!(e, LoadError::Shape { .. }), "{s}");
    assert!(
        s.contains("stage1.layers.2.weight") && s.contains("32"),
        "{s}"
    );

    let mut ts = paper_tensors();
    ts[5] = t("stage1.layers.2.bias", &[31], vals(31, 5, 0.1));
    let (_, s) = err(&file(&ts, two_stage_meta()));
    assert!(s.contains("stage1.layers.2.bias"), "{s}");

    // Last layer with two outputs.
    let ts = stage("stage1", &[14, 8, 2], 3);
    let (_, s) = err(&file(&ts, two_stage_meta()));
    assert!(
        s.contains("stage1.layers.1.weight") && s.contains("one output"),
        "{s}"
    );

    // 3-D weight.
    let mut ts = stage("stage1", &[14, 8, 1], 3);
    ts[0] = t("stage1.layers.0.weight", &[8, 14, 1], vals(112, 1, 0.1));
    let (_, s) = err(&file(&ts, two_stage_meta()));
    assert!(s.contains("2-D"), "{s}");
}

#[test]
fn non_finite_weights() {
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let mut ts = paper_tensors();
        ts[6].data[17] = bad;
        let (e, s) = err(&file(&ts, two_stage_meta()));
        assert!(matches!(e, LoadError::NonFinite { index: 17, .. }), "{s}");
        assert!(s.contains("stage1.layers.3.weight"), "{s}");
    }
}

#[test]
fn unknown_activation() {
    let mut m = two_stage_meta();
    m.insert("bridge.activation".into(), "gelu".into());
    let (e, s) = err(&file(&paper_tensors(), m));
    assert!(matches!(e, LoadError::UnknownActivation { .. }), "{s}");
    assert!(s.contains("bridge.activation") && s.contains("gelu"), "{s}");
    let mut m = two_stage_meta();
    m.remove("stage1.activation");
    let (_, s) = err(&file(&paper_tensors(), m));
    assert!(
        s.contains("stage1.activation") && s.contains("missing"),
        "{s}"
    );
}

#[test]
fn missing_layers_and_tensors() {
    let ts: Vec<T> = paper_tensors()
        .into_iter()
        .filter(|t| !t.name.starts_with("stage1.layers.4."))
        .collect();
    let (e, s) = err(&file(&ts, two_stage_meta()));
    assert!(matches!(e, LoadError::MissingLayer { index: 4, .. }), "{s}");
    let ts: Vec<T> = paper_tensors()
        .into_iter()
        .filter(|t| t.name != "bridge.layers.1.bias")
        .collect();
    let (e, s) = err(&file(&ts, two_stage_meta()));
    assert!(
        matches!(e, LoadError::MissingTensor(_)) && s.contains("bridge.layers.1.bias"),
        "{s}"
    );
    let mut ts = paper_tensors();
    ts.push(t("stage1.dropout.p", &[1], vec![0.5]));
    let (e, s) = err(&file(&ts, two_stage_meta()));
    assert!(
        matches!(e, LoadError::UnexpectedTensor(_)) && s.contains("stage1.dropout.p"),
        "{s}"
    );
    // No stage at all.
    let (e, _) = err(&file(&[t("other", &[1], vec![1.0])], two_stage_meta()));
    assert!(matches!(e, LoadError::UnexpectedTensor(_)));
    let (e, _) = err(&file(&[], two_stage_meta()));
    assert!(matches!(e, LoadError::MissingStage(_)));
    // Bridge-only file loads as a model but not as a two-stage estimator.
    let ts = stage("bridge", &[20, 8, 1], 9);
    let bytes = file(&ts, two_stage_meta());
    assert!(ModelFile::from_bytes(&bytes).unwrap().bridge.is_some());
    assert!(matches!(
        TwoStageEstimator::from_bytes(&bytes).unwrap_err(),
        LoadError::MissingStage(_)
    ));
}

#[test]
fn wrong_dtype() {
    let mut ts = paper_tensors();
    let bytes: Vec<Vec<u8>> = ts
        .iter()
        .map(|t| t.data.iter().flat_map(|v| v.to_le_bytes()).collect())
        .collect();
    let f64_bias: Vec<u8> = ts[1]
        .data
        .iter()
        .flat_map(|v| (*v as f64).to_le_bytes())
        .collect();
    let mut views = Vec::new();
    for (i, (t, b)) in ts.iter().zip(&bytes).enumerate() {
        let v = if i == 1 {
            safetensors::tensor::TensorView::new(
                safetensors::Dtype::F64,
                t.shape.clone(),
                &f64_bias,
            )
            .unwrap()
        } else {
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, t.shape.clone(), b)
                .unwrap()
        };
        views.push((t.name.clone(), v));
    }
    let bytes = safetensors::serialize(views, Some(two_stage_meta())).unwrap();
    let (e, s) = err(&bytes);
    assert!(
        matches!(e, LoadError::Dtype { .. }) && s.contains("stage1.layers.0.bias"),
        "{s}"
    );
    ts.clear();
}

#[test]
fn normalisation() {
    let mut ts = paper_tensors();
    ts.push(t("stage1.norm.in_mean", &[14], vals(14, 3, 1.0)));
    let (e, s) = err(&file(&ts, two_stage_meta()));
    assert!(
        matches!(e, LoadError::MissingTensor(_)) && s.contains("stage1.norm.in_std"),
        "{s}"
    );
    let mut std = vec![1.0f32; 14];
    std[3] = 0.0;
    ts.push(t("stage1.norm.in_std", &[14], std));
    let (e, s) = err(&file(&ts, two_stage_meta()));
    assert!(matches!(e, LoadError::BadStd { index: 3, .. }), "{s}");
    let mut ts = paper_tensors();
    ts.push(t("bridge.norm.out_mean", &[2], vec![1.0, 2.0]));
    ts.push(t("bridge.norm.out_std", &[2], vec![1.0, 2.0]));
    let (e, s) = err(&file(&ts, two_stage_meta()));
    assert!(
        matches!(e, LoadError::Shape { .. }) && s.contains("bridge.norm.out_"),
        "{s}"
    );
}

#[test]
fn feature_specs_that_cannot_be_served() {
    let cases = [
        (
            "stage1.features",
            r#"{"signals": ["q1","q3"], "lags_ms": [0], "torques": []}"#,
            "q3",
        ),
        (
            "stage1.features",
            r#"{"signals": ["q1"], "lags_ms": [0, 3], "period_ms": 2}"#,
            "multiple",
        ),
        (
            "stage1.features",
            r#"{"signals": ["q1","q2","dq1","dq2"], "lags_ms": [0,20], "torques": ["tau1","tau2"]}"#,
            "10 input columns",
        ),
        (
            "stage1.features",
            r#"{"signals": ["q1"], "lags_ms": [99999999999], "torques": []}"#,
            "capacity",
        ),
        (
            "stage1.features",
            r#"{"signals": ["q1"], "lags": [0]}"#,
            "bad JSON",
        ),
        ("stage1.features", "not json", "bad JSON"),
        (
            "bridge.features",
            r#"{"count": 10, "interval_ms": 20}"#,
            "count 10",
        ),
        (
            "bridge.features",
            r#"{"count": 20, "interval_ms": 0}"#,
            "interval_ms",
        ),
        (
            "bridge.features",
            r#"{"count": 20, "interval_ms": 20, "period_ms": 3}"#,
            "multiple",
        ),
        (
            "bridge.features",
            r#"{"count": 20, "interval_ms": -5}"#,
            "bad JSON",
        ),
    ];
    for (key, value, needle) in cases {
        let mut m = two_stage_meta();
        m.insert(key.into(), value.into());
        let (e, s) = err(&file(&paper_tensors(), m));
        assert!(
            matches!(e, LoadError::Features { .. }),
            "{key}={value}: {s}"
        );
        assert!(s.contains(key) && s.contains(needle), "{key}={value}: {s}");
    }
    let mut m = two_stage_meta();
    m.remove("bridge.features");
    let (e, s) = err(&file(&paper_tensors(), m));
    assert!(
        matches!(e, LoadError::Metadata { .. }) && s.contains("bridge.features"),
        "{s}"
    );
}

#[test]
fn from_file_names_the_file() {
    let e = TwoStageEstimator::from_file("/nonexistent/m.safetensors").unwrap_err();
    assert!(e.to_string().contains("/nonexistent/m.safetensors"));
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let p = dir.join("bad.safetensors");
    std::fs::write(&p, b"garbage").unwrap();
    let s = TwoStageEstimator::from_file(&p).unwrap_err().to_string();
    assert!(
        s.contains("bad.safetensors") && s.contains("safetensors"),
        "{s}"
    );
}

#[test]
fn static_map_prior_is_added_to_stage1() {
    use grf_infer::{GrfEstimator, JointState};
    let prior = r#"{"kind": "static_map", "l1": 0.23, "l2": 0.23, "foot_radius": 0.015}"#;
    let ts = stage("stage1", &[14, 32, 32, 32, 32, 32, 32, 32, 32, 1], 1);
    let plain = meta(&[
        ("format", "grf-mlp/1"),
        ("stage1.activation", "swish"),
        ("stage1.features", S1_FEATURES),
    ]);
    let mut with = plain.clone();
    with.insert("stage1.prior".into(), prior.into());
    let m = ModelFile::from_bytes(&file(&ts, with)).unwrap();
    let p = m.stage1.as_ref().unwrap().prior.unwrap();
    let mut a = TwoStageEstimator::from_model(m).unwrap();
    let mut b = TwoStageEstimator::from_bytes(&file(&ts, plain.clone())).unwrap();
    let s = JointState {
        q: [1.0568, -2.1429],
        dq: [0.01, -0.02],
        tau: [-0.675, 3.394],
    };
    let (ya, yb) = (a.update(&s).stage1, b.update(&s).stage1);
    let fz = p.fz(
        [s.q[0] as f32 as f64, s.q[1] as f32 as f64],
        [s.tau[0] as f32 as f64, s.tau[1] as f32 as f64],
    );
    assert!((ya - (yb + fz)).abs() < 1e-4, "{ya} vs {yb} + {fz}");
    assert!(fz > 18.0, "the rest pose carries most of the weight: {fz}");

    // Rows evaluated offline go through the same sum.
    let mut row = vec![0.0f64; 14];
    (row[0], row[3], row[12], row[13]) = (s.q[0], s.q[1], s.tau[0], s.tau[1]);
    let ra = a.stage1_mut().eval_rows(&row, 14).unwrap()[0];
    let rb = b.stage1_mut().eval_rows(&row, 14).unwrap()[0];
    assert!((ra - (rb + fz)).abs() < 1e-4, "{ra} vs {rb} + {fz}");

    // A prior the runtime cannot serve is refused with its key named.
    let mut bad = plain;
    bad.insert("stage1.prior".into(), r#"{"kind": "rigid_body"}"#.into());
    let (e, s) = err(&file(&ts, bad));
    assert!(
        matches!(e, LoadError::Features { .. }) && s.contains("stage1.prior"),
        "{s}"
    );
}

#[test]
fn output_min_floors_stage1_and_keeps_bad_estimates_invalid() {
    use grf_infer::{GrfEstimator, JointState};
    let ts = stage("stage1", &[14, 32, 32, 32, 32, 32, 32, 32, 32, 1], 1);
    let plain = meta(&[
        ("format", "grf-mlp/1"),
        ("stage1.activation", "swish"),
        ("stage1.features", S1_FEATURES),
    ]);
    let mut free = TwoStageEstimator::from_bytes(&file(&ts, plain.clone())).unwrap();
    let s = JointState {
        q: [1.0568, -2.1429],
        dq: [0.01, -0.02],
        tau: [-0.675, 3.394],
    };
    let y = free.update(&s).stage1;
    // A floor above the free estimate lifts it to the floor; one below leaves it alone.
    for (floor, want) in [(y + 5.0, y + 5.0), (y - 5.0, y)] {
        let mut m = plain.clone();
        m.insert("stage1.output_min".into(), format!("{floor}"));
        let mut e = TwoStageEstimator::from_bytes(&file(&ts, m)).unwrap();
        let got = e.update(&s).stage1;
        assert!((got - want).abs() < 1e-4, "floor {floor}: {got} vs {want}");
    }
    // A non-finite input still gives an invalid estimate, not the floor.
    let mut m = plain.clone();
    m.insert("stage1.output_min".into(), "0".into());
    let mut e = TwoStageEstimator::from_bytes(&file(&ts, m)).unwrap();
    let bad = JointState {
        q: [f64::NAN, -2.1429],
        ..s
    };
    let est = e.update(&bad);
    assert!(!est.valid && est.stage1.is_nan());
    assert_force_key_refused(&ts, &plain, "stage1.output_min", &["zero", "inf", "NaN"]);
}

/// A force-valued key whose text is not a finite number is refused with the key named.
fn assert_force_key_refused(
    ts: &[T],
    base: &std::collections::HashMap<String, String>,
    key: &str,
    texts: &[&str],
) {
    for text in texts {
        let mut m = base.clone();
        m.insert(key.into(), (*text).into());
        let (e, s) = err(&file(ts, m));
        assert!(
            matches!(e, LoadError::Metadata { .. }) && s.contains(key),
            "{key} = {text}: {s}"
        );
    }
}

#[test]
fn stance_min_gates_the_bridge_to_windows_in_stance() {
    let bridge = |stance_min: Option<&str>| {
        let mut m = two_stage_meta();
        if let Some(v) = stance_min {
            m.insert("bridge.stance_min".into(), v.into());
        }
        ModelFile::from_bytes(&file(&paper_tensors(), m))
            .unwrap()
            .bridge
            .unwrap()
    };
    let (mut free, mut gated) = (bridge(None), bridge(Some("5")));
    assert_eq!(gated.stance_min, Some(5.0));
    // Stance at 30 N, 100 ms of flight (stage 1 floored at 0), stance again at 35 N.
    let y: Vec<f64> = (0..2000)
        .map(|i| match i {
            0..=799 => 30.0,
            800..=899 => 0.0,
            _ => 35.0,
        })
        .collect();
    let (a, b) = (free.series(&y), gated.series(&y));
    // The paper window spans 380 ticks: it holds a flight sample from tick 800 to 899 + 380.
    for i in 0..y.len() {
        if (800..=1279).contains(&i) {
            assert_eq!(b[i], y[i], "tick {i}: stage 1 passed through");
        } else {
            assert!((a[i] - b[i]).abs() < 1e-9, "tick {i}: {} vs {}", a[i], b[i]);
        }
    }
    assert!(
        a[850].abs() > 1e-3,
        "the free bridge does not answer 0 in flight"
    );
    // The online estimator follows the same rule.
    let mut m = two_stage_meta();
    m.insert("bridge.stance_min".into(), "1e9".into());
    let mut e = TwoStageEstimator::from_bytes(&file(&paper_tensors(), m)).unwrap();
    use grf_infer::{GrfEstimator, JointState};
    let est = e.update(&JointState {
        q: [1.0568, -2.1429],
        dq: [0.0, 0.0],
        tau: [-0.675, 3.394],
    });
    assert!(est.valid && est.bridged == est.stage1, "{est:?}");
    assert_force_key_refused(
        &paper_tensors(),
        &two_stage_meta(),
        "bridge.stance_min",
        &["five", "-inf"],
    );
}

#[test]
fn drift_correction_runs_from_a_cold_start_and_older_files_load() {
    const SPEC: &str = r#"{"kind":"thermal","driver":"stage1_squared","tau_s":2.0,"ref_n":30.0,"gain":-0.05,"offset_n":-1.5,"centre_n":30.0}"#;
    let bridge = |drift: Option<&str>| {
        let mut m = two_stage_meta();
        if let Some(v) = drift {
            m.insert("bridge.drift".into(), v.into());
        }
        ModelFile::from_bytes(&file(&paper_tensors(), m))
            .unwrap()
            .bridge
            .unwrap()
    };
    // A file without the key (every file written before it) loads with no drift.
    let (mut plain, mut drifting) = (bridge(None), bridge(Some(SPEC)));
    assert!(plain.drift.is_none());
    let d = drifting.drift.expect("bridge.drift parsed");
    assert_eq!((d.tau_s, d.ref_n, d.gain), (2.0, 30.0, -0.05));
    let y: Vec<f64> = (0..6000)
        .map(|i| 30.0 + 5.0 * (i as f64 * 0.01).sin())
        .collect();
    let (a, b) = (plain.series(&y), drifting.series(&y));
    // The state starts cold: the first tick's correction is one step of the recursion.
    let mut theta = 0.0;
    for (i, (&yi, (&ai, &bi))) in y.iter().zip(a.iter().zip(&b)).enumerate() {
        d.step(&mut theta, yi as f32);
        let want = ai + d.correction(theta, yi as f32);
        assert!((bi - want).abs() < 1e-9, "tick {i}: {bi} vs {want}");
    }
    // After three time constants the state is near the mean heating (~1): a visible shift.
    assert!(
        (b[5999] - a[5999]).abs() > 0.5,
        "{} vs {}",
        b[5999],
        a[5999]
    );
    // The online estimator carries the same state and resets it.
    let mut m = two_stage_meta();
    m.insert("bridge.drift".into(), SPEC.into());
    let mut e = TwoStageEstimator::from_bytes(&file(&paper_tensors(), m)).unwrap();
    use grf_infer::{GrfEstimator, JointState};
    let s = JointState {
        q: [1.0568, -2.1429],
        dq: [0.0, 0.0],
        tau: [-0.675, 3.394],
    };
    let mut want = 0.0;
    for _ in 0..100 {
        let est = e.update(&s);
        d.step(&mut want, est.stage1 as f32);
    }
    assert_eq!(e.drift_state(), want);
    e.reset();
    assert_eq!(e.drift_state(), 0.0);
    for bad in [
        r#"{"kind":"thermal","tau_s":0,"ref_n":30,"gain":0,"offset_n":0,"centre_n":0}"#,
        r#"{"kind":"linear","tau_s":1,"ref_n":30,"gain":0,"offset_n":0,"centre_n":0}"#,
        "[1, 2]",
    ] {
        let mut m = two_stage_meta();
        m.insert("bridge.drift".into(), bad.into());
        let (e, s) = err(&file(&paper_tensors(), m));
        assert!(
            matches!(e, LoadError::Metadata { .. }) && s.contains("bridge.drift"),
            "{bad}: {s}"
        );
    }
}
