//! The C ABI (`src/capi.rs`): called from Rust through the exported symbols, and from the C test
//! program `c/capi_test.c` and the C++ example `c/ros2_control_read.cpp`, compiled with the
//! system `cc` / `c++` against `include/grf_infer.h` and the built `libgrf_infer.so`. Every path
//! must give the numbers of [`TwoStageEstimator`] bit for bit.

mod common;

use std::ffi::{CStr, CString, c_char};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use grf_infer::alloc_probe::{CountingAllocator, allocations_in};
use grf_infer::bench::demo_states;
use grf_infer::capi::{
    GRF_ERR_INPUT, GRF_ERR_NULL, GRF_OK, GRF_WARMING_UP, grf_estimator_close, grf_estimator_open,
    grf_estimator_reset, grf_estimator_update,
};
use grf_infer::{GrfEstimator, JointState, TwoStageEstimator};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// A fresh directory for this test's files, removed when dropped.
fn scratch(name: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("grf-capi-{name}-"))
        .tempdir()
        .unwrap()
}

/// The paper-shaped two-stage model written to `dir`.
fn model_in(dir: &Path) -> PathBuf {
    let path = dir.join("model.safetensors");
    std::fs::write(&path, common::paper_file()).unwrap();
    path
}

/// Joint states with a bad sample in the middle (exercises the error status).
fn states() -> Vec<JointState> {
    let mut s = demo_states(600);
    s[450].dq[1] = f64::NAN;
    s
}

fn c_path(p: &Path) -> CString {
    CString::new(p.to_str().unwrap()).unwrap()
}

/// What the C ABI should report for each state: `(status, grf)`.
fn expected(model: &Path, states: &[JointState]) -> Vec<(i32, f64)> {
    let mut est = TwoStageEstimator::from_file(model).unwrap();
    states
        .iter()
        .map(|s| {
            let e = est.update(s);
            match (e.valid, e.warm) {
                (false, _) => (GRF_ERR_INPUT, f64::NAN),
                (true, true) => (GRF_OK, e.best()),
                (true, false) => (GRF_WARMING_UP, e.best()),
            }
        })
        .collect()
}

fn same(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

#[test]
fn rust_calls_give_the_estimator_numbers_without_allocating() {
    let tmp = scratch("rust");
    let dir = tmp.path();
    let model = model_in(dir);
    let states = states();
    let want = expected(&model, &states);
    let mut err = [0 as c_char; 256];
    // SAFETY: a NUL-terminated path and a writable buffer of the stated length.
    let est = unsafe { grf_estimator_open(c_path(&model).as_ptr(), err.as_mut_ptr(), err.len()) };
    assert!(!est.is_null());
    let mut got = vec![(0, 0.0); states.len()];
    let (allocs, ()) = allocations_in(|| {
        for (g, s) in got.iter_mut().zip(&states) {
            let mut out = 0.0;
            // SAFETY: a live handle and a writable double.
            let rc = unsafe {
                grf_estimator_update(
                    est, s.q[0], s.q[1], s.dq[0], s.dq[1], s.tau[0], s.tau[1], &mut out,
                )
            };
            *g = (rc, out);
        }
    });
    assert_eq!(allocs, 0, "grf_estimator_update allocated");
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        assert!(g.0 == w.0 && same(g.1, w.1), "row {i}: {g:?} vs {w:?}");
    }
    assert!(got.iter().any(|g| g.0 == GRF_OK) && got[0].0 == GRF_WARMING_UP);
    // Reset starts over: the first estimate again.
    let s = &states[0];
    let mut out = 0.0;
    // SAFETY: as above.
    let rc = unsafe {
        grf_estimator_reset(est);
        grf_estimator_update(
            est, s.q[0], s.q[1], s.dq[0], s.dq[1], s.tau[0], s.tau[1], &mut out,
        )
    };
    assert_eq!((rc, out.to_bits()), (want[0].0, want[0].1.to_bits()));
    // SAFETY: NULL handle / NULL output are refused, not dereferenced; close frees the handle.
    unsafe {
        assert_eq!(
            grf_estimator_update(std::ptr::null_mut(), 0., 0., 0., 0., 0., 0., &mut out),
            GRF_ERR_NULL
        );
        assert!(out.is_nan());
        assert_eq!(
            grf_estimator_update(est, 0., 0., 0., 0., 0., 0., std::ptr::null_mut()),
            GRF_ERR_NULL
        );
        grf_estimator_close(est);
        grf_estimator_close(std::ptr::null_mut());
    }
}

#[test]
fn open_refuses_with_a_message_naming_the_fault() {
    let tmp = scratch("open");
    let dir = tmp.path();
    let bad = dir.join("bad.safetensors");
    std::fs::write(&bad, b"not a safetensors file").unwrap();
    for (path, needle) in [
        (dir.join("absent.safetensors"), "absent.safetensors"),
        (bad.clone(), "bad.safetensors"),
    ] {
        let mut err = [1 as c_char; 256];
        // SAFETY: as above.
        let est = unsafe { grf_estimator_open(c_path(&path).as_ptr(), err.as_mut_ptr(), 256) };
        assert!(est.is_null());
        // SAFETY: write_err NUL-terminates within the buffer.
        let msg = unsafe { CStr::from_ptr(err.as_ptr()) }.to_str().unwrap();
        assert!(msg.contains(needle), "{msg}");
    }
    // A short buffer gets a cut, NUL-terminated message; a NULL buffer is allowed.
    let mut short = [1 as c_char; 6];
    // SAFETY: as above.
    unsafe {
        let absent = c_path(&dir.join("absent.safetensors"));
        assert!(grf_estimator_open(absent.as_ptr(), short.as_mut_ptr(), 6).is_null());
        assert_eq!(CStr::from_ptr(short.as_ptr()).to_bytes().len(), 5);
        assert!(grf_estimator_open(absent.as_ptr(), std::ptr::null_mut(), 0).is_null());
        assert!(grf_estimator_open(std::ptr::null(), short.as_mut_ptr(), 6).is_null());
    }
}

