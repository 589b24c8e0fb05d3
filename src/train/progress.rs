//! The progress a run shows: a live bar on a terminal, else a line at the first step (of the run
//! or of a resume), then every `progress_every_s` seconds, and one at each evaluation; both with
//! an ETA from the measured cost of each phase.
use super::*;

/// What one run's phases cost lately, and so what the rest will: agent steps before
/// `init_steps` (random actions, no update), agent steps with an update, evaluations and
/// checkpoints, each at the mean of its own recent events. Recent, not since the start: an
/// update's cost moves during a run (a second job on the cores, a GPU clocking down, a replay
/// outgrowing a cache), and the time left follows the cost the run pays now.
#[derive(Clone, Debug)]
pub struct Eta {
    warm: Phase,
    update: Phase,
    eval: Phase,
    ckpt: Phase,
}

/// The last `cap` costs of one phase.
#[derive(Clone, Debug)]
struct Phase {
    cap: usize,
    recent: std::collections::VecDeque<f64>,
}

impl Phase {
    fn new(cap: usize) -> Self {
        Self {
            cap,
            recent: std::collections::VecDeque::with_capacity(cap),
        }
    }

    fn add(&mut self, secs: f64) {
        if self.recent.len() == self.cap {
            self.recent.pop_front();
        }
        self.recent.push_back(secs);
    }

    /// The mean of the recent costs, each capped at [`OUTLIER`] times their median: a step that
    /// spanned a pause (SIGSTOP, a laptop's sleep) is not a cost the rest of the run will pay, and
    /// uncapped it would hold the ETA hours high until it left the window. A real change of cost
    /// (a second job on the cores) is far inside the cap, and the window follows it.
    fn mean(&self) -> Option<f64> {
        let n = self.recent.len();
        if n == 0 {
            return None;
        }
        let mut sorted: Vec<f64> = self.recent.iter().copied().collect();
        sorted.sort_by(f64::total_cmp);
        let cap = OUTLIER * sorted[n / 2];
        Some(self.recent.iter().map(|&s| s.min(cap)).sum::<f64>() / n as f64)
    }
}

/// Agent steps the ETA averages over: a few minutes of updates on a CPU, and enough that
/// evaluation-to-evaluation noise does not move it much.
pub const ETA_STEPS: usize = 256;
/// Evaluations and checkpoints it averages over.
pub const ETA_EVENTS: usize = 4;
/// How many times its phase's median cost one event may count for in the ETA.
const OUTLIER: f64 = 10.0;

/// The seconds the shown rate spans.
const RATE_WINDOW_S: f64 = 120.0;

impl Default for Eta {
    fn default() -> Self {
        Self {
            warm: Phase::new(ETA_STEPS),
            update: Phase::new(ETA_STEPS),
            eval: Phase::new(ETA_EVENTS),
            ckpt: Phase::new(ETA_EVENTS),
        }
    }
}

/// Where a run stands, for [`Eta::remaining`].
#[derive(Clone, Copy, Debug)]
pub struct RunPoint {
    pub env_step: u64,
    pub env_steps: u64,
    pub repeat: u64,
    /// Agent steps of random actions before the updates start.
    pub init_steps: u64,
    /// The env steps of the next evaluation and checkpoint, and their intervals.
    pub next_eval: u64,
    pub eval_every: u64,
    pub next_ckpt: u64,
    pub ckpt_every: u64,
}

impl RunPoint {
    /// How many more times an event due at env step `next`, then every `every`, happens: each
    /// regular one up to the end, and the one the run's last step always has unless a regular one
    /// falls on it.
    fn due(&self, next: u64, every: u64) -> u64 {
        let end = self.env_steps;
        if self.env_step >= end {
            return 0;
        }
        let every = every.max(1);
        let regular = match next <= end {
            true => (end - next) / every + 1,
            false => 0,
        };
        let at_end = regular > 0 && next + (regular - 1) * every == end;
        regular + u64::from(!at_end)
    }
}

impl Eta {
    /// One agent step that took `secs` (evaluations and checkpoints not included).
    pub fn step(&mut self, updating: bool, secs: f64) {
        match updating {
            true => self.update.add(secs),
            false => self.warm.add(secs),
        }
    }

    pub fn eval(&mut self, secs: f64) {
        self.eval.add(secs);
    }

    pub fn checkpoint(&mut self, secs: f64) {
        self.ckpt.add(secs);
    }

