//! `grf-infer`: benchmark and inspect grf-mlp/1 models.

use std::hint::black_box;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use grf_infer::bench::{Timing, bench_estimator, demo_states, time_per_call};
use grf_infer::{BridgeNet, Isa, ModelFile, Stage1Net, ThermalDrift, TwoStageEstimator};
use serde_json::json;

#[derive(Parser)]
#[command(
    name = "grf-infer",
    version,
    propagate_version = true,
    about = "Two-stage GRF estimator: benchmarks and model inspection"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Time stage 1, the bridge, the drift correction and the full update (median and p99 per
    /// call, ns).
    Bench {
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
        /// A grf-mlp/1 file for stage 1 (and the bridge if it holds one); default: random
        /// weights with the paper's architecture.
        #[arg(long)]
        model: Option<PathBuf>,
        /// A grf-mlp/1 file whose bridge replaces the model's (default: the model's bridge, or
        /// random weights with the paper's bridge architecture).
        #[arg(long)]
        bridge: Option<PathBuf>,
        /// Timed batches per figure.
        #[arg(long, default_value_t = 3000)]
        batches: usize,
        /// Calls per timed batch.
        #[arg(long, default_value_t = 20)]
        per_batch: usize,
        /// Instruction set: auto, avx512, avx2, portable.
        #[arg(long, default_value = "auto")]
        isa: String,
    },
    /// Print a model file's architecture, features and metadata as JSON.
    Info {
        /// The grf-mlp/1 file.
        model: PathBuf,
    },
}

/// Print `text` and a newline on standard output; a closed pipe (`grf-infer info M | head`)
/// ends the output quietly instead of failing.
fn print_out(text: impl std::fmt::Display) -> Result<()> {
    use std::io::Write;
    match writeln!(std::io::stdout().lock(), "{text}") {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => Ok(other?),
    }
}

fn timing_json(t: &Timing) -> serde_json::Value {
    json!({"median_ns": t.median_ns, "p99_ns": t.p99_ns, "min_ns": t.min_ns})
}