/// `target/<profile>` of this test binary (`target/<profile>/deps/capi-<hash>`).
fn profile_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.parent().and_then(Path::parent).unwrap().to_path_buf()
}

/// The release `libgrf_infer.so` that `scripts/setup` builds (`target/release`). `cargo test`
/// builds the crate as an rlib only; building the shared library here in the test's own
/// profile would rewrite that profile's unhashed `libgrf_infer.rlib` under the test and doc-test
/// builds running beside it, so the release library is used (built once if missing; cargo is a
/// no-op when it is up to date).
fn shared_library() -> PathBuf {
    static BUILT: OnceLock<PathBuf> = OnceLock::new();
    BUILT
        .get_or_init(|| {
            let release = profile_dir()
                .parent()
                .expect("target directory")
                .join("release");
            let mut cmd = Command::new(std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into()));
            cmd.args(["build", "-q", "--release", "-p", "grf-infer", "--lib"]);
            let out = cmd.output().expect("run cargo build");
            assert!(
                out.status.success(),
                "cargo build --release -p grf-infer --lib failed:\n{}",
                String::from_utf8_lossy(&out.stderr)
            );
            let lib = release.join("libgrf_infer.so");
            assert!(lib.exists(), "{} missing after cargo build", lib.display());
            lib
        })
        .clone()
}

fn write_rows(dir: &Path, states: &[JointState]) -> PathBuf {
    let path = dir.join("rows.csv");
    let text: String = states
        .iter()
        .map(|s| {
            format!(
                "{:?},{:?},{:?},{:?},{:?},{:?}\n",
                s.q[0], s.q[1], s.dq[0], s.dq[1], s.tau[0], s.tau[1]
            )
        })
        .collect();
    std::fs::write(&path, text.replace("NaN", "nan")).unwrap();
    path
}

fn parse(line: &str) -> (i32, f64) {
    let mut it = line.split_whitespace();
    let rc = it.next().unwrap().parse().unwrap();
    let v = it.next().unwrap();
    let v = if v.eq_ignore_ascii_case("nan") || v.eq_ignore_ascii_case("-nan") {
        f64::NAN
    } else {
        v.parse().unwrap()
    };
    (rc, v)
}

/// Compile `source` with `compiler` against the header and the shared library; run it.
fn compile_and_run(compiler: &str, source: &str, dir: &Path, model: &Path, rows: &Path) -> String {
    let crate_dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let lib = shared_library();
    let exe = dir.join(source.replace('.', "_"));
    let out = Command::new(compiler)
        .arg("-Wall")
        .arg("-Werror")
        .arg("-I")
        .arg(crate_dir.join("include"))
        .arg(crate_dir.join("c").join(source))
        .arg(&lib)
        .arg("-lm")
        .arg("-o")
        .arg(&exe)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {compiler}: {e}"));
    assert!(
        out.status.success(),
        "{compiler} {source} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = Command::new(&exe).arg(model).arg(rows).output().unwrap();
    assert!(
        run.status.success(),
        "{source} failed:\n{}{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
    String::from_utf8(run.stdout).unwrap()
}

#[test]
fn c_program_and_cpp_example_give_the_estimator_numbers() {
    let tmp = scratch("c");
    let dir = tmp.path();
    let model = model_in(dir);
    let states = states();
    let rows = write_rows(dir, &states);
    let want = expected(&model, &states);

    let c = compile_and_run("cc", "capi_test.c", dir, &model, &rows);
    let mut lines = c.lines();
    let missing = lines.next().unwrap();
    assert!(missing.starts_with("missing: ") && missing.contains("grf-model.safetensors"));
    let body: Vec<&str> = lines.collect();
    assert_eq!(body.len(), states.len() + 1);
    for (i, (line, w)) in body.iter().zip(&want).enumerate() {
        let g = parse(line);
        assert!(g.0 == w.0 && same(g.1, w.1), "C row {i}: {g:?} vs {w:?}");
    }
    let again = parse(body[states.len()].trim_start_matches("reset: "));
    assert!(again.0 == want[0].0 && same(again.1, want[0].1));

    let cpp = compile_and_run("c++", "ros2_control_read.cpp", dir, &model, &rows);
    let cpp: Vec<&str> = cpp.lines().collect();
    assert_eq!(cpp.len(), states.len());
    for (i, (line, w)) in cpp.iter().zip(&want).enumerate() {
        let g = parse(line);
        assert!(
            g.0 == w.0 && same(g.1, w.1),
            "C++ read() {i}: {g:?} vs {w:?}"
        );
    }
}
