//! The task as a reinforcement-learning environment: one decision interval of the simulator,
//! its reward, and whether it ended the episode.

use anyhow::{Result, ensure};
use gptd_core::InputScaling;

use crate::arm::{
    Activations, ArmModel, ArmState, Circle, ContactPart, SimError, StepOptions, StopCondition, Workspace,
};
use crate::task::TaskSpec;

/// Kernel input dimension: 22 nodes × (x, y, vx, vy) for the paper's 10-compartment arm.
pub const STATE_DIM: usize = 88;

/// A raw kernel input (the 88 node coordinates and velocities, pair-major).
pub type Features = [f64; STATE_DIM];

/// How a decision interval ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// The episode goes on.
    Running,
    /// The goal was reached `time` seconds into the interval (terminal).
    Goal {
        /// Seconds since the start of the interval.
        time: f64,
    },
    /// The obstacle was touched (terminal).
    Obstacle {
        /// Seconds since the start of the interval.
        time: f64,
    },
    /// The simulation failed; the state is the one the step started from. The episode ends,
    /// but a failure is not a task outcome: the lookahead never prefers a failing action
    /// while another one simulates ([`crate::lookahead`]), training ends the episode without
    /// learning from the failed transition (whatever the task's `timeout`), and evaluation
    /// counts it as a failed episode of full length.
    Failure(SimError),
}

impl Outcome {
    /// True if the episode ends here.
    pub fn is_terminal(&self) -> bool {
        !matches!(self, Outcome::Running)
    }
}

/// One simulated decision interval.
#[derive(Debug, Clone)]
pub struct Transition {
    /// The state after the interval (or at the contact that ended it).
    pub state: ArmState,
    /// The reward, energy penalty included.
    pub reward: f64,
    /// Muscle energy expended.
    pub energy: f64,
    /// How it ended.
    pub outcome: Outcome,
}

/// One interval of the random exploration run that makes the test states
/// ([`Environment::explore_step`]).
#[derive(Debug, Clone)]
pub enum Explored {
    /// The arm moved without touching the obstacle (the goal does not stop it).
    Moved(ArmState),
    /// The arm touched the obstacle during the interval.
    HitObstacle,
}

/// A task bound to its simulator and action table.
pub struct Environment {
    task: TaskSpec,
    model: ArmModel,
    actions: Vec<Activations>,
    circles: Vec<Circle>,
    options: StepOptions,
    scaling: InputScaling<f64, STATE_DIM>,
    fingerprint: u64,
}

impl Environment {
    /// Validates `task` (it may have been edited in code since it was parsed), builds its
    /// simulator and checks that it has the paper's 88-dimensional state.
    pub fn new(task: TaskSpec) -> Result<Environment> {
        task.validate()?;
        let model = task.arm_model()?;
        ensure!(
            4 * model.node_count() == STATE_DIM,
            "the learner expects a 10-compartment arm (88 state variables), this task has {} compartments",
            model.compartments()
        );
        let n = model.compartments();
        let actions = task.actions.iter().map(|a| a.activations(n)).collect::<Result<Vec<_>>>()?;
        let circles = task.circles();
        let mut stop_at = vec![StopCondition { circle: 0, part: task.goal.contact }];
        if task.obstacle.is_some() {
            stop_at.push(StopCondition { circle: 1, part: ContactPart::Any });
        }
        let [cx, cy] = model.base_center();
        let (ps, vs) = (task.features.position_scale, task.features.velocity_scale);
        let offset = std::array::from_fn(|i| match i % 4 {
            0 => cx,
            1 => cy,
            _ => 0.0,
        });
        let scale = std::array::from_fn(|i| if i % 4 < 2 { ps } else { vs });
        let scaling = InputScaling::new(offset, scale).map_err(|e| anyhow::anyhow!("feature scaling: {e}"))?;
        let fingerprint = task.fingerprint()?;
        Ok(Environment { task, model, actions, circles, options: StepOptions { stop_at }, scaling, fingerprint })
    }

    /// The task.
    pub fn task(&self) -> &TaskSpec {
        &self.task
    }

    /// The task's fingerprint ([`TaskSpec::fingerprint`]), which frozen models record.
    pub fn task_fingerprint(&self) -> u64 {
        self.fingerprint
    }

