//! Which CPU kernels libtorch and MKL run, and so which floats a learned
//! policy computes. Each library picks its kernels from the CPU's instruction
//! sets: on an AVX-512 CPU ATen dispatches its AVX-512 element-wise,
//! softmax and attention kernels and MKL its AVX-512 GEMMs, on an AVX2-only
//! one their AVX2 ones, and the two round differently. A learned row of
//! Table I then moves by up to ≈ 1 point between hosts (BENCHMARKS.md).
//!
//! `portable` (the default) pins both to their AVX2 code paths through the
//! variables each library documents (`ATEN_CPU_CAPABILITY=avx2`, MKL's
//! conditional numerical reproducibility `MKL_CBWR=AVX2`), so every x86-64
//! CPU with AVX2 and FMA runs the same kernels. On an AVX2-only CPU that is
//! what both libraries choose anyway (measured: the same episodes byte for
//! byte), so the shipped results, made on such a host, stay as they are.
//! oneDNN is not pinned: fp32 never reaches it (measured: `ONEDNN_MAX_CPU_ISA`
//! changes no episode); only the opt-in `precision = "bf16"` does. glibc's
//! libm (the scalar `exp` inside libtorch's flash attention) picks its FMA
//! variant on every CPU that portable accepts.
//!
//! The resolved mode is written to `HSAM_NUMERICS`, so the `hsam` children of
//! `hsam campaign` run in their parent's mode.

use clap::ValueEnum;

/// How libtorch's and MKL's CPU kernels are chosen (`--numerics`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Numerics {
    /// Their AVX2 kernels on every x86-64 CPU with AVX2 and FMA: the same
    /// floats on each (the shipped results were made so).
    Portable,
    /// Each library's own choice for this CPU (its AVX-512 kernels where it
    /// has them): learned results differ between CPU models in their last digits.
    Native,
}

impl Numerics {
    pub fn name(self) -> &'static str {
        match self {
            Numerics::Portable => "portable",
            Numerics::Native => "native",
        }
    }
}

/// The variable that carries the mode (clap reads it for `--numerics`).
pub const MODE_VAR: &str = "HSAM_NUMERICS";

/// The variables that `portable` sets, and their values.
pub const PINS: [(&str, &str); 2] = [("ATEN_CPU_CAPABILITY", "avx2"), ("MKL_CBWR", "AVX2")];

/// What to do before libtorch starts.
#[derive(Debug, PartialEq, Eq)]
pub struct Plan {
    pub mode: Numerics,
    /// Environment variables to set.
    pub set: Vec<(&'static str, &'static str)>,
    /// A line for stderr: the default could not be honoured.
    pub warning: Option<String>,
}

/// The plan for `chosen` (`--numerics` or `HSAM_NUMERICS`; `None`: the
/// default), given the environment (`env`) and whether the CPU has AVX2 and
/// FMA. A pinned variable already set to another value is an error (it would
/// silently win over `portable` in one library and not the other).
pub fn plan(chosen: Option<Numerics>, env: impl Fn(&str) -> Option<String>, avx2_fma: bool) -> Result<Plan, String> {
    let native = |warning| Plan { mode: Numerics::Native, set: vec![(MODE_VAR, Numerics::Native.name())], warning };
    match chosen {
        Some(Numerics::Native) => return Ok(native(None)),
        Some(Numerics::Portable) if !avx2_fma => {
            return Err("--numerics portable needs an x86-64 CPU with AVX2 and FMA, and this one has not both: pass --numerics native (learned results then match other hosts' only up to float rounding)".into());
        }
        None if !avx2_fma => {
            return Ok(native(Some(
                "warning: this CPU has no AVX2 and FMA, so hsam runs with --numerics native: learned results match the shipped ones only up to float rounding".into(),
            )));
        }
        _ => {}
    }
    for (var, value) in PINS {
        if let Some(have) = env(var).filter(|have| have != value) {
            return Err(format!(
                "--numerics portable sets {var}={value}, but the environment has {var}={have}: unset {var}, or pass --numerics native to run with it"
            ));
        }
    }
    let mut set = PINS.to_vec();
    set.push((MODE_VAR, Numerics::Portable.name()));
    Ok(Plan { mode: Numerics::Portable, set, warning: None })
}

/// Whether this CPU has AVX2 and FMA.
fn avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Resolves `chosen` and sets the variables. Call first thing in `main`,
/// before any thread exists and before libtorch runs anything (ATen reads
/// its variable once, MKL at its first call).
pub fn apply(chosen: Option<Numerics>) -> Result<Numerics, String> {
    let plan = plan(chosen, |var| std::env::var(var).ok(), avx2_fma())?;
    if let Some(w) = &plan.warning {
        eprintln!("{w}");
    }
    for (var, value) in &plan.set {
        // SAFETY: called from main before any other thread is started, so no
        // thread can read the environment while it changes.
        unsafe { std::env::set_var(var, value) };
    }
    Ok(plan.mode)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env_of(pairs: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> {
        let owned: Vec<(String, String)> = pairs.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        move |var| owned.iter().find(|(k, _)| k == var).map(|(_, v)| v.clone())
    }

    #[test]
    fn portable_pins_both_libraries_and_carries_the_mode() {
        for chosen in [None, Some(Numerics::Portable)] {
            let p = plan(chosen, env_of(&[]), true).unwrap();
            assert_eq!(p.mode, Numerics::Portable);
            assert_eq!(p.set, vec![("ATEN_CPU_CAPABILITY", "avx2"), ("MKL_CBWR", "AVX2"), (MODE_VAR, "portable")]);
            assert_eq!(p.warning, None);
        }
        // A parent's pins, inherited by a campaign child, are no conflict.
        let p = plan(None, env_of(&[("ATEN_CPU_CAPABILITY", "avx2"), ("MKL_CBWR", "AVX2")]), true).unwrap();
        assert_eq!(p.mode, Numerics::Portable);
    }

    #[test]
    fn native_sets_nothing_but_the_mode() {
        let p = plan(Some(Numerics::Native), env_of(&[("ATEN_CPU_CAPABILITY", "default")]), true).unwrap();
        assert_eq!((p.mode, p.set, p.warning), (Numerics::Native, vec![(MODE_VAR, "native")], None));
    }

    #[test]
    fn a_conflicting_variable_is_named() {
        let e = plan(None, env_of(&[("MKL_CBWR", "COMPATIBLE")]), true).unwrap_err();
        assert!(e.contains("MKL_CBWR=AVX2") && e.contains("MKL_CBWR=COMPATIBLE") && e.contains("--numerics native"), "{e}");
        let e = plan(Some(Numerics::Portable), env_of(&[("ATEN_CPU_CAPABILITY", "avx512")]), true).unwrap_err();
        assert!(e.contains("ATEN_CPU_CAPABILITY=avx512"), "{e}");
    }

    #[test]
    fn without_avx2_the_default_warns_and_an_explicit_portable_fails() {
        let p = plan(None, env_of(&[]), false).unwrap();
        assert_eq!(p.mode, Numerics::Native);
        assert_eq!(p.set, vec![(MODE_VAR, "native")]);
        assert!(p.warning.is_some_and(|w| w.contains("AVX2")));
        let e = plan(Some(Numerics::Portable), env_of(&[]), false).unwrap_err();
        assert!(e.contains("AVX2 and FMA") && e.contains("--numerics native"), "{e}");
    }
}
