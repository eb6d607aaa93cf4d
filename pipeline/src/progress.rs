//! A one-line progress report on stderr, redrawn at most a few times a second (no dependency, no
//! terminal control beyond `\r`), and silent when stderr is not a terminal unless asked: the whole run
//! (a bar, its share of all steps and the time left at this process's pace) and the current task.

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

pub(crate) struct Progress {
    enabled: bool,
    last: Instant,
    start: Instant,
    /// When this process began its share of the run, and the run's steps done before it (a resumed run).
    run_start: Instant,
    run_done_before: u64,
}

impl Progress {
    pub(crate) fn new(enabled: bool) -> Self {
        let now = Instant::now();
        Progress {
            enabled: enabled && std::io::stderr().is_terminal(),
            last: now - Duration::from_secs(1),
            start: now,
            run_start: now,
            run_done_before: 0,
        }
    }

    /// The run starts (or resumes) with `done` of its steps already taken.
    pub(crate) fn begin_run(&mut self, done: u64) {
        self.run_start = Instant::now();
        self.run_done_before = done;
    }

    /// Redraws the line if 0.25 s passed since the last redraw: the run's status after `run_done` of
    /// `run_total` steps, then the task's `line` (given the seconds since the task began).
    pub(crate) fn update(&mut self, run_done: u64, run_total: u64, line: impl FnOnce(f64) -> String) {
        if !self.enabled || self.last.elapsed() < Duration::from_millis(250) {
            return;
        }
        self.last = Instant::now();
        let text = format!("{} | {}", run_status(run_done, run_total, self.run_done_before, self.run_start.elapsed().as_secs_f64()), line(self.start.elapsed().as_secs_f64()));
        let mut e = std::io::stderr();
        let _ = write!(e, "\r{text:<120}");
        let _ = e.flush();
    }

    /// Ends the line with a final message (always printed).
    pub(crate) fn finish(&mut self, text: &str) {
        let mut e = std::io::stderr();
        if self.enabled {
            let _ = write!(e, "\r{:<120}\r", "");
        }
        let _ = writeln!(e, "{text}");
        self.start = Instant::now();
    }

    pub(crate) fn restart(&mut self) {
        self.start = Instant::now();
    }
}

/// `run [#####-----] 50%, ETA 1m05s`: the share of the run's steps done, and the time left if the rest goes
/// at the pace of the `done - done_before` steps this process took in `secs`.
pub(crate) fn run_status(done: u64, total: u64, done_before: u64, secs: f64) -> String {
    const WIDTH: usize = 16;
    let frac = if total == 0 { 1.0 } else { (done as f64 / total as f64).clamp(0.0, 1.0) };
    let filled = (frac * WIDTH as f64).round() as usize;
    let bar: String = "#".repeat(filled) + &"-".repeat(WIDTH - filled);
    let ours = done.saturating_sub(done_before);
    let eta = if ours == 0 || secs <= 0.0 { "-".to_string() } else { duration((total.saturating_sub(done)) as f64 * secs / ours as f64) };
    format!("run [{bar}] {:>3.0}%, ETA {eta}", 100.0 * frac)
}

/// Seconds as `1h05m` or `3m07s`.
pub(crate) fn duration(secs: f64) -> String {
    let s = secs.max(0.0).round() as u64;
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, s % 3600 / 60)
    } else {
        format!("{}m{:02}s", s / 60, s % 60)
    }
}

#[cfg(test)]
mod tests {
    use super::run_status;

    #[test]
    fn run_status_shows_share_and_time_left_at_this_process_pace() {
        // 300 of 1000 steps, 100 done before a resume, 200 in 20 s: 700 left at 10 steps/s.
        assert_eq!(run_status(300, 1000, 100, 20.0), "run [#####-----------]  30%, ETA 1m10s");
        assert_eq!(run_status(0, 1000, 0, 0.0), "run [----------------]   0%, ETA -");
        assert_eq!(run_status(1000, 1000, 0, 5.0), "run [################] 100%, ETA 0m00s");
        assert_eq!(run_status(10, 100_000, 0, 36.0), "run [----------------]   0%, ETA 99h59m");
    }
}
