//! The scene benchmark (`deft eval scenes`): per family and scene, certified pairs
//! ([`super::scene_pairs`]), each planner of [`EvalPlanner`] on each pair through the
//! `planning::Planner` facade in the scene (`plan_in` with the scene's obstacles: every planner,
//! post-processing step and validation sees it), every answer validated in the scene at 5 s and 10 s
//! by the runner's rule ([`super::runner`]: DEFT plans within 10 s, timed jerk-limited time-optimal). One JSON line per trial ([`SceneTrial`]), scenes in order, trials in (pair, planner) order:
//! the file is a function of the seed and the options (planning times aside; `zero_times` writes 0).

use super::runner::{
    EvalError, eval_post_options, eval_runtime, facade_options_for, judge, request_time,
};
use super::scene_pairs::{self, DrawnScene, PairKind, ScenePair};
use super::trial::{EvalPlanner, FIXED_S, SCALED_S};
use crate::sampling::scene_families::Family;
use crate::sampling::{FailureDistribution, FailureType};
use deft_core::names::NameError;
use deft_core::problem::Task;
use deft_core::robot::Robot;
use deft_core::validate::{Tolerances, Validator};
use deft_planning::guide::WorldGuide;
use deft_planning::{PlanOptions, Planner};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::time::Instant;

/// `deft_guided`'s default largest move of a joint per waypoint and denoising step, rad: the
/// benchmark's small sweep (README, "Scene benchmark") found the scale saturated from 5 up (every step
/// hits this limit) and success rising with the limit: 0.05 → 0.1 → 0.2 → 0.4 rad gave 82, 86, 92, 95
/// of 100 sweep pairs.
pub const GUIDE_MAX_STEP: f64 = 0.4;

/// The `deft eval pairs` arm whose facade options a scene arm runs with.
fn facade_planner(p: EvalPlanner) -> EvalPlanner {
    match p {
        EvalPlanner::Deft | EvalPlanner::DeftGuided => EvalPlanner::DeftRefine,
        other => other,
    }
}

/// Where an arm comes in the scene benchmark's report order ([`EvalPlanner::SCENES`]).
fn scene_rank(p: EvalPlanner) -> usize {
    EvalPlanner::SCENES
        .iter()
        .position(|&q| q == p)
        .unwrap_or(EvalPlanner::SCENES.len())
}

/// Parse `deft,deft_guided,…` (or `all`) in report order, repeats dropped.
pub fn parse_scene_planners(s: &str) -> Result<Vec<EvalPlanner>, NameError> {
    if s.trim() == "all" {
        return Ok(EvalPlanner::SCENES.to_vec());
    }
    let mut v = Vec::new();
    for t in s.split(',').map(str::trim).filter(|t| !t.is_empty()) {
        let p = EvalPlanner::SCENES
            .into_iter()
            .find(|p| p.name() == t)
            .ok_or_else(|| {
                NameError::unknown(
                    "scene planner",
                    t,
                    format!(
                        "one of {}",
                        EvalPlanner::SCENES.map(|p| p.name()).join(", ")
                    ),
                )
            })?;
        v.push(p);
    }
    if v.is_empty() {
        return Err(NameError::NoneGiven { what: "planner" });
    }
    v.sort_by_key(|&p| scene_rank(p));
    v.dedup();
    Ok(v)
}

/// Parse `table,shelf` (or `all`) into families, in the order given, repeats dropped.
pub fn parse_families(s: &str) -> Result<Vec<Family>, NameError> {
    if s.trim() == "all" {
        return Ok(Family::ALL.to_vec());
    }
    let mut v: Vec<Family> = Vec::new();
    for t in s.split(',').map(str::trim).filter(|t| !t.is_empty()) {
        let f = Family::parse(t).ok_or_else(|| {
            NameError::unknown(
                "scene family",
                t,
                format!("one of {} or all", Family::ALL.map(|f| f.name()).join(", ")),
            )
        })?;
        if !v.contains(&f) {
            v.push(f);
        }
    }
    if v.is_empty() {
        return Err(NameError::NoneGiven { what: "family" });
    }
    Ok(v)
}