    /// Refuses a model's recorded task fingerprint (if it has one) that is not this task's.
    pub fn check_task_fingerprint(&self, recorded: Option<u64>) -> Result<()> {
        if let Some(recorded) = recorded {
            ensure!(
                recorded == self.fingerprint,
                "it records task fingerprint {recorded:016x}, but task `{}` as loaded here has {:016x}: it was trained \
                 on another problem (arm, goal, obstacle, rewards, timing, actions or input scaling, as written, differ)",
                self.task.name,
                self.fingerprint
            );
        }
        Ok(())
    }

    /// The simulator.
    pub fn model(&self) -> &ArmModel {
        &self.model
    }

    /// Number of actions.
    pub fn action_count(&self) -> usize {
        self.actions.len()
    }

    /// The goal (index 0) and obstacle circles.
    pub fn circles(&self) -> &[Circle] {
        &self.circles
    }

    /// The fixed kernel input scaling of this task.
    pub fn scaling(&self) -> InputScaling<f64, STATE_DIM> {
        self.scaling
    }

    /// A scratch workspace for [`Environment::step`].
    pub fn workspace(&self) -> Workspace {
        self.model.workspace()
    }

    /// The kernel input of a state.
    pub fn features(&self, state: &ArmState) -> Features {
        let mut x = [0.0; STATE_DIM];
        for (chunk, node) in x.chunks_exact_mut(4).zip(state.nodes()) {
            chunk.copy_from_slice(node);
        }
        x
    }

    /// True if the state already touches the goal (or the obstacle): such a state cannot start
    /// an episode meaningfully.
    pub fn in_contact(&self, state: &ArmState) -> bool {
        let nodes = state.nodes();
        let goal = match self.task.goal.contact {
            ContactPart::Any => crate::arm::contact::arm_touches(nodes, &self.circles[0]),
            ContactPart::Tip => crate::arm::contact::tip_touches(nodes, &self.circles[0]),
        };
        goal || self.circles.get(1).is_some_and(|o| crate::arm::contact::arm_touches(nodes, o))
    }

    /// Simulates `action` for one decision interval of the random run that makes the test
    /// states: the run may pass through the goal (it is not an episode), but not through the
    /// obstacle, since a state beyond the obstacle is not one the arm could reach in an
    /// episode; touching it is reported so that the run can restart. Failures are errors.
    pub fn explore_step(&self, state: &ArmState, action: usize, ws: &mut Workspace) -> Result<Explored, SimError> {
        let act = &self.actions[action % self.actions.len()];
        let options = match self.task.obstacle {
            Some(_) => StepOptions { stop_at: vec![StopCondition { circle: 1, part: ContactPart::Any }] },
            None => StepOptions::default(),
        };
        let report = self.model.step_with(state, act, &self.circles, &options, ws)?;
        Ok(if report.stopped.is_some() { Explored::HitObstacle } else { Explored::Moved(report.state) })
    }

    /// Simulates `action` (an index below [`Environment::action_count`]) from `state` for
    /// one decision interval.
    pub fn step(&self, state: &ArmState, action: usize, ws: &mut Workspace) -> Result<Transition> {
        let r = &self.task.rewards;
        let act = self.actions.get(action).ok_or_else(|| anyhow::anyhow!("action {action} out of range"))?;
        Ok(match self.model.step_with(state, act, &self.circles, &self.options, ws) {
            Ok(report) => {
                let penalty = r.energy_penalty * report.energy;
                let (outcome, base) = match report.stopped {
                    Some(stop) if stop.condition.circle == 0 => (Outcome::Goal { time: stop.time }, r.goal),
                    Some(stop) => (Outcome::Obstacle { time: stop.time }, r.obstacle),
                    None => (Outcome::Running, r.step),
                };
                Transition { state: report.state, reward: base - penalty, energy: report.energy, outcome }
            }
            Err(e) => Transition { state: state.clone(), reward: r.failure, energy: 0.0, outcome: Outcome::Failure(e) },
        })
    }
}

/// Where node `node` of the initial arm ends after one decision of some action, and how far
/// it moved: tests place goals and obstacles there.
#[cfg(test)]
pub(crate) struct Landing {
    pub node: usize,
    pub moved: f64,
    pub at: [f64; 4],
}

