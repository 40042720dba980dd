//! One training sample from its seed (paper §III-C, Algorithm 2, with the training variant of the
//! failure): draw a failure condition, plan under it (or under the nominal limits with its locks),
//! time the path with minimum jerk onto the horizon, filter for validity, tighten the failed joints'
//! limits to what the trajectory used, and check the result with the validator against its own ξ.
//!
//! Everything is a function of `(config, task, seed)`: [`generate_sample`] regenerates any stored sample
//! alone.
//!
//! ## Scenes (optional)
//!
//! With `SampleConfig::scenes` set (`deft gen-data --scenes table,shelf`), each sample draws its own
//! scene: the scene seed is `derive_seed(seed, STREAM_DATA_SCENE, 0)`, the family the set's member at
//! `scene_seed mod n`, the scene `sampling::scene_families::draw_scene(family, scene_seed)`. The pair is
//! drawn free in it, the baseline plans in it, the validator checks against it, and the sample records
//! the family and scene seed ([`SceneRef`]; the shards' `scene_family` / `scene_seed` tensors). Without
//! scenes nothing of this runs and the rng streams are those of a scene-free run.

use crate::data::tighten::{TighteningConfig, tighten_to_trajectory};
use crate::sampling::scene_families::{Family, FamilySet, draw_scene};
use crate::sampling::{
    self, FailureCondition, FailureDistribution, PairConfig, PairError, derive_seed,
};
use deft_classical::{self as classical, CartesianConfig, ClassicalError, RrtConfig};
use deft_core::embodiment::Embodiment;
use deft_core::problem::{Problem, Task};
use deft_core::robot::{CollisionWorld, DOF, Joints, Robot};
use deft_core::trajectory::Trajectory;
use deft_core::trajectory::timing::TimingError;
use deft_core::validate::Validator;
use deft_planning::{BaselineConfig, BaselineError};
use rand::RngExt;
use serde::Serialize;
use std::sync::Arc;

/// `derive_seed` stream of a sample's scene.
pub const STREAM_DATA_SCENE: u64 = 0xDA7A_5CE0;

/// The scene a sample was drawn and planned in: its family and the seed it was drawn from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct SceneRef {
    pub family: Family,
    pub seed: u64,
}

impl SceneRef {
    /// The scene of sample `seed` when `families` is not empty.
    pub fn of_sample(families: FamilySet, seed: u64) -> Option<SceneRef> {
        let f = families.families();
        if f.is_empty() {
            return None;
        }
        let scene_seed = derive_seed(seed, STREAM_DATA_SCENE, 0);
        Some(SceneRef {
            family: f[(scene_seed % f.len() as u64) as usize],
            seed: scene_seed,
        })
    }

    /// The collision scene (drawn again from the family and seed).
    pub fn scene(&self) -> Result<deft_core::scene::Scene, Rejection> {
        deft_core::scene::Scene::try_from(&draw_scene(self.family, self.seed))
            .map_err(|e| Rejection::Invalid(format!("scene: {e}")))
    }

    /// `robot` in the scene of `scene` (the robot alone for `None`).
    pub fn world<'r>(
        robot: &'r Robot,
        scene: Option<&SceneRef>,
    ) -> Result<CollisionWorld<'r>, Rejection> {
        Ok(match scene {
            None => CollisionWorld::new(robot),
            Some(s) => CollisionWorld::with_scene(robot, Some(Arc::new(s.scene()?)), Vec::new()),
        })
    }
}

/// The paper's validity filter (§III-C, "Task Validity Filtering"), applied before the validator.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FilterConfig {
    /// Unconstrained: smallest TCP manipulability sqrt(det(J Jᵀ)) allowed at any waypoint. 0.001 cuts
    /// the ~2 % most singular uniform configurations (the median is 0.031).
    pub min_manipulability_unconstrained: f64,
    /// Constrained: the same, higher (pushing and wiping need dexterity); level poses have a median of
    /// 0.075 and a 1st percentile of 0.021.
    pub min_manipulability_constrained: f64,
    /// Unconstrained: the last waypoint must be the goal within this distance (max-norm, rad).
    pub goal_tolerance: f64,
    /// Constrained: largest change of TCP orientation from the start, ‖R_t − R_s‖_F.
    pub max_orientation_change: f64,
    /// Constrained: smallest path efficiency, TCP chord / TCP arc length.
    pub min_path_efficiency: f64,
}

