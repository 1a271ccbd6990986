//! Wall-clock laps of named stages, for `hsam bench train --profile`. A
//! disabled `Laps` costs one branch per lap. libtorch's CPU ops return when
//! their work is done, so a lap measures the stage itself; on a GPU each
//! lap first waits for the device (which also slows the profiled run).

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
}
