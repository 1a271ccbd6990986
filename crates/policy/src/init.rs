//! libtorch draws initial weights (and `Tensor::randn`) from one process-wide
//! generator: two networks built at once on different threads interleave their
//! draws, so a seeded build would depend on what else the process was doing.
//! Every network is built through [`seeded`] or [`unseeded`], which hold the
//! generator alone while they run.

use std::sync::{Mutex, PoisonError};

static GENERATOR: Mutex<()> = Mutex::new(());

/// Runs `build` with libtorch's global generator seeded to `seed` and no other
/// build drawing from it meanwhile.
pub fn seeded<T>(seed: i64, build: impl FnOnce() -> T) -> T {
    let _alone = GENERATOR.lock().unwrap_or_else(PoisonError::into_inner);
    tch::manual_seed(seed);
    build()
}

/// Runs `build`, whose draws do not matter (weights are loaded or copied over
/// them), without taking draws from a [`seeded`] build running beside it.
pub fn unseeded<T>(build: impl FnOnce() -> T) -> T {
    let _alone = GENERATOR.lock().unwrap_or_else(PoisonError::into_inner);
    build()
}