/// Options of a scene run.
#[derive(Debug, Clone)]
pub struct SceneEvalConfig {
    pub seed: u64,
    pub families: Vec<Family>,
    /// Scenes per family.
    pub scenes: usize,
    /// Pair slots per scene.
    pub pairs: usize,
    pub planners: Vec<EvalPlanner>,
    /// DEFT samples per request (`deft`, `deft_guided`, the cascade's DEFT stage).
    pub best_of: usize,
    /// [`WorldGuide`]'s scale for `deft_guided`.
    pub guide_scale: f64,
    /// [`WorldGuide`]'s largest move of a joint per waypoint and step, rad.
    pub guide_max_step: f64,
    pub distribution: FailureDistribution,
    /// Facade requests in flight at once.
    pub max_in_flight: usize,
    /// Write `planning_time_s` = 0 (byte-identical reruns).
    pub zero_times: bool,
}

impl Default for SceneEvalConfig {
    fn default() -> Self {
        SceneEvalConfig {
            seed: 1,
            families: Family::ALL.to_vec(),
            scenes: 8,
            pairs: 5,
            planners: EvalPlanner::SCENES.to_vec(),
            best_of: 8,
            guide_scale: WorldGuide::DEFAULT_SCALE,
            guide_max_step: GUIDE_MAX_STEP,
            distribution: FailureDistribution::default(),
            max_in_flight: 64,
            zero_times: false,
        }
    }
}

/// One line of a scene run's results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneTrial {
    pub family: Family,
    /// Scene index within the family.
    pub scene: usize,
    /// The seed `scene_families::draw_scene` drew it from.
    pub scene_seed: u64,
    /// Pair slot within the scene.
    pub pair: usize,
    /// The seed of the kept attempt (its failure and pair).
    pub seed: u64,
    pub kind: PairKind,
    pub planner: EvalPlanner,
    pub task: Task,
    pub failure_type: FailureType,
    pub k_failed: usize,
    pub locked: usize,
    /// Every kept pair is certified (`scene_pairs`); draws the slot took.
    pub attempts: usize,
    pub success_fixed: bool,
    pub success_scaled: bool,
    pub failed_checks_fixed: Vec<String>,
    pub failed_checks_scaled: Vec<String>,
    pub planning_time_s: f64,
    pub duration_s: Option<f64>,
    /// DEFT samples drawn (0: the cascade's classical stage answered; 1 for `classical_service`).
    pub samples: usize,
    /// Who answered: `deft`, `rrt_connect`, `cartesian`.
    pub answered_by: String,
    /// The endpoints' real-surface clearances to the scene, m (the check's distance).
    #[serde(default)]
    pub start_clearance_m: f64,
    #[serde(default)]
    pub goal_clearance_m: f64,
    /// Whether the covering spheres alone (the check before the exact one) would refuse an endpoint: a
    /// false refusal, as the exact check clears every kept endpoint.
    #[serde(default)]
    pub covering_refused: bool,
    /// The surface audit in the scene: the smallest real-surface distance to the scene over the
    /// validator's configurations of an answer valid at 10 s, capped at 0.05 (at least that; `None`:
    /// not valid at 10 s).
    #[serde(default)]
    pub answer_scene_clearance_m: Option<f64>,
}

/// What happened to one scene, for progress lines.
#[derive(Debug, Clone, Serialize)]
pub struct SceneDone {
    pub family: Family,
    pub scene: usize,
    pub pairs: usize,
    /// Slots given up (no certified draw).
    pub slots_given_up: usize,
    /// Successes at 10 s per planner on this scene.
    pub successes: Vec<(EvalPlanner, usize)>,
    pub draw_s: f64,
    pub plan_s: f64,
}

/// What a run did (the meta file's summary).
#[derive(Debug, Clone, Default, Serialize)]
pub struct SceneSummary {
    pub scenes: usize,
    pub pairs: usize,
    pub slots_given_up: usize,
    pub attempts: usize,
    pub trials: usize,
    pub wall_time_s: f64,
    /// Pairs an endpoint of which the covering spheres alone would refuse (each one a
    /// false refusal of the check before it; the exact check clears every kept endpoint).
    pub false_refusals: usize,
    /// Answers valid at 10 s whose real surface comes below 0 of the scene anywhere (the audit).
    pub touching_answers: usize,
    /// The smallest real-surface scene distance over the valid answers, m.
    pub min_answer_scene_clearance_m: Option<f64>,
}

