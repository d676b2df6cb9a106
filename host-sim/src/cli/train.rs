//! `octo train`: the main job.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::pipeline::{TrainJob, execute};
use crate::run::interrupted_runs;
use crate::task::{TaskSpec, TimeOut};
use crate::train::{CurvePoint, Method, Noise, Progress, TrainSettings};

/// Train, evaluate and freeze a controller; writes `runs/<name>/`.
#[derive(Debug, Args)]
// A negative value is a value (`--gravity -1`), not an unknown flag.
#[command(allow_negative_numbers = true)]
pub struct TrainArgs {
    /// Built-in task: fixed-zero-g, fixed-gravity, rotating-gravity, rotating-obstacle.
    #[arg(long, default_value = "fixed-zero-g", conflicts_with = "task_file")]
    pub task: String,
    /// Load the task from a TOML file instead (see tasks/ for the built-in ones).
    #[arg(long)]
    pub task_file: Option<PathBuf>,
    /// Learning algorithm.
    #[arg(long, value_enum, default_value_t = Method::Opi)]
    pub method: Method,
    /// Seed of exploration and start-state draws.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Training episodes (task default if omitted).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Evaluate on the test states after every k-th episode (task default if omitted).
    #[arg(long)]
    pub eval_every: Option<usize>,
    /// Number of test states (task default, 100, if omitted).
    #[arg(long)]
    pub test_states: Option<usize>,
    /// ε₀ of the exploration schedule (task default if omitted).
    #[arg(long)]
    pub epsilon0: Option<f64>,
    /// N½ of the exploration schedule (successes that halve ε; 0 keeps ε = ε₀; task default
    /// if omitted).
    #[arg(long)]
    pub n_half: Option<f64>,
    /// Kernel amplitude a of a·(xᵀy + 1)³ (or of the Gaussian, with --kernel-length-scale;
    /// task default if omitted).
    #[arg(long)]
    pub kernel_amplitude: Option<f64>,
    /// A Gaussian kernel a·exp(−‖x − y‖²/2ℓ²) of this length scale ℓ (scaled input units)
    /// instead of the paper's polynomial (task default if omitted).
    #[arg(long)]
    pub kernel_length_scale: Option<f64>,
    /// Noise variance σ² (task default if omitted).
    #[arg(long)]
    pub noise_variance: Option<f64>,
    /// ALD threshold ν (absolute, in the kernel's units; task default if omitted).
    #[arg(long)]
    pub ald_threshold: Option<f64>,
    /// Dictionary capacity M (task default if omitted).
    #[arg(long)]
    pub capacity: Option<usize>,
    /// Dictionary states drawn after each episode; the one with the largest posterior
    /// variance starts the next (the paper: 10; 1 draws the start at random; task default if
    /// omitted).
    #[arg(long)]
    pub start_candidates: Option<usize>,
    /// GPTD noise model (default: the task's `noise`, else deterministic for lookahead methods, monte-carlo for sarsa).
    #[arg(long, value_enum)]
    pub noise: Option<Noise>,
    /// How a training episode that runs out of time is learned (task default if omitted):
    /// `bootstrap` continues from the last state, `terminal` ends there like the goal.
    #[arg(long, value_enum)]
    pub timeout: Option<TimeOut>,
    /// Exploration bonus β: training episodes score a non-terminal successor by
    /// r + V̂(x′) + β·σ(x′), σ(x′)² the posterior variance (task default if omitted; not for
    /// sarsa, which ignores the task's).
    #[arg(long)]
    pub variance_bonus: Option<f64>,
    /// GPSARSA's action-kernel cross-correlation ρ in [0, 1) between different actions
    /// (default 0: actions share nothing).
    #[arg(long)]
    pub action_cross: Option<f64>,
    /// Actor-critic: swap roles once the critic's mean posterior variance over the states it
    /// met falls below this fraction (0 to 1) of their prior variance (default 0.05).
    #[arg(long)]
    pub swap_variance_ratio: Option<f64>,
    /// Actor-critic: episodes a critic learns from before it may swap (default 5).
    #[arg(long)]
    pub swap_min_episodes: Option<usize>,
    /// Actor-critic: swap at the latest after this many episodes in one phase (default 25).
    #[arg(long)]
    pub swap_max_episodes: Option<usize>,
    /// Freeze the models with their posterior-variance factors, so that the controller can
    /// also answer variance queries (σ of V̂ or Q̂; m(m + 1) more stored values).
    /// model-f64.gptd gets them; model.gptd only if its f32 variances pass a check against
    /// the f64 ones where the controller queries along its greedy test episodes, else it
    /// ships mean only, with a warning.
    #[arg(long)]
    pub freeze_variance: bool,
    /// Directory holding run directories.
    #[arg(long, default_value = "runs")]
    pub runs_dir: PathBuf,
    /// Run directory name (default `<task>-<method>-seed<seed>`).
    #[arg(long)]
    pub name: Option<String>,
    /// Write wall-clock columns as 0, so the same seed gives byte-identical files.
    #[arg(long)]
    pub reproducible: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Replace an existing run of the same name even if it was made with another task
    /// definition or other settings.
    #[arg(long)]
    pub force: bool,
}