impl Default for FilterConfig {
    fn default() -> Self {
        FilterConfig {
            min_manipulability_unconstrained: 0.001,
            min_manipulability_constrained: 0.01,
            goal_tolerance: 1e-3,
            max_orientation_change: 0.1,
            min_path_efficiency: 0.95,
        }
    }
}

/// Everything one sample depends on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SampleConfig {
    /// Waypoints per trajectory (T).
    pub horizon: usize,
    /// Seconds from the first to the last waypoint.
    pub duration: f64,
    /// Share of unconstrained problems drawn with an invalid straight joint-space segment.
    pub hard_share: f64,
    /// Probability of planning under the drawn failure (its reduced ranges and one-sided velocity
    /// directions) rather than under the nominal limits with only its locks. Tightening follows either.
    pub plan_under_drawn: f64,
    /// Largest corner blend of the minimum-jerk timing of an RRT path, rad (a cut corner leaves the
    /// collision-checked polyline by at most half of it).
    pub max_blend: f64,
    pub failure: FailureDistribution,
    pub tightening: TighteningConfig,
    pub pairs: PairConfig,
    pub filter: FilterConfig,
    pub rrt: RrtConfig,
    pub cartesian: CartesianConfig,
    /// Scene families a sample draws its scene from (empty: no scene; see the module documentation).
    #[serde(skip_serializing_if = "FamilySet::is_empty")]
    pub scenes: FamilySet,
}

impl Default for SampleConfig {
    fn default() -> Self {
        SampleConfig {
            horizon: 64,
            duration: 5.0,
            hard_share: DEFAULT_HARD_SHARE,
            plan_under_drawn: 0.5,
            max_blend: 0.2,
            failure: FailureDistribution::default(),
            tightening: TighteningConfig::default(),
            pairs: PairConfig::default(),
            filter: FilterConfig::default(),
            // Iterations only: a wall-time budget would make the output depend on the machine's load.
            rrt: RrtConfig {
                max_time: None,
                max_iterations: 5_000,
                ..RrtConfig::default()
            },
            cartesian: CartesianConfig::default(),
            scenes: FamilySet::default(),
        }
    }
}

/// Default share of unconstrained problems whose straight segment is invalid (see the README).
pub const DEFAULT_HARD_SHARE: f64 = 0.5;

/// A kept sample.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    pub task: Task,
    pub seed: u64,
    pub trajectory: Trajectory,
    /// The ξ stored with the trajectory (after tightening).
    pub embodiment: Embodiment,
    /// The ξ the trajectory was planned under.
    pub planned: Embodiment,
    pub condition: FailureCondition,
    /// Drawn as a hard problem (unconstrained only).
    pub hard: bool,
    /// Whether the straight joint-space segment from start to goal is invalid.
    pub straight_invalid: bool,
    pub start: Joints,
    pub goal: Joints,
    /// The scene it was drawn and planned in (`None`: the robot alone).
    pub scene: Option<SceneRef>,
}