/// A facade answer before judging.
struct Answer {
    pair: usize,
    planner: EvalPlanner,
    outcome: deft_planning::PlanOutcome,
}

/// The facade options of `p` on `pair`.
fn options(
    config: &SceneEvalConfig,
    robot: &Arc<Robot>,
    scene: &DrawnScene,
    p: EvalPlanner,
    pair: &ScenePair,
) -> PlanOptions {
    let samples = match p {
        EvalPlanner::ClassicalService => 1,
        _ => config.best_of,
    };
    let mut o = facade_options_for(samples, facade_planner(p), pair.seed, pair.kind.task());
    if p == EvalPlanner::DeftGuided {
        let mut g = WorldGuide::new(robot.clone())
            .with_obstacles(scene.obstacles.clone())
            .with_scale(config.guide_scale);
        g.max_step = config.guide_max_step;
        o.guide = Some(Arc::new(g));
    }
    o
}

/// Every planner on every pair of one scene, through the facade in the scene.
fn plan_scene(
    rt: &tokio::runtime::Runtime,
    config: &SceneEvalConfig,
    robot: &Arc<Robot>,
    deft: Option<&Planner>,
    classical: &Planner,
    scene: &DrawnScene,
    pairs: &[ScenePair],
) -> Result<Vec<Answer>, EvalError> {
    let sem = Arc::new(tokio::sync::Semaphore::new(config.max_in_flight.max(1)));
    rt.block_on(async {
        let mut set = tokio::task::JoinSet::new();
        for (i, pair) in pairs.iter().enumerate() {
            for &p in &config.planners {
                let planner = match p {
                    EvalPlanner::ClassicalService => classical.clone(),
                    _ => deft.cloned().ok_or(EvalError::NoModel(facade_planner(p)))?,
                };
                let opts = options(config, robot, scene, p, pair);
                let problem = pair.problem(SCALED_S)?;
                let obstacles = scene.obstacles.clone();
                let sem = sem.clone();
                let what = format!(
                    "{} scene {} pair {} {}",
                    scene.family.name(),
                    scene.index,
                    pair.index,
                    p.name()
                );
                set.spawn(async move {
                    let _permit = sem.acquire_owned().await;
                    let outcome = planner
                        .plan_in(problem, opts, obstacles)
                        .await
                        .map_err(|e| EvalError::Runtime(format!("{what}: {e}")))?;
                    Ok::<_, EvalError>(Answer {
                        pair: i,
                        planner: p,
                        outcome,
                    })
                });
            }
        }
        let mut out = Vec::new();
        while let Some(r) = set.join_next().await {
            out.push(r.map_err(|e| EvalError::Runtime(e.to_string()))??);
        }
        Ok(out)
    })
}

