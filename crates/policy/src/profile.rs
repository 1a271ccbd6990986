//! Wall-clock laps of named stages, for `hsam bench train --profile`. A
//! disabled `Laps` costs one branch per lap. libtorch's CPU ops return when
//! their work is done, so a lap measures the stage itself (on a GPU, laps
//! would need a device synchronisation and are not taken).

use std::time::Instant;

#[derive(Debug, Default)]
pub struct Laps {
    last: Option<Instant>,
    enabled: bool,
    /// Seconds per stage, in first-seen order.
    pub totals: Vec<(&'static str, f64)>,
}

impl Laps {
    /// Laps that record.
    pub fn enabled() -> Self {
        Self { enabled: true, ..Self::default() }
    }

    pub fn is_enabled(&self) -> bool {
        self.enabled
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
        let mut on = Laps::enabled();
        on.start();
        std::thread::sleep(std::time::Duration::from_millis(2));
        on.lap("a");
        on.lap("b");
        on.lap("a");
        assert_eq!(on.totals.iter().map(|(s, _)| *s).collect::<Vec<_>>(), ["a", "b"]);
        assert!(on.totals[0].1 >= 0.002);
    }
}
