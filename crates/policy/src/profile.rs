//! Wall-clock laps of named stages, for `hsam bench train --profile`. A
//! disabled `Laps` costs one branch per lap. libtorch's CPU ops return when
//! their work is done, so a lap measures the stage itself; on a GPU each
//! lap first waits for the device (which also slows the profiled run).
//!
//! [`flops`]: a count of the matrix products' floating-point operations
//! (dense layers, attention, the diffusion's incidence products), the
//! usual measure of a model's arithmetic; element-wise work is not counted.

use std::time::Instant;

use tch::Device;

#[derive(Debug, Default)]
pub struct Laps {
    last: Option<Instant>,
    enabled: bool,
    /// CUDA device to synchronise before each lap.
    cuda: Option<usize>,
    /// Seconds per stage, in first-seen order.
    pub totals: Vec<(&'static str, f64)>,
}

impl Laps {
    /// Laps that record, of work on `device`.
    pub fn enabled(device: Device) -> Self {
        let cuda = match device {
            Device::Cuda(i) => Some(i),
            _ => None,
        };
        Self { enabled: true, cuda, ..Self::default() }
    }

    /// Starts timing from now (the time before is not counted).
    pub fn start(&mut self) {
        if self.enabled {
            self.last = Some(Instant::now());
        }
    }

    /// Adds the time since the last lap (or `start`) to `stage`.
    pub fn lap(&mut self, stage: &'static str) {
        if !self.enabled {
            return;
        }
        if let Some(i) = self.cuda {
            tch::Cuda::synchronize(i as i64);
        }
        let now = Instant::now();
        let dt = self.last.map_or(0.0, |t| now.duration_since(t).as_secs_f64());
        self.last = Some(now);
        self.add(stage, dt);
    }

    /// Adds `dt` seconds to `stage`.
    pub fn add(&mut self, stage: &'static str, dt: f64) {
        match self.totals.iter_mut().find(|(s, _)| *s == stage) {
            Some((_, t)) => *t += dt,
            None => self.totals.push((stage, dt)),
        }
    }
}

/// Counting of matrix-product FLOPs on the calling thread, off unless
/// [`flops::enable`] is called there (`hsam bench train`; the trainer runs
/// its update on one thread, libtorch's own threads never call back): a
/// disabled count costs one thread-local read per product. A product whose
/// output takes part in autograd counts three times its forward FLOPs
/// (forward, and the two products of its backward: input and weight
/// gradients).
pub mod flops {
    use std::cell::Cell;

    use tch::Tensor;

    thread_local! {
        static ENABLED: Cell<bool> = const { Cell::new(false) };
        static COUNT: Cell<u64> = const { Cell::new(0) };
    }

    /// Starts counting on this thread.
    pub fn enable() {
        ENABLED.with(|e| e.set(true));
    }

    /// FLOPs counted so far on this thread (0 while disabled).
    pub fn total() -> u64 {
        COUNT.with(Cell::get)
    }

    fn add(forward: f64, out: &Tensor) {
        let times = if out.requires_grad() { 3.0 } else { 1.0 };
        COUNT.with(|c| c.set(c.get() + (forward * times) as u64));
    }

    /// A product `out = a · b` whose contraction has length `k`: 2·|out|·k.
    pub fn product(out: &Tensor, k: i64) {
        if ENABLED.with(Cell::get) {
            add(2.0 * out.numel() as f64 * k as f64, out);
        }
    }

    /// Attention of queries `q` `[.., Lq, dh]` over `keys` keys into `out`:
    /// the scores and the weighted sum, 2·|q|·keys each.
    pub fn attention(q: &Tensor, keys: i64, out: &Tensor) {
        if ENABLED.with(Cell::get) {
            add(4.0 * q.numel() as f64 * keys as f64, out);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn laps_add_up_per_stage_and_disabled_laps_record_nothing() {
        let mut off = Laps::default();
        off.start();
        off.lap("a");
        assert!(off.totals.is_empty());
        let mut on = Laps::enabled(Device::Cpu);
        on.start();
        std::thread::sleep(std::time::Duration::from_millis(2));
        on.lap("a");
        on.lap("b");
        on.lap("a");
        assert_eq!(on.totals.iter().map(|(s, _)| *s).collect::<Vec<_>>(), ["a", "b"]);
        assert!(on.totals[0].1 >= 0.002);
    }

    #[test]
    fn flops_count_products_and_triple_those_in_autograd() {
        use tch::{Kind, Tensor};
        let before = flops::total();
        let a = Tensor::ones([4, 3], (Kind::Float, tch::Device::Cpu));
        let w = Tensor::ones([3, 5], (Kind::Float, tch::Device::Cpu));
        flops::product(&a.matmul(&w), 3);
        assert_eq!(flops::total(), before, "disabled: nothing counted");
        flops::enable();
        let start = flops::total();
        flops::product(&a.matmul(&w), 3);
        assert_eq!(flops::total() - start, 2 * 4 * 5 * 3);
        let wg = w.set_requires_grad(true);
        let start = flops::total();
        flops::product(&a.matmul(&wg), 3);
        assert_eq!(flops::total() - start, 3 * 2 * 4 * 5 * 3);
    }
}
