//! Progress display for long runs (`simulate`, `plot` of big logs, `demo`).
//!
//! On a terminal (stderr is a TTY) it is an indicatif bar. Otherwise (CI, a
//! pipe, a log file) it writes plain lines: one each time the position passes
//! another tenth of the total, and one at least every [`PLAIN_INTERVAL`] while
//! the position moves, so a slow step still shows life without flooding the log.
//! Output goes to stderr, never stdout, so it never mixes with data.

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// Longest time between two plain lines while the position moves.
pub const PLAIN_INTERVAL: Duration = Duration::from_secs(10);

enum Mode {
    Bar(ProgressBar),
    Plain {
        out: Box<dyn Write + Send>,
        /// The next tenth (1..=10) whose crossing prints a line.
        next_tenth: u64,
        last_line: Instant,
    },
    Hidden,
}

/// A progress display over `0..=total` steps of work.
pub struct Progress {
    mode: Mode,
    total: u64,
    label: String,
    pos: u64,
    finished: bool,
}

impl Progress {
    /// A bar on stderr if stderr is a terminal, plain lines on stderr otherwise.
    pub fn new(total: u64, label: &str) -> Self {
        if std::io::stderr().is_terminal() {
            let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
            let style = ProgressStyle::with_template(
                "{prefix} [{bar:40.cyan/blue}] {pos}/{len} {msg} (eta {eta})",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
            bar.set_style(style);
            bar.set_prefix(label.to_string());
            Self::with_mode(Mode::Bar(bar), total, label)
        } else {
            Self::plain(total, label, Box::new(std::io::stderr()), Instant::now())
        }
    }

    /// Plain lines to `out` (see the module docs); `now` starts the interval clock.
    pub fn plain(total: u64, label: &str, out: Box<dyn Write + Send>, now: Instant) -> Self {
        Self::with_mode(
            Mode::Plain {
                out,
                next_tenth: 1,
                last_line: now,
            },
            total,
            label,
        )
    }

    /// Shows nothing (for `--quiet` and tests).
    pub fn hidden(total: u64) -> Self {
        Self::with_mode(Mode::Hidden, total, "")
    }

    fn with_mode(mode: Mode, total: u64, label: &str) -> Self {
        Self {
            mode,
            total,
            label: label.to_string(),
            pos: 0,
            finished: false,
        }
    }

    /// The current position.
    pub fn position(&self) -> u64 {
        self.pos
    }

    /// Moves to `pos` (clamped to the total) with a short status `message`.
    pub fn set(&mut self, pos: u64, message: &str) {
        self.set_at(pos, message, Instant::now());
    }

    /// [`Progress::set`] with the current time passed in (plain mode uses it
    /// for [`PLAIN_INTERVAL`]).
    pub fn set_at(&mut self, pos: u64, message: &str, now: Instant) {
        let pos = pos.min(self.total);
        let moved = pos != self.pos;
        self.pos = pos;
        let (total, label) = (self.total, &self.label);
        match &mut self.mode {
            Mode::Bar(bar) => {
                bar.set_position(pos);
                bar.set_message(message.to_string());
            }
            Mode::Plain {
                out,
                next_tenth,
                last_line,
            } => {
                let tenth = tenths(pos, total);
                let due = moved && now.duration_since(*last_line) >= PLAIN_INTERVAL;
                if tenth >= *next_tenth || due {
                    let _ = writeln!(out, "{}", plain_line(label, pos, total, message));
                    let _ = out.flush();
                    *last_line = now;
                    if tenth >= *next_tenth {
                        *next_tenth = tenth + 1;
                    }
                }
            }
            Mode::Hidden => {}
        }
    }

    /// Ends the display with a final `message` (the bar stays on screen).
    pub fn finish(&mut self, message: &str) {
        if self.finished {
            return;
        }
        self.finished = true;
        let (pos, total, label) = (self.pos, self.total, &self.label);
        match &mut self.mode {
            Mode::Bar(bar) => bar.finish_with_message(message.to_string()),
            Mode::Plain { out, .. } => {
                let line = format!("{label}: done ({pos}/{total}) {message}");
                let _ = writeln!(out, "{}", line.trim_end());
                let _ = out.flush();
            }
            Mode::Hidden => {}
        }
    }
}

/// How many whole tenths of `total` `pos` has reached (10 when total is 0).
fn tenths(pos: u64, total: u64) -> u64 {
    if total == 0 {
        10
    } else {
        (u128::from(pos) * 10 / u128::from(total)) as u64
    }
}

fn plain_line(label: &str, pos: u64, total: u64, message: &str) -> String {
    let pct = if total == 0 {
        100
    } else {
        u128::from(pos) * 100 / u128::from(total)
    };
    format!("{label}: {pct:>3}% ({pos}/{total}) {message}")
        .trim_end()
        .to_string()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use std::sync::{Arc, Mutex};

    #[derive(Clone, Default)]
    struct Shared(Arc<Mutex<Vec<u8>>>);

    impl Write for Shared {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl Shared {
        fn lines(&self) -> Vec<String> {
            String::from_utf8(self.0.lock().unwrap().clone())
                .unwrap()
                .lines()
                .map(str::to_string)
                .collect()
        }
    }

    #[test]
    fn plain_mode_prints_each_tenth_once() {
        let out = Shared::default();
        let t0 = Instant::now();
        let mut p = Progress::plain(1000, "simulate", Box::new(out.clone()), t0);
        for k in 0..=1000 {
            p.set_at(k, "", t0);
        }
        p.finish("formed");
        let lines = out.lines();
        assert_eq!(lines.len(), 11, "{lines:?}");
        assert_eq!(lines[0], "simulate:  10% (100/1000)");
        assert_eq!(lines[9], "simulate: 100% (1000/1000)");
        assert_eq!(lines[10], "simulate: done (1000/1000) formed");
    }

    #[test]
    fn plain_mode_prints_after_the_interval_when_slow() {
        let out = Shared::default();
        let t0 = Instant::now();
        let mut p = Progress::plain(1000, "demo", Box::new(out.clone()), t0);
        p.set_at(1, "a", t0 + Duration::from_secs(1));
        assert!(out.lines().is_empty());
        p.set_at(2, "b", t0 + PLAIN_INTERVAL);
        assert_eq!(out.lines(), vec!["demo:   0% (2/1000) b"]);
        // Not moved: no line even after the interval.
        p.set_at(2, "b", t0 + 3 * PLAIN_INTERVAL);
        assert_eq!(out.lines().len(), 1);
        // A jump over several tenths prints one line.
        p.set_at(450, "c", t0 + 3 * PLAIN_INTERVAL);
        assert_eq!(out.lines().len(), 2);
        p.set_at(499, "d", t0 + 3 * PLAIN_INTERVAL);
        assert_eq!(out.lines().len(), 2);
        p.set_at(500, "e", t0 + 3 * PLAIN_INTERVAL);
        assert_eq!(out.lines()[2], "demo:  50% (500/1000) e");
    }

    #[test]
    fn position_is_clamped_and_finish_is_once() {
        let out = Shared::default();
        let t0 = Instant::now();
        let mut p = Progress::plain(10, "x", Box::new(out.clone()), t0);
        p.set_at(25, "", t0);
        assert_eq!(p.position(), 10);
        p.finish("ok");
        p.finish("ok");
        assert_eq!(out.lines(), vec!["x: 100% (10/10)", "x: done (10/10) ok"]);
        let mut h = Progress::hidden(5);
        h.set(3, "");
        h.finish("");
        assert_eq!(h.position(), 3);
    }
}
