//! The progress a run shows: a live bar on a terminal, a line every tenth of the run otherwise.
use super::*;

/// Progress: an indicatif bar on a terminal (env steps, agent steps/s, last evaluation, ETA), else
/// a plain line at each evaluation and every 10%.
pub(super) struct Progress {
    pub(super) bar: Option<indicatif::ProgressBar>,
    pub(super) plain: bool,
    pub(super) total: u64,
    pub(super) next_line: std::cell::Cell<u64>,
    pub(super) t0: Instant,
    pub(super) start: u64,
    pub(super) repeat: u64,
    pub(super) last_eval: std::cell::Cell<Option<f64>>,
}

impl Progress {
    pub(super) fn new(on: bool, total: u64, at: u64, repeat: usize) -> Self {
        use std::io::IsTerminal;
        let tty = std::io::stderr().is_terminal();
        let bar = (on && tty).then(|| {
            let b = indicatif::ProgressBar::new(total);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:30} {pos}/{len} env steps  {msg}  eta {eta}",
                )
                .expect("template"),
            );
            b.set_position(at);
            b
        });
        Self {
            bar,
            plain: on && !tty,
            total,
            next_line: std::cell::Cell::new(at + total / 10),
            t0: Instant::now(),
            start: at,
            repeat: repeat as u64,
            last_eval: std::cell::Cell::new(None),
        }
    }
    /// Agent steps per second since the start (or the resume) and the last evaluation.
    pub(super) fn status(&self, at: u64) -> String {
        let agent = (at - self.start.min(at)) / self.repeat;
        let rate = agent as f64 / self.t0.elapsed().as_secs_f64().max(1e-9);
        match self.last_eval.get() {
            Some(e) => format!("{rate:.1} agent steps/s  last eval {e:.1}"),
            None => format!("{rate:.1} agent steps/s"),
        }
    }
    pub(super) fn set(&self, at: u64, last_eval: Option<f64>) {
        self.last_eval.set(last_eval);
        if let Some(b) = &self.bar {
            b.set_position(at);
            b.set_message(self.status(at));
        } else if self.plain && at >= self.next_line.get() {
            self.next_line.set(at + (self.total / 10).max(1));
            let rate = (at - self.start.min(at)) as f64 / self.t0.elapsed().as_secs_f64().max(1e-9);
            let eta = (self.total - at.min(self.total)) as f64 / rate.max(1e-9);
            eprintln!(
                "env step {at}/{}  {}  eta {eta:.0} s",
                self.total,
                self.status(at)
            );
        }
    }
    pub(super) fn eval(&self, at: u64, mean: f64) {
        self.last_eval.set(Some(mean));
        if let Some(b) = &self.bar {
            b.set_message(self.status(at));
        } else if self.plain {
            eprintln!("env step {at}: evaluation mean return {mean:.1}");
        }
    }
    pub(super) fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish();
        }
    }
}
