//! Exports `mkl_serv_intel_cpu_true` (crates/cli/src/main.rs) from the `hsam`
//! executable's dynamic symbol table, so that MKL inside libtorch_cpu binds to
//! it. GNU ld and lld know `--export-dynamic-symbol` (binutils ≥ 2.35).
fn main() {
    let os = std::env::var("CARGO_CFG_TARGET_OS").unwrap_or_default();
    if os == "linux" {
        println!("cargo:rustc-link-arg-bins=-Wl,--export-dynamic-symbol=mkl_serv_intel_cpu_true");
    }
    println!("cargo:rerun-if-changed=build.rs");
}
