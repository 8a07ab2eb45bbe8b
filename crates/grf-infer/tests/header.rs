//! `include/grf_infer.h` is what cbindgen generates from `src/capi.rs` today (a stale header
//! fails here). Regenerate with `GRF_BLESS_HEADER=1 cargo test -p grf-infer --test header`.

use std::path::Path;

#[test]
fn header_matches_cbindgen_output() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = cbindgen::Config::from_file(dir.join("cbindgen.toml")).expect("cbindgen.toml");
    let bindings = cbindgen::Builder::new()
        .with_config(config)
        .with_src(dir.join("src/capi.rs"))
        .generate()
        .expect("cbindgen parses src/capi.rs");
    let mut fresh = Vec::new();
    bindings.write(&mut fresh);
    let path = dir.join("include/grf_infer.h");
    if std::env::var_os("GRF_BLESS_HEADER").is_some() {
        std::fs::write(&path, &fresh).expect("write the header");
        return;
    }
    let checked_in = std::fs::read(&path).unwrap_or_default();
    assert!(
        checked_in == fresh,
        "{} is stale: regenerate it with GRF_BLESS_HEADER=1 cargo test -p grf-infer --test header",
        path.display()
    );
}