fn bench(
    json_out: bool,
    model: Option<PathBuf>,
    bridge: Option<PathBuf>,
    batches: usize,
    per_batch: usize,
    isa: &str,
) -> Result<()> {
    let (mut s1, mut b, source) = match &model {
        Some(p) => {
            let m = ModelFile::from_file(p)?;
            match (m.stage1, m.bridge) {
                (Some(s1), b) => (s1, b, p.display().to_string()),
                // A bridge file alone (`train-bridge` writes one): its bridge behind a stage 1
                // of the paper's shapes, as deployed, with random weights.
                (None, Some(b)) => (
                    Stage1Net::paper_random(1)?,
                    Some(b),
                    format!("random, paper shapes ({} holds no stage 1)", p.display()),
                ),
                (None, None) => {
                    anyhow::bail!("{}: holds neither stage 1 nor a bridge", p.display())
                }
            }
        }
        None => (Stage1Net::paper_random(1)?, None, "random".to_string()),
    };
    if let Some(p) = &bridge {
        b = Some(
            ModelFile::from_file(p)?
                .bridge
                .with_context(|| format!("{}: holds no bridge", p.display()))?,
        );
    }
    let bridge_source = match (&bridge, &b, &model) {
        (Some(p), _, _) => p.display().to_string(),
        (None, Some(_), Some(p)) => p.display().to_string(),
        (None, _, _) => "random".to_string(),
    };
    let mut b = match b {
        Some(b) => b,
        None => BridgeNet::paper_random(2)?,
    };
    let want = match isa {
        "auto" => Isa::detect(),
        "avx2" => Isa::Avx2Fma,
        "avx512" => Isa::Avx512,
        "portable" => Isa::Portable,
        other => anyhow::bail!("unknown --isa {other:?} (auto, avx512, avx2, portable)"),
    };
    anyhow::ensure!(
        s1.mlp.set_isa(want) && b.mlp.set_isa(want),
        "this CPU cannot run {}",
        want.name()
    );

    let states = demo_states(4096);
    // Stage-1 inputs from the demo states (authors' column order where it applies).
    let n1 = s1.mlp.in_dim();
    let rows1: Vec<Vec<f32>> = (0..64)
        .map(|k| {
            (0..n1)
                .map(|j| (states[k * 37].q[j % 2] + 0.01 * j as f64) as f32)
                .collect()
        })
        .collect();
    let t_s1 = time_per_call(
        |k| {
            let r = &rows1[k % rows1.len()];
            s1.mlp.input_mut().copy_from_slice(r);
            black_box(s1.run());
        },
        batches,
        per_batch,
    );
    let nb = b.mlp.in_dim();
    let rows2: Vec<Vec<f32>> = (0..64)
        .map(|k| (0..nb).map(|j| 40.0 + ((k * 7 + j) % 13) as f32).collect())
        .collect();
    let time_bridge = |b: &mut BridgeNet| {
        time_per_call(
            |k| {
                let r = &rows2[k % rows2.len()];
                b.mlp.input_mut().copy_from_slice(r);
                black_box(b.mlp.run());
            },
            batches,
            per_batch,
        )
    };
    let t_b = time_bridge(&mut b);
    // An ensemble bridge runs one member per SIMD lane; the chunked kernels' time for the
    // same network, measured in the same run, shows what the lanes give.
    let lane_members = b.mlp.lane_members();
    let t_bc = (lane_members > 0).then(|| {
        b.mlp.set_lane_kernel(false);
        let t = time_bridge(&mut b);
        b.mlp.set_lane_kernel(true);
        t
    });
    let s1_sizes = s1.mlp.sizes().to_vec();
    let b_sizes = b.mlp.sizes().to_vec();
    let (s1_macs, b_macs) = (s1.mlp.macs(), b.mlp.macs());
    // The drift correction alone (one state step and the correction per tick): the model's
    // own, or the default recipe's shape with representative values.
    let had_drift = b.drift.is_some();
    let drift = match b.drift {
        Some(d) => d,
        None => ThermalDrift::new(30.0, 42.0, -0.06, -1.0, 42.0, b.features.period_ms)?,
    };
    let mut theta = 0.0f64;
    let t_d = time_per_call(
        |k| {
            let x = black_box(40.0 + (k % 13) as f32);
            drift.step(&mut theta, x);
            black_box(drift.correction(theta, x));
        },
        batches,
        per_batch,
    );
    let mut only1 = TwoStageEstimator::from_parts(s1.clone(), None)?;
    let t_u1 = bench_estimator(&mut only1, &states, batches, per_batch);
    let mut b_other = b.clone();
    b_other.drift = if had_drift { None } else { Some(drift) };
    let mut est = TwoStageEstimator::from_parts(s1.clone(), Some(b))?;
    let t_u = bench_estimator(&mut est, &states, batches, per_batch);
    // The same update with the drift correction toggled, so its cost shows in one run.
    let mut est_other = TwoStageEstimator::from_parts(s1, Some(b_other))?;
    let t_uo = bench_estimator(&mut est_other, &states, batches, per_batch);
    let (t_u_drift, t_u_plain) = if had_drift { (t_u, t_uo) } else { (t_uo, t_u) };

    if json_out {
        let out = json!({
            "stage1_ns": t_s1.median_ns, "stage1_p99_ns": t_s1.p99_ns,
            "bridge_ns": t_b.median_ns, "bridge_p99_ns": t_b.p99_ns,
            "update_ns": t_u.median_ns, "update_p99_ns": t_u.p99_ns,
            "update_stage1_only_ns": t_u1.median_ns, "update_stage1_only_p99_ns": t_u1.p99_ns,
            "bridge_chunked_ns": t_bc.map(|t| t.median_ns),
            "drift_ns": t_d.median_ns, "model_has_drift": had_drift,
            "update_with_drift_ns": t_u_drift.median_ns,
            "update_without_drift_ns": t_u_plain.median_ns,
            "bridge_lane_members": lane_members,
            "detail": {"stage1": timing_json(&t_s1), "bridge": timing_json(&t_b),
                       "bridge_chunked": t_bc.as_ref().map(timing_json),
                       "update": timing_json(&t_u), "update_stage1_only": timing_json(&t_u1),
                       "drift": timing_json(&t_d),
                       "update_with_drift": timing_json(&t_u_drift),
                       "update_without_drift": timing_json(&t_u_plain)},
            "isa": want.name(), "model": source, "bridge_model": bridge_source,
            "stage1_sizes": s1_sizes, "bridge_sizes": b_sizes,
            "stage1_macs": s1_macs, "bridge_macs": b_macs,
            "batches": batches, "per_batch": per_batch,
            "method": "median and p99 over batches of the mean time per call",
        });
        print_out(out)?;
    } else {
        use std::fmt::Write;
        let mut text = String::new();
        writeln!(
            text,
            "grf-infer bench ({}; stage 1 {source}, bridge {bridge_source})",
            want.name()
        )?;
        writeln!(text, "  stage 1 {:?}: {} MACs", s1_sizes, s1_macs)?;
        writeln!(text, "  bridge  {:?}: {} MACs", b_sizes, b_macs)?;
        if lane_members > 0 {
            writeln!(
                text,
                "  bridge: an ensemble, {lane_members} members run one per SIMD lane"
            )?;
        }
        if !had_drift {
            writeln!(
                text,
                "  drift: the bridge has none; timed with the default recipe's shape"
            )?;
        }
        let chunked = t_bc.map(|t| ("bridge, chunked kernels", t));
        for (name, t) in [
            ("stage 1", t_s1),
            ("bridge", t_b),
            ("update (stage 1 only)", t_u1),
            ("update (both stages)", t_u),
            ("drift state + correction", t_d),
            ("update, with drift", t_u_drift),
            ("update, without drift", t_u_plain),
        ]
        .into_iter()
        .chain(chunked)
        {
            writeln!(
                text,
                "  {name:<24} median {:8.1} ns   p99 {:8.1} ns",
                t.median_ns, t.p99_ns
            )?;
        }
        print_out(text.trim_end())?;
    }
    Ok(())
}

