//! A one-line progress report on stderr, redrawn at most a few times a second (no dependency, no
//! terminal control beyond `\r`), and silent when stderr is not a terminal unless asked.

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

pub(crate) struct Progress {
    enabled: bool,
    last: Instant,
    start: Instant,
}

impl Progress {
    pub(crate) fn new(enabled: bool) -> Self {
        let now = Instant::now();
        Progress { enabled: enabled && std::io::stderr().is_terminal(), last: now - Duration::from_secs(1), start: now }
    }

    /// Redraws the line if 0.25 s passed since the last redraw.
    pub(crate) fn update(&mut self, line: impl FnOnce(f64) -> String) {
        if !self.enabled || self.last.elapsed() < Duration::from_millis(250) {
            return;
        }
        self.last = Instant::now();
        let text = line(self.start.elapsed().as_secs_f64());
        let mut e = std::io::stderr();
        let _ = write!(e, "\r{text:<100}");
        let _ = e.flush();
    }

    /// Ends the line with a final message (always printed).
    pub(crate) fn finish(&mut self, text: &str) {
        let mut e = std::io::stderr();
        if self.enabled {
            let _ = write!(e, "\r{:<100}\r", "");
        }
        let _ = writeln!(e, "{text}");
        self.start = Instant::now();
    }

    pub(crate) fn restart(&mut self) {
        self.start = Instant::now();
    }
}
