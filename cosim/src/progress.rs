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

/// A progress bar over a number of items (a sweep's runs) with the rate and the time left,
/// on stderr, only on a terminal; safe to update from several threads.
pub struct Bar {
    enabled: bool,
    total: usize,
    start: Instant,
    last: std::sync::Mutex<Instant>,
}

impl Bar {
    pub fn new(total: usize, quiet: bool) -> Bar {
        let now = Instant::now();
        Bar {
            enabled: !quiet && std::io::stderr().is_terminal(),
            total,
            start: now,
            last: std::sync::Mutex::new(now - Duration::from_secs(1)),
        }
    }

    /// `done` items are finished; redraws at most 10 times a second, and at the last one.
    pub fn update(&self, done: usize) {
        if !self.enabled {
            return;
        }
        let Ok(mut last) = self.last.lock() else {
            return;
        };
        if last.elapsed() < Duration::from_millis(100) && done < self.total {
            return;
        }
        *last = Instant::now();
        let _ = write!(
            std::io::stderr(),
            "\r{}",
            bar_line(done, self.total, self.start.elapsed().as_secs_f64())
        );
    }

    pub fn finish(&self) {
        if self.enabled {
            let _ = writeln!(std::io::stderr());
        }
    }
}

/// `[######........] 512/1116 runs  37.2 runs/s  ETA 16 s`
pub fn bar_line(done: usize, total: usize, wall_s: f64) -> String {
    let width = 30;
    let frac = if total == 0 {
        1.0
    } else {
        done as f64 / total as f64
    };
    let filled = ((frac * width as f64) as usize).min(width);
    let rate = done as f64 / wall_s.max(1e-9);
    let eta = if done == 0 {
        "ETA ?".to_string()
    } else {
        format!("ETA {:.0} s", (total - done.min(total)) as f64 / rate)
    };
    format!(
        "[{}{}] {done}/{total} runs  {rate:.1} runs/s  {eta} ",
        "#".repeat(filled),
        ".".repeat(width - filled)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bar_shows_count_rate_and_time_left() {
        assert_eq!(
            bar_line(25, 100, 5.0),
            "[#######.......................] 25/100 runs  5.0 runs/s  ETA 15 s "
        );
        assert!(bar_line(0, 10, 0.0).contains("ETA ?"));
        assert!(bar_line(10, 10, 2.0).starts_with(&format!("[{}]", "#".repeat(30))));
    }
}