    /// The seconds left from `p`, and whether that is still a guess: update steps to come but
    /// none measured yet (they count at the warm-up's rate until then). A phase not measured yet
    /// (the first checkpoint) counts as free.
    pub fn remaining(&self, p: &RunPoint) -> (f64, bool) {
        let agent_at = p.env_step / p.repeat;
        let agent_end = p.env_steps.div_ceil(p.repeat);
        let left = agent_end.saturating_sub(agent_at);
        let warm_left = p.init_steps.saturating_sub(agent_at).min(left);
        let warm = self.warm.mean().unwrap_or(0.0);
        let update = self.update.mean();
        let evals = p.due(p.next_eval, p.eval_every);
        let ckpts = p.due(p.next_ckpt, p.ckpt_every);
        let secs = warm_left as f64 * warm
            + (left - warm_left) as f64 * update.unwrap_or(warm)
            + evals as f64 * self.eval.mean().unwrap_or(0.0)
            + ckpts as f64 * self.ckpt.mean().unwrap_or(0.0);
        (secs, update.is_none() && left > warm_left)
    }
}

/// `secs` as `1h 02m`, `12m 30s` or `45s`.
pub fn show_secs(secs: f64) -> String {
    let s = secs.max(0.0).round() as u64;
    match (s / 3600, s / 60 % 60, s % 60) {
        (0, 0, s) => format!("{s}s"),
        (0, m, s) => format!("{m}m {s:02}s"),
        (h, m, _) => format!("{h}h {m:02}m"),
    }
}

/// Progress: an indicatif bar on a terminal (env steps, agent steps/s, last evaluation, ETA), else
/// a plain line at the first step, every `every_s` seconds after, and at each evaluation.
pub(super) struct Progress {
    bar: Option<indicatif::ProgressBar>,
    plain: bool,
    every_s: f64,
    /// When the last plain line was printed (`None`: none yet, so the first step prints one).
    last_line: Option<Instant>,
    /// (when, env step) about once a second over the last [`RATE_WINDOW_S`] and a little more:
    /// the rate shown is the recent one, not the run's since its start (warm-up steps are ~20x
    /// faster than updates).
    marks: std::collections::VecDeque<(Instant, u64)>,
    point: RunPoint,
    last_eval: Option<f64>,
    pub(super) eta: Eta,
    /// When the last step ended, and the seconds of evaluations and checkpoints since.
    mark: Instant,
    aside: f64,
}