impl TrainArgs {
    /// The task and settings these arguments describe.
    pub fn job(&self) -> Result<TrainJob> {
        let mut task = match &self.task_file {
            Some(path) => TaskSpec::load(path)?,
            None => TaskSpec::builtin(&self.task)?,
        };
        if let Some(n) = self.test_states {
            if n == 0 {
                bail!("--test-states must be at least 1");
            }
            task.test_states.count = n;
        }
        // A flag of another method's would be ignored without a word: refused instead.
        if self.method != Method::Sarsa && self.action_cross.is_some() {
            bail!("--action-cross is GPSARSA's (`--method sarsa`), not {}'s", self.method.name());
        }
        let swap_flag_given =
            self.swap_variance_ratio.is_some() || self.swap_min_episodes.is_some() || self.swap_max_episodes.is_some();
        if self.method != Method::ActorCritic && swap_flag_given {
            bail!("the --swap-* flags are the actor-critic's (`--method actor-critic`), not {}'s", self.method.name());
        }
        let mut s = TrainSettings::from_task(&task, self.method, self.seed);
        macro_rules! set {
            ($($field:ident),*) => { $( if let Some(v) = self.$field { s.$field = v; } )* };
        }
        set!(
            episodes,
            eval_every,
            epsilon0,
            n_half,
            kernel_amplitude,
            noise_variance,
            ald_threshold,
            capacity,
            start_candidates,
            noise,
            timeout,
            variance_bonus,
            action_cross,
            swap_variance_ratio,
            swap_min_episodes,
            swap_max_episodes
        );
        if self.kernel_length_scale.is_some() {
            s.kernel_length_scale = self.kernel_length_scale;
        }
        s.freeze_variance = self.freeze_variance;
        let name =
            self.name.clone().unwrap_or_else(|| format!("{}-{}-seed{}", task.name, self.method.name(), self.seed));
        Ok(TrainJob {
            task,
            settings: s,
            runs_root: self.runs_dir.clone(),
            name,
            reproducible: self.reproducible,
            force: self.force,
        })
    }
}

/// An indicatif bar over training episodes, hidden when quiet or not on a terminal.
pub struct Bar {
    bar: ProgressBar,
}

