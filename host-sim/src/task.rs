//! The paper's tasks as data: arm preset, goal and obstacle geometry, action table, rewards,
//! episode timing, kernel input scaling, test-state protocol and training defaults.
//!
//! Every built-in task is a TOML file under `tasks/` at the repository root, compiled into the
//! binary; `--task-file` loads an edited copy. Unknown keys are errors, so a typo cannot
//! silently fall back to a default.

use std::fmt;
use std::path::Path;

use anyhow::{Context, Result, bail, ensure};
use serde::{Deserialize, Serialize};

use crate::arm::contact::{arm_touches, tip_touches};
use crate::arm::{Activations, ArmConfig, ArmModel, BaseMode, Circle, ContactPart, Preset};
use crate::train::{Method, TrainSettings, storable_positive};

/// The built-in tasks, in the paper's order.
pub const BUILTIN_TASKS: [&str; 4] = ["fixed-zero-g", "fixed-gravity", "rotating-gravity", "rotating-obstacle"];

const BUILTIN_SOURCES: [(&str, &str); 4] = [
    ("fixed-zero-g", include_str!("../../tasks/fixed-zero-g.toml")),
    ("fixed-gravity", include_str!("../../tasks/fixed-gravity.toml")),
    ("rotating-gravity", include_str!("../../tasks/rotating-gravity.toml")),
    ("rotating-obstacle", include_str!("../../tasks/rotating-obstacle.toml")),
];

/// A complete task definition.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskSpec {
    /// Short name (`fixed-zero-g`, …).
    pub name: String,
    /// One-line description.
    pub description: String,
    /// Which arm, base and gravity.
    pub arm: ArmSpec,
    /// The goal region.
    pub goal: GoalSpec,
    /// An optional obstacle: touching it with any part of the arm ends the episode.
    #[serde(default)]
    pub obstacle: Option<CircleSpec>,
    /// Reward structure.
    pub rewards: RewardSpec,
    /// Episode timing.
    pub episode: EpisodeSpec,
    /// The discrete action set.
    pub actions: Vec<ActionSpec>,
    /// Fixed kernel input scaling.
    pub features: FeatureSpec,
    /// How the 100 evaluation start states are made.
    pub test_states: TestStateSpec,
    /// Training defaults for this task.
    pub training: TrainingSpec,
}

/// The simulated arm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmSpec {
    /// Simulator preset.
    pub preset: Preset,
    /// Fixed or rotating base.
    pub base: BaseMode,
    /// Gravity constant in the preset's units (m/s² for `paper-si`), 0 to
    /// [`MAX_GRAVITY`](crate::arm::MAX_GRAVITY).
    pub gravity: f64,
    /// Optional integrator time step override (on `paper-si` at most its default 2.5 ms,
    /// the interval of the contact checks).
    #[serde(default)]
    pub dt: Option<f64>,
    /// `rl-competition` only: the water surface height (Java `surfaceLevel`, default 5).
    /// Buoyancy cancels gravity below it, so moving it below the arm turns gravity on.
    #[serde(default)]
    pub surface_level: Option<f64>,
    /// Optional base torque coefficient (torque per unit of a_ccw − a_cw).
    #[serde(default)]
    pub base_torque: Option<f64>,
    /// Optional base rotational damping (torque per unit angular velocity).
    #[serde(default)]
    pub base_damping: Option<f64>,
}

/// A circle in the arm's plane.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CircleSpec {
    /// Centre x.
    pub x: f64,
    /// Centre y.
    pub y: f64,
    /// Radius.
    pub radius: f64,
}

impl CircleSpec {
    /// As a simulator circle.
    pub fn circle(&self) -> Circle {
        Circle::new(self.x, self.y, self.radius)
    }
}

/// The goal and what must touch it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(from = "GoalFields", into = "GoalFields")]
pub struct GoalSpec {
    /// The goal circle.
    pub circle: CircleSpec,
    /// `any` (any part of the arm) or `tip` (either tip node).
    pub contact: ContactPart,
}

/// A [`GoalSpec`] as written: the circle's fields beside `contact`. Spelled out rather than
/// `#[serde(flatten)]`, with which serde cannot list the expected keys of a misspelled one.
#[derive(Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct GoalFields {
    x: f64,
    y: f64,
    radius: f64,
    contact: ContactPart,
}

impl From<GoalFields> for GoalSpec {
    fn from(g: GoalFields) -> Self {
        GoalSpec { circle: CircleSpec { x: g.x, y: g.y, radius: g.radius }, contact: g.contact }
    }
}

impl From<GoalSpec> for GoalFields {
    fn from(g: GoalSpec) -> Self {
        GoalFields { x: g.circle.x, y: g.circle.y, radius: g.circle.radius, contact: g.contact }
    }
}

/// Rewards per decision interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardSpec {
    /// Reward of a non-goal step (the paper: −1).
    pub step: f64,
    /// Reward of the step that reaches the goal (the paper: +10); the episode ends.
    pub goal: f64,
    /// Reward of the step that touches the obstacle (the paper: −2); the episode ends.
    pub obstacle: f64,
    /// Reward of a step whose simulation fails (an inverted compartment, an area error
    /// beyond tolerance); the episode ends. A failure is no task outcome, so this reward
    /// never makes an action attractive: the lookahead skips failing actions unless all fail,
    /// training ends such an episode without learning from the failed transition (whatever
    /// `timeout` says), and evaluation counts it as a failed episode. It only enters logged
    /// reward totals.
    pub failure: f64,
    /// Subtracted per unit of muscle energy expended in the interval.
    pub energy_penalty: f64,
}

