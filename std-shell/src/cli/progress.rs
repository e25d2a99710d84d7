//! A one-line progress display for long runs on a terminal: frame, frames
//! per second, time left and what the last frame did. Drawn on stderr with
//! a carriage return, only when stderr is a terminal (never into a pipe, a
//! log file or JSON output).

use std::io::{IsTerminal, Write};
use std::time::Instant;

pub struct Progress {
    total: usize,
    started: Instant,
    done: usize,
    last_draw: Option<Instant>,
}

impl Progress {
    /// `None` unless stderr is a terminal.
    pub fn on_terminal(total: usize) -> Option<Progress> {
        std::io::stderr().is_terminal().then(|| Progress { total, started: Instant::now(), done: 0, last_draw: None })
    }

    /// One more frame done; `what` is e.g. the solver and front end.
    pub fn frame(&mut self, frame: usize, what: &str) {
        self.done += 1;
        let now = Instant::now();
        // At most ten redraws a second, and always the last frame.
        if self.last_draw.is_some_and(|t| now.duration_since(t).as_millis() < 100) && frame + 1 < self.total {
            return;
        }
        self.last_draw = Some(now);
        let secs = now.duration_since(self.started).as_secs_f64();
        let fps = self.done as f64 / secs.max(1e-9);
        let left = self.total.saturating_sub(frame + 1) as f64 / fps.max(1e-9);
        let eta = format!("{}:{:02}", (left / 60.0) as u64, (left % 60.0) as u64);
        let mut e = std::io::stderr();
        let _ = write!(e, "\r\x1b[2Kframe {}/{}  {fps:.2} fps  {eta} left  {what}", frame + 1, self.total);
        if frame + 1 >= self.total {
            let _ = writeln!(e);
        }
        let _ = e.flush();
    }
}