impl Bar {
    /// A bar for `total` episodes with a label.
    pub fn new(total: usize, label: &str, quiet: bool) -> Bar {
        let bar = ProgressBar::new(total as u64);
        if quiet || !std::io::stderr().is_terminal() {
            bar.set_draw_target(ProgressDrawTarget::hidden());
        }
        bar.set_style(
            ProgressStyle::with_template("{prefix:>18} [{bar:30}] {pos}/{len} episodes {msg} ({elapsed})")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        bar.set_prefix(label.to_string());
        Bar { bar }
    }

    /// Removes the bar.
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

impl Progress for Bar {
    fn episode(&mut self, done: usize, _total: usize, point: Option<&CurvePoint>) {
        self.bar.set_position(done as u64);
        if let Some(p) = point {
            self.bar.set_message(format!("success {:.0}%, dictionary {}", 100.0 * p.success_rate, p.dictionary_size));
        }
    }
}

/// The exit status of a process stopped by Ctrl-C (128 + SIGINT, as shells report it), also
/// used for SIGTERM and SIGHUP: one status says "interrupted, run left incomplete".
pub const INTERRUPTED_EXIT_CODE: i32 = 130;

/// The process-wide interrupt flag: the first Ctrl-C, SIGTERM or SIGHUP (ctrlc's
/// `termination` feature, so that `kill` or a job scheduler stops a run as cleanly as Ctrl-C
/// does) asks the work to stop at the next check (at every decision of a training or test
/// episode, after training, before the run is moved into place), leaving the run
/// directory marked incomplete; a second one exits at once with status 130 (the hidden
/// partial directory then has no `INCOMPLETE` note, but its process is gone, which is how
/// later runs recognise it).
pub fn cancel_flag() -> &'static AtomicBool {
    static FLAG: AtomicBool = AtomicBool::new(false);
    static INSTALL: std::sync::Once = std::sync::Once::new();
    INSTALL.call_once(|| {
        // ctrlc runs the handler on its own thread, not in signal context: printing and
        // exiting are fine here.
        let _ = ctrlc::set_handler(|| {
            if FLAG.swap(true, Ordering::SeqCst) {
                eprintln!("\ninterrupted again: exiting now");
                std::process::exit(INTERRUPTED_EXIT_CODE);
            }
            eprintln!("\ninterrupted: stopping at the next check (interrupt again to exit now)");
        });
    });
    &FLAG
}

/// Runs `octo train`.
pub fn run(args: &TrainArgs) -> Result<()> {
    let job = args.job()?;
    job.validate()?;
    for stale in interrupted_runs(&job.runs_root) {
        eprintln!(
            "note: {} looks like the leftover of an interrupted run (incomplete, and no process is writing it); \
             delete it if you do not need it",
            stale.display()
        );
    }
    let mut bar = Bar::new(job.settings.episodes, &job.task.name, args.quiet);
    let result = execute(&job, &mut bar, cancel_flag());
    bar.finish();
    let (dir, s) = result?;
    let pct = |r: f64| format!("{:.0}%", 100.0 * r);
    let eps = |e: Option<usize>| e.map_or("never".to_string(), |e| e.to_string());
    println!("run written to {}", dir.display());
    let wall = if job.reproducible {
        "(wall time not recorded: --reproducible)".to_string()
    } else {
        format!("in {:.1} s", s.wall_s)
    };
    let plural = if s.episodes == 1 { "" } else { "s" };
    println!("task {} · method {} · seed {} · {} episode{plural} {wall}", s.task, s.method, s.seed, s.episodes);
    println!(
        "success: final {} · best {} · episodes to 90/99/100%: {} / {} / {}",
        pct(s.final_success_rate),
        pct(s.best_success_rate),
        eps(s.episodes_to_90),
        eps(s.episodes_to_99),
        eps(s.episodes_to_100)
    );
    println!(
        "mean time to goal {:.2} s · dictionary {} · shipped f32 model {} bytes: success {}, first decisions agree {}/{} ({} ties)",
        s.final_mean_time_to_goal_s,
        s.final_dictionary_size,
        s.shipped_model.bytes,
        pct(s.shipped_model.success_rate),
        s.shipped_model.first_decisions_agreeing,
        s.shipped_model.test_states,
        s.shipped_model.first_decisions_tied
    );
    if let Some(v) = &s.shipped_model.variance {
        let mut measured = v.relative_pivot.map_or(String::new(), |r| format!("; relative pivot {r:.2e}"));
        if v.queries > 0 {
            let compared = match v.max_error_over_prior {
                Some(e) => format!("at most {e:.1e} of the prior variance k(x, x) (tolerance {:e})", v.tolerance),
                None => "none compared".into(),
            };
            measured += &format!(
                "; f32 variances against f64 where the controller queries along its greedy test episodes: \
                 {compared}, over {} of {} queries (refused for precision loss: {} in f32, {} in f64)",
                v.compared, v.queries, v.f32_refusals, v.f64_refusals
            );
        }
        let (held_by, f64_note) = match (v.shipped_in_f32, v.relative_pivot.is_some()) {
            (true, _) => ("model.gptd and model-f64.gptd", ""),
            (false, true) => ("model-f64.gptd only", " model-f64.gptd carries them."),
            (false, false) => ("neither model", " Neither does model-f64.gptd."),
        };
        println!("variance factors: in {held_by}{measured}");
        if let Some(why) = &v.withheld_because {
            eprintln!(
                "warning: model.gptd ships without variance factors (mean only), although --freeze-variance asked \
                 for them: {why}.{f64_note} A larger ALD threshold ν (`--ald-threshold`) keeps the dictionary's \
                 states apart, which is what f32 variances need."
            );
        }
    }
    println!("files: {}", crate::run::RUN_FILES.join(" "));
    Ok(())
}