/// Episode timing, in the simulator preset's time unit (seconds for `paper-si`, Java time
/// units for `rl-competition`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeSpec {
    /// Longest episode (the paper: 4 s).
    pub duration: f64,
    /// Time between decisions (the paper: 0.4 s).
    pub decision_interval: f64,
}

impl EpisodeSpec {
    /// Decisions per full-length episode.
    pub fn max_decisions(&self) -> usize {
        (self.duration / self.decision_interval).round() as usize
    }

    /// Seconds on the paper's clock per simulator time unit: every decision counts as the
    /// paper's 0.4 s, so times to goal compare across presets (1 for `paper-si`).
    pub fn paper_seconds_per_unit(&self) -> f64 {
        PAPER_DECISION_SECONDS / self.decision_interval
    }
}

/// The paper's decision interval in seconds.
pub const PAPER_DECISION_SECONDS: f64 = 0.4;

/// The most decisions an episode may have (the paper's have 10): every decision of every
/// test episode is simulated, with each action's successor, at each evaluation.
pub const MAX_DECISIONS: usize = 1_000;

/// The most integrator substeps in one decision interval (the paper-si default is 160): one
/// interval is simulated without a check for interruption.
pub const MAX_SUBSTEPS_PER_DECISION: usize = 100_000;

/// The most decisions of the random run that makes the test states (the tasks use 600).
pub const MAX_TEST_RUN_DECISIONS: usize = 100_000;

/// The largest reward magnitude: the frozen model stores values in f32, and returns of a
/// thousand such rewards must stay far inside its range.
pub const MAX_REWARD: f64 = 1e6;

/// How far from the base centre, in rest lengths of the arm, a goal's or an obstacle's
/// nearest point may lie (and how large an obstacle's radius may be).
/// Held fully transverse (its thinnest, longest shape) for 10 decisions, the arm ends 1.95
/// rest lengths out on `paper-si` and 1.31 on `rl-competition` (`octo simulate --preset P
/// --base fixed --steps 10 --action all-transverse --json`), and the base turns but does not
/// move; a goal beyond 3, at least 1.5 times that reach, is taken for a mistake (for example
/// a goal in the other preset's units) rather than trained on to 0 %.
pub const MAX_GOAL_REST_LENGTHS: f64 = 3.0;

/// Activations of one compartment row: the same value everywhere, or one per compartment
/// (base to tip).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Pattern {
    /// Same activation in every compartment.
    Uniform(f64),
    /// One activation per compartment.
    PerCompartment(Vec<f64>),
}

impl Default for Pattern {
    fn default() -> Self {
        Pattern::Uniform(0.0)
    }
}

impl Pattern {
    fn value(&self, i: usize) -> f64 {
        match self {
            Pattern::Uniform(v) => *v,
            Pattern::PerCompartment(v) => v.get(i).copied().unwrap_or(f64::NAN),
        }
    }

    fn check_len(&self, n: usize) -> Result<()> {
        if let Pattern::PerCompartment(v) = self {
            ensure!(v.len() == n, "pattern has {} values, the arm has {n} compartments", v.len());
        }
        Ok(())
    }
}

/// One discrete action: a fixed activation pattern held for a decision interval.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionSpec {
    /// Name shown in logs and pictures.
    pub name: String,
    /// Counter-clockwise base torque activation.
    #[serde(default)]
    pub ccw: f64,
    /// Clockwise base torque activation.
    #[serde(default)]
    pub cw: f64,
    /// Dorsal longitudinal muscles.
    #[serde(default)]
    pub dorsal: Pattern,
    /// Transverse muscles.
    #[serde(default)]
    pub transverse: Pattern,
    /// Ventral longitudinal muscles.
    #[serde(default)]
    pub ventral: Pattern,
}

impl ActionSpec {
    /// The simulator activation vector for an arm of `n` compartments.
    pub fn activations(&self, n: usize) -> Result<Activations> {
        for (row, p) in [("dorsal", &self.dorsal), ("transverse", &self.transverse), ("ventral", &self.ventral)] {
            p.check_len(n).with_context(|| format!("action `{}`, {row}", self.name))?;
        }
        let mut values = vec![self.ccw, self.cw];
        for i in 0..n {
            values.extend([self.dorsal.value(i), self.transverse.value(i), self.ventral.value(i)]);
        }
        Activations::new(values).with_context(|| format!("action `{}`", self.name))
    }
}

/// Fixed kernel input scaling: positions relative to the base centre times
/// `position_scale`, velocities times `velocity_scale`. Constants, not data statistics, so
/// the kernel stays stationary while the dictionary grows.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeatureSpec {
    /// Multiplies node coordinates relative to the base centre.
    pub position_scale: f64,
    /// Multiplies node velocities.
    pub velocity_scale: f64,
}

/// The evaluation start states: a long random-action run from the initial configuration,
/// sampled at random decision times (seeded). The run restarts from the initial
/// configuration when it touches the obstacle or a simulation step fails, so that no test
/// state lies beyond the obstacle (see [`crate::eval::TestSet::generate`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TestStateSpec {
    /// Number of test states (the paper: 100).
    pub count: usize,
    /// Decisions of the random run (actions uniform over the task's action set).
    pub run_decisions: usize,
    /// Decisions skipped after the start (and every restart) of the run, so the states are
    /// not all near the initial one.
    pub warmup_decisions: usize,
    /// Seed of the run and of the sampling.
    pub seed: u64,
}

