//! Progress bars for the offline commands (`matrix`, `sweep`, `study`, `tune`, `report`).
//!
//! A bar is drawn on stderr only when stderr is a terminal and the command is not in a
//! machine-readable mode (`--json`): scripts, CI logs and pipes see nothing from here.

use std::io::IsTerminal;
use std::time::Duration;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// A progress bar that may be hidden; every method is a no-op when it is.
#[derive(Debug)]
pub struct Progress {
    bar: Option<ProgressBar>,
}

impl Progress {
    /// A bar for `total` units of work labelled `what`; hidden when `quiet` (e.g. `--json`)
    /// or when stderr is not a terminal.
    pub fn new(total: u64, what: &str, quiet: bool) -> Self {
        if quiet || !std::io::stderr().is_terminal() {
            return Self::hidden();
        }
        let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
        let style = ProgressStyle::with_template(
            "{prefix} [{elapsed_precise}] {wide_bar} {pos}/{len} ({per_sec}, eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar());
        bar.set_style(style);
        bar.set_prefix(what.to_string());
        bar.enable_steady_tick(Duration::from_millis(200));
        Self { bar: Some(bar) }
    }

    /// A bar that never draws.
    pub fn hidden() -> Self {
        Self { bar: None }
    }

    /// Whether anything is drawn.
    pub fn is_visible(&self) -> bool {
        self.bar.is_some()
    }

    /// Adds `n` units to the total, from whoever learns of the work: the engine that builds
    /// the cases or the figures, not the command that shows the bar.
    pub fn add_total(&self, n: u64) {
        if let Some(bar) = &self.bar {
            bar.inc_length(n);
        }
    }

    /// Advances by `n` units; safe to call from several threads (`&self`).
    pub fn inc(&self, n: u64) {
        if let Some(bar) = &self.bar {
            bar.inc(n);
        }
    }

    /// Removes the bar from the terminal so the command's own output follows cleanly.
    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.finish();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_quiet_bar_is_hidden_even_on_a_terminal() {
        let p = Progress::new(10, "cases", true);
        assert!(!p.is_visible());
        p.inc(3);
        p.finish();
    }
}