/// Why a slot produced no sample.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Rejection {
    #[error("no start–goal pair: {0}")]
    Pair(#[from] PairError),
    #[error("planner: {0}")]
    Plan(#[from] ClassicalError),
    #[error("timing: {0}")]
    Timing(#[from] TimingError),
    #[error("filter: {what} = {value:.4} (limit {limit})")]
    Filter {
        what: &'static str,
        value: f64,
        limit: f64,
    },
    #[error("validator: {0}")]
    Invalid(String),
}

impl Rejection {
    /// A short key for the manifest's rejection histogram.
    pub fn key(&self) -> String {
        match self {
            Rejection::Pair(PairError::NoFreeConfiguration { .. }) => {
                "pair:no_free_configuration".into()
            }
            Rejection::Pair(PairError::NoHardPair { .. }) => "pair:no_hard_pair".into(),
            Rejection::Pair(PairError::ConstrainedInfeasible { .. }) => {
                "pair:constrained_infeasible".into()
            }
            Rejection::Plan(e) => format!(
                "plan:{}",
                match e {
                    ClassicalError::Exhausted { .. } => "exhausted",
                    ClassicalError::IkFailed { .. } => "ik_failed",
                    ClassicalError::Discontinuity { .. } => "discontinuity",
                    ClassicalError::PathCollision { .. } => "collision",
                    ClassicalError::GoalOffConstraint { .. } => "goal_off_constraint",
                    _ => "invalid_input",
                }
            ),
            Rejection::Timing(_) => "timing".into(),
            Rejection::Filter { what, .. } => format!("filter:{what}"),
            Rejection::Invalid(check) => format!("validator:{check}"),
        }
    }
}

/// The nominal limits with only the locks of `e`.
fn nominal_with_locks(robot: &Robot, e: &Embodiment) -> Embodiment {
    let mut n = Embodiment::nominal(&robot.limits);
    for j in 0..DOF {
        if e.is_locked(j) {
            n.q_min[j] = e.q_min[j];
            n.q_max[j] = e.q_max[j];
        }
    }
    n
}

/// Generate the sample of slot `seed` for `task`; the same arguments always give the same result.
/// A returned sample has passed the validity filter and the validator against its own ξ.
pub fn generate_sample(
    robot: &Robot,
    config: &SampleConfig,
    task: Task,
    seed: u64,
) -> Result<Sample, Rejection> {
    let sample = draft_sample(robot, config, task, seed)?.quantized()?;
    let problem = sample.problem(config.duration)?;
    let world = SceneRef::world(robot, sample.scene.as_ref())?;
    validate(world, &problem, &sample.trajectory)?;
    Ok(sample)
}

fn f32_round(q: &Joints) -> Joints {
    q.map(|v| v as f32 as f64)
}

impl Sample {
    /// The sample as the shards store it: positions, velocities and ξ rounded to f32 (start and goal
    /// are the first and last waypoints). The validator runs on this form, so that what is read back
    /// from a shard passes it.
    pub fn quantized(mut self) -> Result<Sample, Rejection> {
        let t = &self.trajectory;
        let positions: Vec<Joints> = t.positions.iter().map(f32_round).collect();
        let velocities = t
            .velocities
            .as_ref()
            .map(|v| v.iter().map(f32_round).collect::<Vec<_>>());
        self.trajectory = Trajectory::new(t.times.clone(), positions, velocities, None)
            .map_err(|e| Rejection::Invalid(format!("trajectory: {e}")))?;
        let e = &self.embodiment;
        self.embodiment = Embodiment {
            q_min: f32_round(&e.q_min),
            q_max: f32_round(&e.q_max),
            qd_min: f32_round(&e.qd_min),
            qd_max: f32_round(&e.qd_max),
        };
        self.start = self.trajectory.positions[0];
        self.goal = self.trajectory.positions[self.trajectory.len() - 1];
        Ok(self)
    }

    /// The problem the sample solves, with its own ξ.
    pub fn problem(&self, duration: f64) -> Result<Problem, Rejection> {
        Problem::new(self.start, self.goal, self.embodiment, self.task, duration)
            .map_err(|e| Rejection::Invalid(format!("problem: {e}")))
    }
}

/// [`generate_sample`] without the final validator run: draw, plan, time, filter, tighten.
pub fn draft_sample(
    robot: &Robot,
    config: &SampleConfig,
    task: Task,
    seed: u64,
) -> Result<Sample, Rejection> {
    let scene = SceneRef::of_sample(config.scenes, seed);
    let world = SceneRef::world(robot, scene.as_ref())?;
    let mut rng = sampling::rng(seed);
    let condition = sampling::sample_failure(&robot.limits, &config.failure, &mut rng);
    let planned = if rng.random_bool(config.plan_under_drawn) {
        condition.embodiment
    } else {
        nominal_with_locks(robot, &condition.embodiment)
    };
    let hard = task == Task::Unconstrained && rng.random_bool(config.hard_share);
    let planner_seed: u64 = rng.random();
    let (start, goal) = match task {
        Task::Unconstrained => {
            let pair = if hard {
                sampling::draw_hard_unconstrained_pair(&world, &planned, &mut rng, &config.pairs)?
            } else {
                sampling::draw_unconstrained_pair(&world, &planned, &mut rng, &config.pairs)?
            };
            (pair.start, pair.goal)
        }
        Task::Constrained => {
            let pair = sampling::draw_constrained_pair(&world, &planned, &mut rng, &config.pairs)?;
            (pair.start, pair.goal)
        }
    };
    // The data comes from exactly the evaluation baseline, run under the planning ξ.
    let problem = Problem::new(start, goal, planned, task, config.duration)
        .map_err(|e| Rejection::Invalid(format!("problem: {e}")))?;
    let baseline = BaselineConfig {
        rrt: RrtConfig {
            seed: planner_seed,
            ..config.rrt
        },
        cartesian: config.cartesian,
        waypoints: config.horizon,
        max_blend: config.max_blend,
    };
    let trajectory = match deft_planning::plan_baseline(&world, &problem, &baseline) {
        Ok(b) => b.trajectory,
        Err(BaselineError::Plan(e)) => return Err(e.into()),
        Err(BaselineError::Timing(e)) => return Err(e.into()),
    };
    filter(robot, &config.filter, task, &goal, &trajectory)?;
    let embodiment = tighten_to_trajectory(
        &robot.limits,
        &planned,
        &condition,
        &trajectory,
        &config.tightening,
        &mut rng,
    );
    let straight_invalid = !(world.is_free(&start)
        && world.is_free(&goal)
        && world.segment_interior_is_free(&start, &goal, classical::DEFAULT_RESOLUTION));
    Ok(Sample {
        task,
        seed,
        trajectory,
        embodiment,
        planned,
        condition,
        hard,
        straight_invalid,
        start,
        goal,
        scene,
    })
}

/// The validator against the sample's own ξ; the first failing check names the rejection.
fn validate(
    world: CollisionWorld<'_>,
    problem: &Problem,
    trajectory: &Trajectory,
) -> Result<(), Rejection> {
    let v = Validator::with_world(world, deft_core::validate::Tolerances::default())
        .map_err(|e| Rejection::Invalid(format!("tolerances: {e}")))?;
    match v.first_failure(problem, trajectory) {
        None => Ok(()),
        Some(check) => Err(Rejection::Invalid(check.name.name().to_string())),
    }
}

/// The paper's task validity filter.
pub fn filter(
    robot: &Robot,
    f: &FilterConfig,
    task: Task,
    goal: &Joints,
    t: &Trajectory,
) -> Result<(), Rejection> {
    let tcp = robot.tcp_link();
    let min_m = t
        .positions
        .iter()
        .map(|q| robot.manipulability(q, tcp))
        .fold(f64::INFINITY, f64::min);
    let limit = match task {
        Task::Unconstrained => f.min_manipulability_unconstrained,
        Task::Constrained => f.min_manipulability_constrained,
    };
    if min_m < limit {
        return Err(Rejection::Filter {
            what: "manipulability",
            value: min_m,
            limit,
        });
    }
    match task {
        Task::Unconstrained => {
            let last = t.positions[t.len() - 1];
            let miss = (0..DOF)
                .map(|j| (last[j] - goal[j]).abs())
                .fold(0.0, f64::max);
            if miss > f.goal_tolerance {
                return Err(Rejection::Filter {
                    what: "goal_reached",
                    value: miss,
                    limit: f.goal_tolerance,
                });
            }
        }
        Task::Constrained => {
            let poses: Vec<_> = t.positions.iter().map(|q| robot.tcp(q)).collect();
            let r0 = *poses[0].rotation.matrix();
            let turn = poses
                .iter()
                .map(|p| (p.rotation.matrix() - r0).norm())
                .fold(0.0, f64::max);
            if turn > f.max_orientation_change {
                return Err(Rejection::Filter {
                    what: "orientation_change",
                    value: turn,
                    limit: f.max_orientation_change,
                });
            }
            let arc: f64 = poses
                .windows(2)
                .map(|w| (w[1].translation.vector - w[0].translation.vector).norm())
                .sum();
            let chord =
                (poses[poses.len() - 1].translation.vector - poses[0].translation.vector).norm();
            let efficiency = if arc > 0.0 { chord / arc } else { 1.0 };
            if efficiency < f.min_path_efficiency {
                return Err(Rejection::Filter {
                    what: "path_efficiency",
                    value: efficiency,
                    limit: f.min_path_efficiency,
                });
            }
        }
    }
    Ok(())
}
