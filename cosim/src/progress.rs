//! A one-line progress display on stderr, shown only on a terminal.

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

pub struct Progress {
    enabled: bool,
    start: Instant,
    last: Instant,
    total_s: f64,
}

impl Progress {
    pub fn new(total_s: f64, quiet: bool) -> Progress {
        let now = Instant::now();
        Progress {
            enabled: !quiet && std::io::stderr().is_terminal(),
            start: now,
            last: now - Duration::from_secs(1),
            total_s,
        }
    }

    /// Report simulated time t (s) after `steps` steps; redraws at most 10 times a second.
    pub fn update(&mut self, t: f64, steps: u64) {
        if !self.enabled || self.last.elapsed() < Duration::from_millis(100) {
            return;
        }
        self.last = Instant::now();
        let wall = self.start.elapsed().as_secs_f64().max(1e-9);
        let frac = (t / self.total_s).clamp(0.0, 1.0);
        let width = 30;
        let filled = (frac * width as f64) as usize;
        let _ = write!(
            std::io::stderr(),
            "\r[{}{}] {:5.1}%  t = {:7.1} / {:.0} s  {:9.0} steps/s  RTF {:7.1} ",
            "#".repeat(filled),
            ".".repeat(width - filled),
            100.0 * frac,
            t,
            self.total_s,
            steps as f64 / wall,
            t / wall
        );
    }

    pub fn finish(&mut self) {
        if self.enabled {
            let _ = writeln!(std::io::stderr());
        }
    }
}