impl Progress {
    pub(super) fn new(on: bool, cfg: &Config, c: &Counters) -> Self {
        use std::io::IsTerminal;
        let tty = std::io::stderr().is_terminal();
        let bar = (on && tty).then(|| {
            let b = indicatif::ProgressBar::new(cfg.env_steps);
            b.set_style(
                indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} env steps  {msg}")
                    .expect("template"),
            );
            b.set_position(c.env_step);
            b
        });
        let point = RunPoint {
            env_step: c.env_step,
            env_steps: cfg.env_steps,
            repeat: cfg.action_repeat as u64,
            init_steps: cfg.init_steps,
            next_eval: c.next_eval,
            eval_every: cfg.eval_every,
            next_ckpt: c.next_ckpt,
            ckpt_every: cfg.checkpoint_every,
        };
        Self {
            bar,
            plain: on && !tty,
            every_s: cfg.progress_every_s as f64,
            last_line: None,
            marks: [(Instant::now(), c.env_step)].into(),
            point,
            last_eval: None,
            eta: Eta::default(),
            mark: Instant::now(),
            aside: 0.0,
        }
    }

    /// Agent steps per second over the last two minutes or so, the last evaluation, the ETA.
    pub(super) fn status(&self) -> String {
        let p = self.point;
        let (t, at) = self
            .marks
            .front()
            .copied()
            .unwrap_or((Instant::now(), p.env_step));
        let agent = (p.env_step - at.min(p.env_step)) / p.repeat;
        let rate = agent as f64 / t.elapsed().as_secs_f64().max(1e-9);
        let (left, guess) = self.eta.remaining(&p);
        let eta = format!(
            "eta {}{}",
            show_secs(left),
            if guess {
                " (a guess until measured)"
            } else {
                ""
            }
        );
        match self.last_eval {
            Some(e) => format!("{rate:.1} agent steps/s  last eval {e:.1}  {eta}"),
            None => format!("{rate:.1} agent steps/s  {eta}"),
        }
    }

    /// After an agent step (`updating`: it ran an update), at `c`.
    pub(super) fn step(&mut self, c: &Counters, updating: bool) {
        let now = Instant::now();
        let secs = (now - self.mark).as_secs_f64() - self.aside;
        self.eta.step(updating, secs.max(0.0));
        (self.mark, self.aside) = (now, 0.0);
        self.moved(c);
        if let Some(b) = &self.bar {
            b.set_position(c.env_step);
            b.set_message(self.status());
        } else if self.plain
            && self
                .last_line
                .is_none_or(|t| t.elapsed().as_secs_f64() >= self.every_s)
        {
            self.last_line = Some(now);
            self.line();
        }
    }

    fn moved(&mut self, c: &Counters) {
        let now = Instant::now();
        if self
            .marks
            .back()
            .is_none_or(|m| (now - m.0).as_secs_f64() >= 1.0)
        {
            self.marks.push_back((now, c.env_step));
        }
        while self
            .marks
            .get(1)
            .is_some_and(|m| (now - m.0).as_secs_f64() > RATE_WINDOW_S)
        {
            self.marks.pop_front();
        }
        self.point = RunPoint {
            env_step: c.env_step,
            next_eval: c.next_eval,
            next_ckpt: c.next_ckpt,
            ..self.point
        };
        self.last_eval = c.last_eval;
    }

    fn line(&self) {
        let p = self.point;
        eprintln!("env step {}/{}  {}", p.env_step, p.env_steps, self.status());
    }

    /// An evaluation of `secs` at `c` with mean return `mean`.
    pub(super) fn eval(&mut self, c: &Counters, mean: f64, secs: f64) {
        self.eta.eval(secs);
        self.aside += secs;
        self.moved(c);
        if let Some(b) = &self.bar {
            b.set_message(self.status());
        } else if self.plain {
            eprintln!("env step {}: evaluation mean return {mean:.1}", c.env_step);
        }
    }

    /// A checkpoint of `secs`, after which the counters are `c`.
    pub(super) fn checkpoint(&mut self, c: &Counters, secs: f64) {
        self.eta.checkpoint(secs);
        self.aside += secs;
        self.moved(c);
    }

    pub(super) fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A newcomer's CPU run (cartpole-swingup, 100k env steps at repeat 8, 1,000 warm-up agent
    /// steps, evaluations every 10k, checkpoints every 50k) with phase costs like those measured
    /// on a 2-core VM: 0.03 s a warm-up step, 0.69 s an update step (+-20%), 60 s an evaluation,
    /// 20 s a checkpoint. At 10% of the run the ETA is within 20% of the time really left, and
    /// the rate of env steps so far (the earlier estimate) is not.
    #[test]
    fn the_eta_at_a_tenth_of_a_run_holds() {
        let mut p = RunPoint {
            env_step: 0,
            env_steps: 100_000,
            repeat: 8,
            init_steps: 1000,
            next_eval: 10_000,
            eval_every: 10_000,
            next_ckpt: 50_000,
            ckpt_every: 50_000,
        };
        let (steps, init) = (p.env_steps / p.repeat, p.init_steps);
        let cost = |i: u64| match i < init {
            true => 0.03,
            false => 0.69 * (1.0 + 0.2 * ((i as f64) * 0.37).sin()),
        };
        // Seconds of step i and of whatever follows it (an evaluation, a checkpoint).
        let mut events = Vec::new();
        let (mut next_eval, mut next_ckpt) = (p.next_eval, p.next_ckpt);
        for i in 0..steps {
            let at = (i + 1) * p.repeat;
            let (mut ev, mut ck) = (0.0, 0.0);
            if at >= next_eval || at == p.env_steps {
                ev = 60.0;
                next_eval += p.eval_every;
            }
            if at >= next_ckpt || at == p.env_steps {
                ck = 20.0;
                next_ckpt += p.ckpt_every;
            }
            events.push((cost(i), ev, ck, next_eval, next_ckpt));
        }
        let total: f64 = events.iter().map(|e| e.0 + e.1 + e.2).sum();
        let mut eta = Eta::default();
        eta.eval(60.0); // the evaluation at env step 0
        let mut spent = 60.0;
        for (i, &(step, ev, ck, ne, nc)) in events.iter().enumerate() {
            eta.step(i as u64 >= init, step);
            if ev > 0.0 {
                eta.eval(ev);
            }
            if ck > 0.0 {
                eta.checkpoint(ck);
            }
            spent += step + ev + ck;
            p.env_step = (i as u64 + 1) * p.repeat;
            (p.next_eval, p.next_ckpt) = (ne, nc);
            let (left, guess) = eta.remaining(&p);
            assert_eq!(guess, (i as u64) < init, "step {i}");
            if p.env_step == p.env_steps / 10 {
                let truth = total + 60.0 - spent;
                let err = (left - truth).abs() / truth;
                assert!(err < 0.2, "eta {left:.0} s, truly {truth:.0} s left");
                let naive = (p.env_steps - p.env_step) as f64 / (p.env_step as f64 / spent);
                let naive_err = (naive - truth).abs() / truth;
                assert!(naive_err > 0.2, "the env-step rate was {naive:.0} s");
            }
        }
        assert_eq!(eta.remaining(&p).0, 0.0);
    }

    /// A cartpole run at repeat 8 with 1,000 warm-up agent steps and no evaluation or checkpoint
    /// before its end, at `env_step`.
    fn uneventful(env_step: u64) -> RunPoint {
        RunPoint {
            env_step,
            env_steps: 100_000,
            repeat: 8,
            init_steps: 1000,
            next_eval: 200_000,
            eval_every: 200_000,
            next_ckpt: 200_000,
            ckpt_every: 200_000,
        }
    }

    /// The run above whose updates double in cost at agent step 2,000 (a second job takes half
    /// the cores): once a window of updates at the new cost is measured, the ETA is within 5% of
    /// the time really left, where the mean since the first update is over 20% short.
    #[test]
    fn the_eta_follows_a_change_of_update_cost() {
        let mut p = uneventful(0);
        let (steps, change) = (p.env_steps / p.repeat, 2000);
        let cost = |i: u64| match i {
            i if i < p.init_steps => 0.03,
            i if i < change => 0.5,
            _ => 1.0,
        };
        let mut eta = Eta::default();
        let mut since_first = (0u64, 0.0);
        for i in 0..steps {
            eta.step(i >= p.init_steps, cost(i));
            if i >= p.init_steps {
                since_first = (since_first.0 + 1, since_first.1 + cost(i));
            }
            p.env_step = (i + 1) * p.repeat;
            if i + 1 == change + ETA_STEPS as u64 {
                let truth: f64 = (i + 1..steps).map(cost).sum();
                let (left, guess) = eta.remaining(&p);
                assert!(!guess);
                let err = (left - truth).abs() / truth;
                assert!(err < 0.05, "eta {left:.0} s, truly {truth:.0} s left");
                let naive = (steps - i - 1) as f64 * since_first.1 / since_first.0 as f64;
                assert!(
                    (truth - naive) / truth > 0.2,
                    "the mean since the start: {naive:.0} s"
                );
            }
        }
        assert_eq!(eta.remaining(&p).0, 0.0);
    }

    /// A run paused for half an hour in one update step (SIGSTOP, then SIGCONT), whose steps cost
    /// 1 s otherwise: right after the pause the ETA is within 5% of the time really left, where the
    /// plain mean of the window would be over an hour high.
    #[test]
    fn a_pause_does_not_hold_the_eta_high() {
        let p = uneventful(40_000);
        let mut eta = Eta::default();
        for _ in 0..ETA_STEPS - 1 {
            eta.step(true, 1.0);
        }
        eta.step(true, 1800.0);
        let truth = ((p.env_steps - p.env_step) / p.repeat) as f64;
        let (left, _) = eta.remaining(&p);
        assert!(
            (left - truth).abs() / truth < 0.05,
            "eta {left:.0} s, truly {truth:.0} s left"
        );
        let plain = truth * (ETA_STEPS as f64 - 1.0 + 1800.0) / ETA_STEPS as f64;
        assert!(plain - truth > 3600.0, "the plain mean: {plain:.0} s");
    }

    #[test]
    fn due_counts_the_last_steps_event_once() {
        let p = RunPoint {
            env_step: 0,
            env_steps: 100,
            repeat: 1,
            init_steps: 0,
            next_eval: 10,
            eval_every: 10,
            next_ckpt: 60,
            ckpt_every: 50,
        };
        // 10, 20, ..., 100 (the last is the end's own); 60, then the end's.
        assert_eq!((p.due(10, 10), p.due(60, 50)), (10, 2));
        assert_eq!(p.due(200, 50), 1);
        assert_eq!(show_secs(7265.0), "2h 01m");
        assert_eq!(show_secs(750.0), "12m 30s");
        assert_eq!(show_secs(45.4), "45s");
    }
}