impl fmt::Display for TestStateSpec {
    /// The task file's keys and values, as a user would compare them.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let TestStateSpec { count, run_decisions, warmup_decisions, seed } = self;
        write!(
            f,
            "count = {count}, run_decisions = {run_decisions}, warmup_decisions = {warmup_decisions}, seed = {seed}"
        )
    }
}

/// Training defaults (every one can be overridden on the command line).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingSpec {
    /// Training episodes.
    pub episodes: usize,
    /// Evaluate after every k-th episode.
    pub eval_every: usize,
    /// ε₀ of ε = ε₀·N½/(N½ + N_goals).
    pub epsilon0: f64,
    /// N½: successes that halve ε; 0 keeps ε = ε₀ for the whole run.
    pub n_half: f64,
    /// Kernel amplitude a in a·(xᵀy + 1)³ (sets the prior value variance), or in
    /// a·exp(−‖x − y‖²/2ℓ²) with `kernel_length_scale`.
    pub kernel_amplitude: f64,
    /// A Gaussian kernel of this length scale ℓ (scaled input units) in place of the paper's
    /// polynomial; absent keeps the polynomial.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kernel_length_scale: Option<f64>,
    /// Noise variance σ².
    pub noise_variance: f64,
    /// ALD threshold ν, absolute: a state joins the dictionary when its residual variance
    /// after projection on the dictionary exceeds ν, in the kernel's own units (so it scales
    /// with `kernel_amplitude`: the typical prior variance is a·(‖x‖² + 1)³).
    pub ald_threshold: f64,
    /// Dictionary capacity M.
    pub capacity: usize,
    /// How the learner treats the last transition of an episode that runs out of time.
    #[serde(default, skip_serializing_if = "TimeOut::is_bootstrap")]
    pub timeout: TimeOut,
    /// β of the exploration bonus r + V̂(x′) + β·σ(x′) in the training episodes of the
    /// lookahead methods (absent: 0, the paper's ε-greedy rule alone; GPSARSA ignores it).
    #[serde(default, skip_serializing_if = "crate::train::is_zero")]
    pub variance_bonus: f64,
    /// The GPTD noise model of every method (absent: each method's own, deterministic for
    /// the lookahead methods and Monte-Carlo for GPSARSA).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise: Option<crate::train::Noise>,
}

/// How a training episode that runs out of time ends for the learner.
///
/// The state carries no clock, so the time limit is not part of the dynamics, and the
/// textbook treatment bootstraps from the last state reached. GPTD then learns only value
/// differences along a missed episode; the level of the whole chain is left to the prior and
/// the rest of the dictionary, and can come out above the values of unexplored states, which
/// draws the greedy policy back to the states of a miss (after one 10-step miss in
/// `tests/train_pipeline.rs`, GPSARSA's Q̂ at the start is +1.8 bootstrapped and −10.0 as
/// terminal; with deterministic GPTD, OPI's V̂ there is −6.5 and −7.5, a smaller effect).
/// Learning the time-out as terminal anchors the last state at its reward, and also keeps
/// that state out of the dictionary and of the start states. Which one a task uses is
/// chosen on held-out seeds (`docs/rl-competition-analysis.md` and
/// `docs/paper-si-settings.md` give the measurements).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum TimeOut {
    /// The last transition is learned like any other: V̂ continues from the state reached
    /// (the default).
    // Serialised only when not the default, so that the settings of runs made before the
    // option existed still compare equal.
    #[default]
    Bootstrap,
    /// The last transition is absorbing, like reaching the goal.
    Terminal,
}

impl TimeOut {
    /// Whether this is the default, [`TimeOut::Bootstrap`].
    pub fn is_bootstrap(&self) -> bool {
        *self == TimeOut::Bootstrap
    }
}

/// The part of a task that poses its control problem: everything but the name, the
/// description, the test-state protocol and the training defaults. Tasks with equal
/// problems train interchangeable controllers; a frozen model records a fingerprint of it.
#[derive(Debug, PartialEq, Serialize)]
pub struct Problem<'a> {
    arm: &'a ArmSpec,
    goal: &'a GoalSpec,
    obstacle: &'a Option<CircleSpec>,
    rewards: &'a RewardSpec,
    episode: &'a EpisodeSpec,
    actions: &'a [ActionSpec],
    features: &'a FeatureSpec,
}

/// CRC-64/XZ, the checksum of a task's problem that frozen models record.
const FINGERPRINT_CRC: crc::Crc<u64> = crc::Crc::<u64>::new(&crc::CRC_64_XZ);

impl TaskSpec {
    /// A built-in task by name.
    pub fn builtin(name: &str) -> Result<TaskSpec> {
        let Some((_, source)) = BUILTIN_SOURCES.iter().find(|(n, _)| *n == name) else {
            let file_hint = if name.contains(['/', '\\', '.']) { "; a task file goes with --task-file" } else { "" };
            bail!("unknown task `{name}` (built-in tasks: {}){file_hint}", BUILTIN_TASKS.join(", "));
        };
        let task = Self::from_toml(source).with_context(|| format!("built-in task `{name}`"))?;
        Ok(task)
    }