/// Run the scene benchmark; `sink` gets each scene's trials in order, `progress` each scene's line.
pub fn run(
    robot: &Arc<Robot>,
    config: &SceneEvalConfig,
    deft: Option<&Planner>,
    progress: &mut dyn FnMut(&SceneDone),
    sink: &mut dyn FnMut(&[SceneTrial]) -> Result<(), EvalError>,
) -> Result<SceneSummary, EvalError> {
    let started = Instant::now();
    if config.scenes == 0 || config.pairs == 0 {
        return Err(EvalError::Config(
            "scene-count and pairs must be at least 1".into(),
        ));
    }
    if config.planners.is_empty() || config.families.is_empty() {
        return Err(EvalError::Config("no planner or no family to run".into()));
    }
    if let Some(p) = config.planners.iter().find(|p| p.is_deft()) {
        if deft.is_none() {
            return Err(EvalError::NoModel(facade_planner(*p)));
        }
    }
    let post = eval_post_options();
    let deft = deft.map(|p| p.clone().with_post_options(post));
    let classical = Planner::new(robot.clone(), None).with_post_options(post);
    let rt = eval_runtime()?;
    let mut summary = SceneSummary::default();
    for &family in &config.families {
        for s in 0..config.scenes {
            let t0 = Instant::now();
            let scene = scene_pairs::draw(config.seed, family, s)?;
            let slots: Vec<Option<ScenePair>> = (0..config.pairs)
                .into_par_iter()
                .map(|i| scene_pairs::draw_pair(robot, &scene, i, &config.distribution))
                .collect();
            let given_up = slots.iter().filter(|p| p.is_none()).count();
            let pairs: Vec<ScenePair> = slots.into_iter().flatten().collect();
            let draw_s = t0.elapsed().as_secs_f64();
            let t1 = Instant::now();
            let answers = plan_scene(
                &rt,
                config,
                robot,
                deft.as_ref(),
                &classical,
                &scene,
                &pairs,
            )?;
            let (mut trials, endpoints) =
                judge_scene(robot, config, family, s, &scene, &pairs, &answers)?;
            trials.sort_by_key(|t| (t.pair, scene_rank(t.planner)));
            add_scene(&mut summary, &pairs, given_up, &trials, &endpoints);
            sink(&trials)?;
            progress(&SceneDone {
                family,
                scene: s,
                pairs: pairs.len(),
                slots_given_up: given_up,
                successes: config
                    .planners
                    .iter()
                    .map(|&p| {
                        let n = trials
                            .iter()
                            .filter(|t| t.planner == p && t.success_scaled)
                            .count();
                        (p, n)
                    })
                    .collect(),
                draw_s,
                plan_s: t1.elapsed().as_secs_f64(),
            });
        }
    }
    summary.wall_time_s = started.elapsed().as_secs_f64();
    Ok(summary)
}

/// Per endpoint pair of a scene: the start's and the goal's real-surface clearance to the scene, m,
/// and whether the covering spheres alone would refuse either.
type Endpoints = Vec<(f64, f64, bool)>;

/// One scene's answers judged in the scene at 5 s and 10 s (with the surface audit of each answer
/// valid at 10 s), as trials in completion order; the endpoints' clearances.
fn judge_scene(
    robot: &Arc<Robot>,
    config: &SceneEvalConfig,
    family: Family,
    s: usize,
    scene: &DrawnScene,
    pairs: &[ScenePair],
    answers: &[Answer],
) -> Result<(Vec<SceneTrial>, Endpoints), EvalError> {
    let world = deft_core::robot::CollisionWorld::with_obstacles(robot, &scene.obstacles);
    let covering = world.clone().covering_spheres_only();
    let endpoints: Vec<(f64, f64, bool)> = pairs
        .iter()
        .map(|p| {
            (
                scene_pairs::scene_clearance(&world, &p.start),
                scene_pairs::scene_clearance(&world, &p.goal),
                !(covering.is_free(&p.start) && covering.is_free(&p.goal)),
            )
        })
        .collect();
    let v = Validator::with_world(world.clone(), Tolerances::default())
        .map_err(|e| EvalError::Config(e.to_string()))?;
    let audit = |traj: &deft_core::trajectory::Trajectory| {
        let mut probe = world.probe();
        let mut best: Option<f64> = None;
        for q in v.swept_configurations(traj) {
            probe.set(&q);
            if let Some(c) = probe.closest_scene_below(best.unwrap_or(0.05), false) {
                best = Some(c.distance);
            }
        }
        best.or(Some(0.05))
    };
    let trials: Vec<SceneTrial> = answers
        .par_iter()
        .map(|a| {
            let pair = &pairs[a.pair];
            let p5 = pair.problem(FIXED_S)?;
            let p10 = pair.problem(SCALED_S)?;
            let j = judge(&v, &p5, &p10, a.outcome.trajectory.as_ref(), None);
            let (start_clearance_m, goal_clearance_m, covering_refused) = endpoints[a.pair];
            let answer_scene_clearance_m = match &a.outcome.trajectory {
                Some(t) if j.success_scaled => audit(t),
                _ => None,
            };
            let samples = match a.planner {
                EvalPlanner::ClassicalService => 1,
                EvalPlanner::DeftCascade => a.outcome.samples_tried,
                _ => config.best_of,
            };
            Ok(SceneTrial {
                family,
                scene: s,
                scene_seed: scene.seed,
                pair: pair.index,
                seed: pair.seed,
                kind: pair.kind,
                planner: a.planner,
                task: pair.kind.task(),
                failure_type: pair.failure.kind,
                k_failed: pair.failure.k(),
                locked: pair.failure.locked().len(),
                attempts: pair.attempts,
                success_fixed: j.success_fixed,
                success_scaled: j.success_scaled,
                failed_checks_fixed: j.failed_fixed,
                failed_checks_scaled: j.failed_scaled,
                planning_time_s: if config.zero_times {
                    0.0
                } else {
                    request_time(&a.outcome)
                },
                duration_s: j.duration,
                samples,
                answered_by: a.outcome.planner.as_str().to_string(),
                start_clearance_m,
                goal_clearance_m,
                covering_refused,
                answer_scene_clearance_m,
            })
        })
        .collect::<Result<_, EvalError>>()?;
    Ok((trials, endpoints))
}