fn info(path: PathBuf) -> Result<()> {
    let m = ModelFile::from_file(&path)?;
    let s1 = m.stage1.as_ref().map(|s| {
        json!({"sizes": s.mlp.sizes(), "activation": s.mlp.activation().name(),
               "columns": s.features.describe(), "max_lag_ticks": s.features.max_lag,
               "period_ms": s.features.period_ms,
               "prior": s.prior.map(|p| json!({"kind": "static_map", "l1": p.l1, "l2": p.l2,
                                               "foot_radius": p.foot_radius})),
               "output_min": s.output_min})
    });
    let b = m.bridge.as_ref().map(|b| {
        json!({"sizes": b.mlp.sizes(), "activation": b.mlp.activation().name(),
               "count": b.features.count, "step_ticks": b.features.step,
               "period_ms": b.features.period_ms, "lane_members": b.mlp.lane_members(),
               "drift": b.drift.map(|d| json!({"kind": "thermal", "tau_s": d.tau_s,
                                                "ref_n": d.ref_n, "gain": d.gain,
                                                "offset_n": d.offset_n, "centre_n": d.centre_n}))})
    });
    print_out(
        json!({"path": path.display().to_string(), "stage1": s1, "bridge": b, "metadata": m.metadata}),
    )
}

fn main() -> std::process::ExitCode {
    grf_infer::report::exit_code("grf-infer", run())
}

fn run() -> Result<()> {
    match Cli::parse().cmd {
        Cmd::Bench {
            json,
            model,
            bridge,
            batches,
            per_batch,
            isa,
        } => bench(json, model, bridge, batches, per_batch, &isa),
        Cmd::Info { model } => info(model),
    }
}