    /// The control problem this task poses (see [`Problem`]).
    pub fn problem(&self) -> Problem<'_> {
        // Destructured, so that a field added to the task must be placed here or there.
        let TaskSpec {
            name: _,
            description: _,
            test_states: _,
            training: _,
            arm,
            goal,
            obstacle,
            rewards,
            episode,
            actions,
            features,
        } = self;
        Problem { arm, goal, obstacle, rewards, episode, actions, features }
    }

    /// The fingerprint frozen models record: CRC-64/XZ of the problem as JSON (keys sorted,
    /// reals in shortest round-trip form, −0 written as 0 since it equals 0, so it is the
    /// same on every machine and equal problems have equal fingerprints). It covers the
    /// problem as written and as this version of the program reads task files: an action
    /// renamed, a pattern spelled per compartment or a new task key changes it.
    pub fn fingerprint(&self) -> Result<u64> {
        fn positive_zeros(v: &mut serde_json::Value) {
            match v {
                serde_json::Value::Number(n) if n.as_f64() == Some(0.0) => *v = serde_json::Value::from(0.0),
                serde_json::Value::Array(items) => items.iter_mut().for_each(positive_zeros),
                serde_json::Value::Object(fields) => fields.values_mut().for_each(positive_zeros),
                _ => {}
            }
        }
        let mut value = serde_json::to_value(self.problem()).context("encoding the task for its fingerprint")?;
        positive_zeros(&mut value);
        let json = serde_json::to_vec(&value).context("encoding the task for its fingerprint")?;
        Ok(FINGERPRINT_CRC.checksum(&json))
    }

    /// Loads and validates a task file.
    pub fn load(path: &Path) -> Result<TaskSpec> {
        let text = crate::input::read_text(path)?;
        Self::from_toml(&text).with_context(|| format!("task file {}", path.display()))
    }

    /// Parses and validates TOML.
    pub fn from_toml(text: &str) -> Result<TaskSpec> {
        let task: TaskSpec = toml::from_str(text)?;
        task.validate()?;
        Ok(task)
    }

    /// Checks ranges and consistency (the arm is built to check the action table).
    pub fn validate(&self) -> Result<()> {
        // The name starts every run directory's name, so it must be a plain one.
        crate::run::check_plain_name("task name", &self.name)?;
        ensure!(!self.actions.is_empty(), "the action set is empty");
        ensure!(self.actions.len() <= u16::MAX as usize, "too many actions");
        let e = &self.episode;
        ensure!(
            e.decision_interval > 0.0 && e.decision_interval.is_finite(),
            "the decision interval must be finite and positive, not {:?}",
            e.decision_interval
        );
        ensure!(
            e.duration > 0.0 && e.duration.is_finite(),
            "the episode duration must be finite and positive, not {:?}",
            e.duration
        );
        let ratio = e.duration / e.decision_interval;
        ensure!(
            (ratio - ratio.round()).abs() < 1e-9 && ratio >= 1.0,
            "episode duration must be a whole number of decisions"
        );
        ensure!(
            ratio.round() <= MAX_DECISIONS as f64,
            "an episode may have at most {MAX_DECISIONS} decisions, this one has {}",
            if ratio < 1e9 { format!("{ratio:.0}") } else { format!("{ratio:.3e}") }
        );
        let g = &self.goal.circle;
        ensure!(
            g.radius > 0.0 && g.x.is_finite() && g.y.is_finite() && g.radius.is_finite(),
            "the goal needs a finite centre and a finite, positive radius"
        );
        if let Some(o) = &self.obstacle {
            ensure!(
                o.radius > 0.0 && o.x.is_finite() && o.y.is_finite() && o.radius.is_finite(),
                "the obstacle needs a finite centre and a finite, positive radius"
            );
        }
        let r = &self.rewards;
        for (name, v) in [
            ("step", r.step),
            ("goal", r.goal),
            ("obstacle", r.obstacle),
            ("failure", r.failure),
            ("energy_penalty", r.energy_penalty),
        ] {
            ensure!(
                v.is_finite() && v.abs() <= MAX_REWARD,
                "reward `{name}` must be finite and at most {MAX_REWARD:e} in magnitude, not {v:?}"
            );
        }
        ensure!(r.energy_penalty >= 0.0, "the energy penalty must be non-negative");
        let f = &self.features;
        for (name, v) in [("position_scale", f.position_scale), ("velocity_scale", f.velocity_scale)] {
            storable_positive(&format!("feature scale `{name}`"), v)?;
        }
        let t = &self.test_states;
        ensure!(t.count >= 1, "the test set needs at least one state (`count`)");
        ensure!(t.run_decisions > t.warmup_decisions, "test-state run must be longer than its warm-up");
        ensure!(
            t.run_decisions <= MAX_TEST_RUN_DECISIONS,
            "the test-state run may have at most {MAX_TEST_RUN_DECISIONS} decisions, not {}",
            t.run_decisions
        );
        TrainSettings::from_task(self, Method::Opi, 0).validate().context("[training]")?;
        ensure!(
            self.arm.surface_level.is_none() || self.arm.preset == Preset::RlCompetition,
            "surface_level applies to the rl-competition preset only"
        );
        let model = self.arm_model()?;
        ensure!(
            model.substeps_per_decision() <= MAX_SUBSTEPS_PER_DECISION,
            "a decision interval of {} with a time step of {} takes {} substeps; at most \
             {MAX_SUBSTEPS_PER_DECISION} are allowed",
            model.decision_interval(),
            model.dt(),
            model.substeps_per_decision()
        );
        // A fixed base ignores its drive's settings: set, they would silently do nothing.
        ensure!(
            self.arm.base == BaseMode::Rotating || (self.arm.base_torque.is_none() && self.arm.base_damping.is_none()),
            "`base_torque` and `base_damping` set the rotating base's drive, but the base is fixed"
        );
        let mut expanded: Vec<(&str, Activations)> = Vec::with_capacity(self.actions.len());
        for a in &self.actions {
            // Logs, pictures and errors name actions; an empty name would name nothing.
            ensure!(!a.name.trim().is_empty(), "action {} has an empty name", expanded.len() + 1);
            let activations = a.activations(model.compartments())?;
            // A fixed base ignores the base torque: such an action would silently do less than
            // its table entry says.
            ensure!(
                self.arm.base == BaseMode::Rotating || (a.ccw == 0.0 && a.cw == 0.0),
                "action `{}` activates the base torque (ccw/cw), but the base is fixed",
                a.name
            );
            // Two actions alike would always tie (the first winning), and two of one name would
            // be told apart nowhere in logs and pictures.
            for (name, other) in &expanded {
                ensure!(*name != a.name, "two actions are named `{name}`");
                ensure!(*other != activations, "actions `{name}` and `{}` activate the same muscles", a.name);
            }
            expanded.push((&a.name, activations));
        }
        // An episode from the initial configuration must not end before its first decision.
        let initial = model.initial_state();
        let goal = self.goal.circle.circle();
        let goal_touched = match self.goal.contact {
            ContactPart::Any => arm_touches(initial.nodes(), &goal),
            ContactPart::Tip => tip_touches(initial.nodes(), &goal),
        };
        ensure!(!goal_touched, "the initial arm already touches the goal ({} contact)", self.goal.contact);
        let (base, rest) = (model.base_center(), model.rest_length());
        let gap = crate::arm::dist([goal.x, goal.y], base) - goal.r;
        ensure!(gap.is_finite(), "the goal's centre ({:e}, {:e}) is too far from the base to measure", goal.x, goal.y);
        ensure!(
            gap <= MAX_GOAL_REST_LENGTHS * rest,
            "the goal's nearest point lies {gap:.3} from the base, {:.1} times the arm's rest length {rest:.3}: \
             beyond the {MAX_GOAL_REST_LENGTHS} rest lengths it can reach (`[goal]` is in the preset's units)",
            gap / rest
        );
        if let Some(o) = &self.obstacle {
            // As for the goal, and an obstacle larger than the reach is no obstacle on the way
            // (and would swamp the pictures, which are scaled to hold every circle).
            let gap = crate::arm::dist([o.x, o.y], base) - o.radius;
            ensure!(
                gap.is_finite() && gap <= MAX_GOAL_REST_LENGTHS * rest && o.radius <= MAX_GOAL_REST_LENGTHS * rest,
                "the obstacle (centre ({:e}, {:e}), radius {:e}) lies beyond, or is larger than, the \
                 {MAX_GOAL_REST_LENGTHS} rest lengths ({:.3}) the arm can reach (`[obstacle]` is in the preset's units)",
                o.x,
                o.y,
                o.radius,
                MAX_GOAL_REST_LENGTHS * rest
            );
            ensure!(!arm_touches(initial.nodes(), &o.circle()), "the initial arm already touches the obstacle");
            // Touching both at once would make the contact order decide between success and
            // failure.
            let g = &self.goal.circle;
            let apart = (o.x - g.x).hypot(o.y - g.y) - (o.radius + g.radius);
            ensure!(apart > 0.0, "the obstacle overlaps the goal circle (they must be apart)");
        }
        Ok(())
    }

    /// The simulator configuration for this task.
    pub fn arm_config(&self) -> ArmConfig {
        let mut config = ArmConfig::preset(self.arm.preset, self.arm.base)
            .with_gravity(self.arm.gravity)
            .with_decision_interval(self.episode.decision_interval);
        if let Some(dt) = self.arm.dt {
            config = config.with_dt(dt);
        }
        if let Some(level) = self.arm.surface_level {
            // `validate` refuses a surface level on a preset without a surface.
            config.set_surface_level(level);
        }
        if self.arm.base_torque.is_some() || self.arm.base_damping.is_some() {
            let torque = self.arm.base_torque.unwrap_or(config.base.torque_coefficient);
            let damping = self.arm.base_damping.unwrap_or(config.base.angular_damping);
            config = config.with_base_torque(torque, damping);
        }
        config
    }

    /// The validated simulator.
    pub fn arm_model(&self) -> Result<ArmModel> {
        ArmModel::new(self.arm_config()).context("invalid arm configuration")
    }

    /// The circles passed to the simulator: the goal first, then the obstacle if any.
    pub fn circles(&self) -> Vec<Circle> {
        let mut c = vec![self.goal.circle.circle()];
        if let Some(o) = &self.obstacle {
            c.push(o.circle());
        }
        c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_tasks_load_and_validate() {
        for name in BUILTIN_TASKS {
            let t = TaskSpec::builtin(name).unwrap();
            assert_eq!(t.name, name);
            assert_eq!(t.episode.max_decisions(), 10);
        }
        assert!(TaskSpec::builtin("nope").is_err());
    }

    #[test]
    fn bad_task_files_are_rejected_with_a_reason() {
        let good = BUILTIN_SOURCES[0].1;
        let typo = good.replacen("energy_penalty =", "energy_penalt =", 1);
        assert_ne!(typo, good);
        assert!(TaskSpec::from_toml(&typo).is_err(), "unknown keys must be errors");
        // In the goal too, where the circle's keys stand beside `contact`: the error lists them.
        let goal_at = good.find("[goal]").unwrap();
        let (head, goal) = good.split_at(goal_at);
        let typo = format!("{head}{}", goal.replacen("radius =", "raduis =", 1));
        let err = format!("{:#}", TaskSpec::from_toml(&typo).unwrap_err());
        assert!(err.contains("unknown field `raduis`, expected one of `x`, `y`, `radius`, `contact`"), "{err}");
        let bad_activation = good.replacen("dorsal = 1.0", "dorsal = 1.5", 1);
        assert_ne!(bad_activation, good);
        let err = TaskSpec::from_toml(&bad_activation).unwrap_err();
        assert!(format!("{err:#}").contains("action"), "{err:#}");
    }

    /// Asserts that the built-in task 1, edited by `edit`, is refused with a message
    /// containing `needle`.
    fn refused(edit: &dyn Fn(&mut TaskSpec), needle: &str) {
        let mut t = TaskSpec::builtin("fixed-zero-g").unwrap();
        edit(&mut t);
        let err = format!("{:#}", t.validate().unwrap_err());
        assert!(err.contains(needle), "expected `{needle}` in: {err}");
    }

    /// On `paper-si` the time step is the interval of the contact checks, which the adaptive
    /// integrator's own steps do not need: a longer one than the default would let a goal be
    /// swept through unseen, and is refused.
    #[test]
    fn a_paper_si_time_step_longer_than_its_contact_checks_allow_is_refused() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../tasks/paper-si/fixed-zero-g.toml");
        let mut t = TaskSpec::load(Path::new(path)).unwrap();
        t.arm.dt = Some(0.4 / 320.0);
        t.validate().unwrap();
        for dt in [0.4 / 80.0, 0.1, 0.4] {
            t.arm.dt = Some(dt);
            let err = format!("{:#}", t.validate().unwrap_err());
            assert!(err.contains("pass through a goal or obstacle unseen"), "dt {dt}: {err}");
        }
    }

    /// Values that would hang a run, overflow the f32 model or make contact ambiguous are
    /// refused up front, each by name (the reasons were once lumped together or found only
    /// when freezing, after the whole training).
    #[test]
    fn out_of_range_task_values_are_rejected_by_name() {
        refused(&|t| t.episode.duration = 2.5e13, "at most 1000 decisions, this one has 1.000e12");
        refused(&|t| t.episode.duration = 1e300, "this one has 4.000e298");
        refused(&|t| t.goal.circle.x = 1e300, "the goal's centre (1e300, -2.2e0) is too far from the base to measure");
        refused(&|t| t.name = String::new(), "invalid task name \"\": a task name is a plain file name");
        refused(&|t| t.name = "a/b".into(), "invalid task name \"a/b\"");
        refused(&|t| t.arm.base_torque = Some(5.0), "but the base is fixed");
        refused(&|t| t.arm.base_damping = Some(0.1), "but the base is fixed");
        refused(&|t| t.episode.decision_interval = f64::NAN, "decision interval must be finite");
        refused(&|t| t.arm.dt = Some(2.5e-5), "substeps; at most 100000");
        refused(&|t| t.test_states.count = 0, "at least one state (`count`)");
        refused(&|t| t.test_states.run_decisions = 10_000_000, "at most 100000 decisions");
        refused(&|t| t.rewards.goal = 1e308, "reward `goal` must be finite and at most 1e6");
        refused(&|t| t.features.position_scale = 1e-300, "feature scale `position_scale`");
        refused(&|t| t.training.kernel_amplitude = 1e300, "`kernel_amplitude`");
        refused(&|t| t.training.epsilon0 = -0.1, "`epsilon0`");
        refused(&|t| t.actions[1].name = t.actions[0].name.clone(), "two actions are named `dorsal-all`");
        refused(&|t| t.actions[1].name = " ".into(), "action 2 has an empty name");
        refused(&|t| t.goal.circle.x = 1e6, "beyond the 3 rest lengths it can reach");
        // An obstacle out of reach, or larger than it, is a mistake too (it once collapsed
        // the run's picture, or was called an overlap with the goal).
        let beyond = "lies beyond, or is larger than, the 3 rest lengths";
        refused(&|t| t.obstacle = Some(CircleSpec { x: -1e300, y: 0.0, radius: 0.5 }), beyond);
        refused(&|t| t.obstacle = Some(CircleSpec { x: -1e300, y: 0.0, radius: 1e300 }), beyond);
        refused(&|t| t.obstacle = Some(CircleSpec { x: -40.0, y: 0.0, radius: 1.0 }), beyond);
        refused(&|t| t.obstacle = Some(CircleSpec { x: 0.0, y: 60.0, radius: 50.0 }), beyond);
        refused(
            &|t| {
                let mut twin = t.actions[0].clone();
                twin.name = "twin".into();
                t.actions.push(twin);
            },
            "actions `dorsal-all` and `twin` activate the same muscles",
        );
        refused(
            &|t| t.obstacle = Some(CircleSpec { x: t.goal.circle.x, y: t.goal.circle.y, radius: 0.5 }),
            "obstacle overlaps the goal",
        );
        // Overlapping in part, by a tenth of the goal's radius.
        refused(
            &|t| {
                let g = t.goal.circle;
                t.obstacle = Some(CircleSpec { x: g.x + 1.9 * g.radius, y: g.y, radius: g.radius });
            },
            "obstacle overlaps the goal",
        );
        refused(&|t| t.rewards.energy_penalty = -0.5, "energy penalty must be non-negative");
        refused(&|t| t.episode.duration = 2.5 * t.episode.decision_interval, "whole number of decisions");
        refused(&|t| t.goal.circle.radius = 0.0, "goal needs a finite centre and a finite, positive radius");
        refused(
            &|t| t.obstacle = Some(CircleSpec { x: -20.0, y: 0.0, radius: 0.0 }),
            "obstacle needs a finite centre and a finite, positive radius",
        );
        refused(
            &|t| {
                t.arm.preset = Preset::PaperSi;
                t.arm.surface_level = Some(0.0);
            },
            "surface_level applies to the rl-competition preset only",
        );
        refused(&|t| t.test_states.warmup_decisions = t.test_states.run_decisions, "longer than its warm-up");
        // Apart, even by a little, is fine.
        let mut t = TaskSpec::builtin("fixed-zero-g").unwrap();
        let g = t.goal.circle;
        t.obstacle = Some(CircleSpec { x: g.x + 2.0 * g.radius + 0.01, y: g.y, radius: g.radius });
        t.validate().unwrap();
    }

    /// The built-in task 1 with its goal and obstacle moved to the given circles.
    fn with_circles(goal: CircleSpec, contact: ContactPart, obstacle: Option<CircleSpec>) -> TaskSpec {
        let mut t = TaskSpec::builtin("fixed-zero-g").unwrap();
        t.goal = GoalSpec { circle: goal, contact };
        t.obstacle = obstacle;
        t
    }

    #[test]
    fn a_goal_or_obstacle_touching_the_initial_arm_is_rejected() {
        let t = TaskSpec::builtin("fixed-zero-g").unwrap();
        let initial = t.arm_model().unwrap().initial_state();
        let n = initial.nodes();
        let mid = n[n.len() / 2];
        let tip = n[n.len() - 2];
        let far = CircleSpec { x: -10.0, y: -10.0, radius: 0.1 };
        let on = |p: [f64; 4]| CircleSpec { x: p[0], y: p[1], radius: 0.05 };
        assert!(with_circles(far, ContactPart::Any, None).validate().is_ok());
        let err = with_circles(on(mid), ContactPart::Any, None).validate().unwrap_err();
        assert!(format!("{err:#}").contains("goal"), "{err:#}");
        let err = with_circles(on(tip), ContactPart::Tip, None).validate().unwrap_err();
        assert!(format!("{err:#}").contains("goal"), "{err:#}");
        // A tip-contact goal over the middle of the arm ends no episode at the start.
        assert!(with_circles(on(mid), ContactPart::Tip, None).validate().is_ok());
        let err = with_circles(far, ContactPart::Any, Some(on(mid))).validate().unwrap_err();
        assert!(format!("{err:#}").contains("obstacle"), "{err:#}");
    }

    #[test]
    fn base_torque_actions_need_a_rotating_base() {
        let mut t = TaskSpec::builtin("fixed-zero-g").unwrap();
        assert_eq!(t.arm.base, BaseMode::Fixed);
        t.actions[0].ccw = 0.5;
        let err = t.validate().unwrap_err();
        assert!(format!("{err:#}").contains("base torque"), "{err:#}");
        t.actions[0].ccw = 0.0;
        t.actions[1].cw = 1.0;
        assert!(t.validate().is_err());
    }

    /// Each limit is a largest allowed value, not a first refused one: a task at the limit
    /// validates, one past it is refused.
    #[test]
    fn limits_admit_their_own_value() {
        let at_limit = |edit: &dyn Fn(&mut TaskSpec), what: &str| {
            let mut t = TaskSpec::builtin("fixed-zero-g").unwrap();
            edit(&mut t);
            t.validate().unwrap_or_else(|e| panic!("{what} at its limit: {e:#}"));
        };
        at_limit(&|t| t.episode.duration = MAX_DECISIONS as f64 * t.episode.decision_interval, "decisions");
        at_limit(&|t| t.rewards.goal = MAX_REWARD, "goal reward");
        at_limit(&|t| t.rewards.step = -MAX_REWARD, "step reward");
        at_limit(&|t| t.test_states.run_decisions = MAX_TEST_RUN_DECISIONS, "test-state run");
        let mut t = TaskSpec::builtin("fixed-zero-g").unwrap();
        t.arm.dt = Some(t.episode.decision_interval / MAX_SUBSTEPS_PER_DECISION as f64);
        assert_eq!(t.arm_model().unwrap().substeps_per_decision(), MAX_SUBSTEPS_PER_DECISION);
        t.validate().unwrap();

        refused(
            &|t| t.episode.duration = (MAX_DECISIONS + 1) as f64 * t.episode.decision_interval,
            "at most 1000 decisions, this one has 1001",
        );
        refused(&|t| t.rewards.goal = MAX_REWARD * (1.0 + f64::EPSILON), "reward `goal`");
        refused(&|t| t.test_states.run_decisions = MAX_TEST_RUN_DECISIONS + 1, "at most 100000 decisions");
        refused(&|t| t.actions.clear(), "the action set is empty");
        // Frozen models store actions as u16 indices.
        refused(&|t| t.actions = vec![t.actions[0].clone(); u16::MAX as usize + 1], "too many actions");
        refused(&|t| t.episode.decision_interval = 0.0, "decision interval must be finite and positive, not 0.0");
    }

    /// Durations are whole numbers of decisions up to rounding (0.3 / 0.1 is 2.9999999999999996
    /// in f64), but never fewer than one, nor off by a visible fraction either way.
    #[test]
    fn an_episode_is_a_whole_number_of_decisions_up_to_rounding() {
        let episode = EpisodeSpec { duration: 0.3, decision_interval: 0.1 };
        assert!(episode.duration / episode.decision_interval < 3.0);
        assert_eq!(episode.max_decisions(), 3);
        let mut t = TaskSpec::builtin("fixed-zero-g").unwrap();
        t.episode.duration = 3.0 * t.episode.decision_interval * (1.0 + 1e-12);
        t.validate().unwrap();
        for ratio in [10.01, 9.99, 1e-12] {
            refused(&|t| t.episode.duration = ratio * t.episode.decision_interval, "whole number of decisions");
        }
    }

    /// Touching circles are not apart: an arm could touch both in one substep.
    #[test]
    fn an_obstacle_tangent_to_the_goal_is_refused() {
        let mut t = TaskSpec::builtin("fixed-zero-g").unwrap();
        let g = t.goal.circle;
        // 2 apart centre to centre, radii summing to 2: the gap computes to exactly 0.
        let o = CircleSpec { x: g.x + 2.0, y: g.y, radius: 2.0 - g.radius };
        assert_eq!((o.x - g.x).hypot(o.y - g.y) - (o.radius + g.radius), 0.0);
        t.obstacle = Some(o);
        let err = format!("{:#}", t.validate().unwrap_err());
        assert!(err.contains("obstacle overlaps the goal"), "{err}");
    }

    /// The reach limit is on the goal's nearest point, so a large goal whose centre lies
    /// beyond it is still a task.
    #[test]
    fn goal_reach_is_measured_to_the_nearest_point_of_the_circle() {
        let mut t = TaskSpec::builtin("fixed-zero-g").unwrap();
        let model = t.arm_model().unwrap();
        let (base, rest) = (model.base_center(), model.rest_length());
        // Along the built-in goal's direction, which the initial arm does not touch.
        let (dx, dy) = (t.goal.circle.x - base[0], t.goal.circle.y - base[1]);
        let norm = dx.hypot(dy);
        let place = |t: &mut TaskSpec, nearest_in_rest_lengths: f64| {
            let radius = rest;
            let centre = nearest_in_rest_lengths * rest + radius;
            t.goal.circle = CircleSpec { x: base[0] + dx / norm * centre, y: base[1] + dy / norm * centre, radius };
        };
        place(&mut t, 2.9);
        t.validate().unwrap();
        place(&mut t, 3.1);
        let err = format!("{:#}", t.validate().unwrap_err());
        assert!(err.contains("beyond the 3 rest lengths"), "{err}");
    }

    #[test]
    fn an_action_maps_its_rows_and_base_torques_onto_the_activation_vector() {
        let pattern: Vec<f64> = (0..10).map(|i| 0.05 * i as f64).collect();
        let action = ActionSpec {
            name: "probe".into(),
            ccw: 0.25,
            cw: 0.75,
            dorsal: Pattern::PerCompartment(pattern.clone()),
            transverse: Pattern::Uniform(0.5),
            ventral: Pattern::Uniform(1.0),
        };
        let a = action.activations(10).unwrap();
        assert_eq!((a.ccw(), a.cw()), (0.25, 0.75));
        for (i, &d) in pattern.iter().enumerate() {
            assert_eq!(a.dorsal(i + 1), Some(d), "compartment {}", i + 1);
            assert_eq!(a.transverse(i + 1), Some(0.5));
            assert_eq!(a.ventral(i + 1), Some(1.0));
        }
        for len in [9, 11] {
            let wrong = ActionSpec { dorsal: Pattern::PerCompartment(vec![0.5; len]), ..action.clone() };
            let err = format!("{:#}", wrong.activations(10).unwrap_err());
            assert!(err.contains(&format!("pattern has {len} values, the arm has 10 compartments")), "{err}");
        }
    }

    #[test]
    fn base_torque_and_damping_overrides_reach_the_simulator() {
        let mut t = TaskSpec::builtin("rotating-gravity").unwrap();
        t.arm.base_torque = Some(0.5);
        t.arm.base_damping = Some(2.0);
        let c = t.arm_config();
        assert_eq!((c.base.torque_coefficient, c.base.angular_damping), (0.5, 2.0));
        t.arm.base_torque = None;
        let preset = ArmConfig::preset(t.arm.preset, t.arm.base);
        let c = t.arm_config();
        assert_eq!((c.base.torque_coefficient, c.base.angular_damping), (preset.base.torque_coefficient, 2.0));
    }
}