/// Each node's [`Landing`] after one decision of `action` from the initial state, the
/// farthest-moving first.
#[cfg(test)]
pub(crate) fn first_step_landings(env: &Environment, action: usize) -> Vec<Landing> {
    let start = env.model().initial_state();
    let step = env.step(&start, action, &mut env.workspace()).unwrap();
    let mut landings: Vec<Landing> = start
        .nodes()
        .iter()
        .zip(step.state.nodes())
        .enumerate()
        .map(|(node, (b, a))| Landing { node, moved: (a[0] - b[0]).hypot(a[1] - b[1]), at: *a })
        .collect();
    landings.sort_by(|a, b| b.moved.total_cmp(&a.moved));
    landings
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::task::{CircleSpec, TaskSpec};

    /// Task 1 with a small circle where one action's first decision moves a node farthest,
    /// as the goal or as the obstacle (the goal then elsewhere, where no first step reaches).
    fn env_with_circle(as_obstacle: bool, energy_penalty: f64) -> Environment {
        let mut task = TaskSpec::builtin("fixed-zero-g").unwrap();
        let plain = Environment::new(task.clone()).unwrap();
        let farthest = (0..plain.action_count())
            .flat_map(|a| first_step_landings(&plain, a))
            .min_by(|a, b| b.moved.total_cmp(&a.moved))
            .unwrap();
        let near = CircleSpec { x: farthest.at[0], y: farthest.at[1], radius: 0.1 * farthest.moved };
        if as_obstacle {
            task.obstacle = Some(near);
        } else {
            task.goal.circle = near;
        }
        task.rewards.energy_penalty = energy_penalty;
        Environment::new(task).unwrap()
    }

    /// Each action's transition from the initial state.
    fn first_steps(env: &Environment) -> Vec<Transition> {
        let mut ws = env.workspace();
        let start = env.model().initial_state();
        (0..env.action_count()).map(|a| env.step(&start, a, &mut ws).unwrap()).collect()
    }

    /// A model's recorded fingerprint must be this task's; the refusal names both and the task.
    #[test]
    fn a_model_of_another_task_is_refused_by_its_fingerprint() {
        let env = Environment::new(TaskSpec::builtin("fixed-zero-g").unwrap()).unwrap();
        let own = env.task_fingerprint();
        env.check_task_fingerprint(Some(own)).unwrap();
        env.check_task_fingerprint(None).unwrap();
        let err = env.check_task_fingerprint(Some(own ^ 1)).unwrap_err().to_string();
        let expected =
            format!("records task fingerprint {:016x}, but task `fixed-zero-g` as loaded here has {own:016x}", own ^ 1);
        assert!(err.contains(&expected), "{err}");
    }

    /// The paper's rewards: +10 on the goal and −2 on the obstacle (both ending the episode),
    /// −1 for any other step, each less the energy penalty times the interval's muscle energy.
    #[test]
    fn transitions_carry_the_task_rewards_less_the_energy_penalty() {
        for penalty in [0.0, 0.5] {
            for as_obstacle in [false, true] {
                let env = env_with_circle(as_obstacle, penalty);
                let r = env.task().rewards;
                let steps = first_steps(&env);
                let mut hits = 0;
                for t in &steps {
                    let base = match t.outcome {
                        Outcome::Goal { .. } => {
                            assert!(!as_obstacle);
                            hits += 1;
                            r.goal
                        }
                        Outcome::Obstacle { .. } => {
                            assert!(as_obstacle);
                            hits += 1;
                            r.obstacle
                        }
                        Outcome::Running => r.step,
                        Outcome::Failure(ref e) => panic!("{e}"),
                    };
                    assert!(t.energy >= 0.0);
                    assert_eq!(t.reward, base - penalty * t.energy);
                }
                assert!(hits > 0, "some action reaches the circle");
                assert!(steps.iter().any(|t| matches!(t.outcome, Outcome::Running)));
                assert!(steps.iter().any(|t| t.energy > 0.0), "muscle work costs energy");
            }
        }
        for name in crate::task::BUILTIN_TASKS {
            let r = TaskSpec::builtin(name).unwrap().rewards;
            assert_eq!((r.step, r.goal, r.obstacle), (-1.0, 10.0, -2.0), "{name}: the paper's rewards");
        }
    }

    #[test]
    fn kernel_inputs_are_positions_about_the_base_centre_and_velocities() {
        let env = Environment::new(TaskSpec::builtin("fixed-zero-g").unwrap()).unwrap();
        let [cx, cy] = env.model().base_center();
        assert_ne!(cx, cy, "a swap of x and y must show");
        let f = env.task().features;
        let scaling = env.scaling();
        for node in 0..STATE_DIM / 4 {
            let at = 4 * node;
            assert_eq!(scaling.offset[at..at + 4], [cx, cy, 0.0, 0.0], "node {node}");
            let (p, v) = (f.position_scale, f.velocity_scale);
            assert_eq!(scaling.scale[at..at + 4], [p, p, v, v], "node {node}");
        }
    }

    /// A failure is no outcome of the task: the step reports the state it started from, no
    /// energy, and the task's `failure` reward (not the step's).
    #[test]
    fn a_failing_simulation_ends_with_the_failure_reward_from_the_start_state() {
        let mut task = TaskSpec::builtin("fixed-zero-g").unwrap();
        task.rewards.failure = -7.0;
        let env = Environment::new(task).unwrap();
        let mut start = env.model().initial_state();
        start.nodes_mut()[2][3] = 1e200;
        let t = env.step(&start, 0, &mut env.workspace()).unwrap();
        assert!(matches!(t.outcome, Outcome::Failure(SimError::NonFinite { .. })), "{:?}", t.outcome);
        assert_eq!((t.reward, t.energy), (-7.0, 0.0));
        assert_eq!(t.state.nodes(), start.nodes());
    }

    /// Task 1 with a tip-contact goal and a small obstacle where some action's first
    /// decision moves a node far from the tip, and that action's transition into it.
    fn tip_goal_and_an_obstacle_off_the_tip() -> (Environment, Transition) {
        let mut task = TaskSpec::builtin("fixed-zero-g").unwrap();
        task.goal.contact = ContactPart::Tip;
        let plain = Environment::new(task.clone()).unwrap();
        let node_count = plain.model().node_count();
        // The last three pairs of nodes make up and neighbour the tip segment.
        let mut candidates: Vec<Landing> = (0..plain.action_count())
            .flat_map(|a| first_step_landings(&plain, a))
            .filter(|l| l.node < node_count - 6)
            .collect();
        candidates.sort_by(|a, b| b.moved.total_cmp(&a.moved));
        for l in candidates {
            let obstacle = CircleSpec { x: l.at[0], y: l.at[1], radius: 0.2 * l.moved };
            let mut with = task.clone();
            with.obstacle = Some(obstacle);
            // Circles that touch the initial arm or the goal are not tasks.
            let Ok(env) = Environment::new(with) else { continue };
            if let Some(hit) = first_steps(&env).into_iter().find(|t| matches!(t.outcome, Outcome::Obstacle { .. })) {
                assert!(!crate::arm::contact::tip_touches(hit.state.nodes(), &env.circles()[1]));
                return (env, hit);
            }
        }
        panic!("no first step reaches an obstacle placed off the tip");
    }

    /// The obstacle stops the arm wherever it touches, whatever part the goal asks for.
    #[test]
    fn the_obstacle_stops_any_part_of_the_arm_under_a_tip_goal() {
        let (env, hit) = tip_goal_and_an_obstacle_off_the_tip();
        assert_eq!(hit.reward, env.task().rewards.obstacle);
        assert!(env.in_contact(&hit.state), "a state touching the obstacle cannot start an episode");
        let start = env.model().initial_state();
        assert!(!env.in_contact(&start));
    }

    /// A tip-contact goal is touched by the tip only: over the middle of the arm it leaves
    /// the initial state free to start an episode.
    #[test]
    fn a_tip_goal_over_the_middle_of_the_arm_is_not_in_contact() {
        let mut task = TaskSpec::builtin("fixed-zero-g").unwrap();
        let start = Environment::new(task.clone()).unwrap().model().initial_state();
        let mid = start.nodes()[start.nodes().len() / 2];
        task.goal.circle = CircleSpec { x: mid[0], y: mid[1], radius: 0.05 };
        task.goal.contact = ContactPart::Tip;
        let env = Environment::new(task).unwrap();
        assert!(crate::arm::contact::arm_touches(start.nodes(), &env.circles()[0]));
        assert!(!env.in_contact(&start));
    }
}