/// One scene's pairs, given-up slots, trials and endpoints added to the run's summary.
fn add_scene(
    summary: &mut SceneSummary,
    pairs: &[ScenePair],
    given_up: usize,
    trials: &[SceneTrial],
    endpoints: &Endpoints,
) {
    summary.scenes += 1;
    summary.pairs += pairs.len();
    summary.slots_given_up += given_up;
    summary.attempts += pairs.iter().map(|p| p.attempts).sum::<usize>();
    summary.trials += trials.len();
    summary.false_refusals += endpoints.iter().filter(|e| e.2).count();
    for c in trials.iter().filter_map(|t| t.answer_scene_clearance_m) {
        summary.touching_answers += usize::from(c < 0.0);
        summary.min_answer_scene_clearance_m = Some(
            summary
                .min_answer_scene_clearance_m
                .map_or(c, |m: f64| m.min(c)),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lists_parse_in_order_and_name_the_bad_entry() {
        assert_eq!(
            parse_scene_planners("deft_cascade,deft,deft").unwrap(),
            [EvalPlanner::Deft, EvalPlanner::DeftCascade]
        );
        assert_eq!(parse_scene_planners("all").unwrap().len(), 4);
        assert!(
            parse_scene_planners("deft,rrt")
                .unwrap_err()
                .to_string()
                .contains("rrt")
        );
        assert_eq!(
            parse_families("wall,table,wall").unwrap(),
            [Family::Wall, Family::Table]
        );
        assert_eq!(parse_families("all").unwrap().len(), 6);
        assert!(
            parse_families("kitchen")
                .unwrap_err()
                .to_string()
                .contains("kitchen")
        );
    }

    #[test]
    fn classical_service_on_a_scene_solves_certified_pairs_and_writes_its_lines() {
        let robot = Arc::new(Robot::panda().unwrap());
        let config = SceneEvalConfig {
            families: vec![Family::Wall],
            scenes: 1,
            pairs: 2,
            planners: vec![EvalPlanner::ClassicalService],
            zero_times: true,
            ..SceneEvalConfig::default()
        };
        let mut lines = Vec::new();
        let mut done = Vec::new();
        let summary = run(
            &robot,
            &config,
            None,
            &mut |d| done.push(d.clone()),
            &mut |t| {
                lines.extend_from_slice(t);
                Ok(())
            },
        )
        .unwrap();
        assert_eq!(summary.pairs, 2);
        assert_eq!(lines.len(), 2);
        assert_eq!(done.len(), 1);
        assert_eq!(lines[0].kind, PairKind::Free);
        assert_eq!(lines[1].kind, PairKind::Hard);
        assert!(
            lines
                .iter()
                .all(|t| t.family == Family::Wall && t.attempts >= 1)
        );
        // A deft planner without a model is refused before anything runs.
        let with_deft = SceneEvalConfig {
            planners: vec![EvalPlanner::DeftGuided],
            ..config
        };
        let e = run(&robot, &with_deft, None, &mut |_| {}, &mut |_| Ok(())).unwrap_err();
        assert!(matches!(e, EvalError::NoModel(_)), "{e}");
    }
}
