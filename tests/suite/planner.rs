//! The request-level planner: DEFT samples through the real engine (tiny fixture model), post-processed
//! and validated, falling back to the classical planner; classical planners alone; input errors.

use deft::classical::{ClassicalPlanner, IkConfig, ik};
use deft::diffusion::{Engine, EngineConfig, ModelCard, OrtDenoiser, OrtOptions, Sampler};
use deft::planning::{BaselineConfig, plan_baseline};
use deft::planning::{PlanError, PlanOptions, PlannedBy, Planner, PlannerKind, Strategy};
use deft::robot::READY;
use deft::validate::Validator;
use deft::{Embodiment, JointFailure, Problem, Robot, Task};
use std::path::Path;
use std::sync::Arc;

fn planner(with_model: bool) -> Planner {
    let robot = Arc::new(Robot::panda().unwrap());
    let engine = with_model.then(|| {
        let card = ModelCard::load(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny-denoiser.json"),
            &robot,
        )
        .unwrap();
        let d = OrtDenoiser::load(&card, &OrtOptions::default()).unwrap();
        Engine::start(
            Box::new(d),
            Sampler::from_card(&card, Some(5), None).unwrap(),
            EngineConfig::default(),
        )
        .unwrap()
    });
    Planner::new(robot, engine)
}

const START: [f64; 7] = deft::robot::READY;

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

#[test]
fn deft_first_validates_the_samples_and_the_fallback_answers_when_none_is_valid() {
    let p = planner(true);
    let robot = Robot::panda().unwrap();
    let e = Embodiment::from_failures(
        &[JointFailure::VelocityScale {
            joint: 0,
            factor: 0.3,
        }],
        &robot.limits,
    )
    .unwrap();
    let goal = [0.9, -0.4, 0.3, -2.0, 0.2, 1.9, 0.5];
    let problem = Problem::new(START, goal, e, Task::Unconstrained, 5.0).unwrap();
    let rt = rt();
    // Without fallback: the untrained tiny model's samples, each post-processed and validated.
    let o = rt
        .block_on(p.plan(
            problem,
            PlanOptions {
                samples: 4,
                seed: 3,
                fallback: false,
                strategy: Strategy::DeftFirst,
                ..Default::default()
            },
        ))
        .unwrap();
    assert_eq!(o.planner, PlannedBy::Deft);
    assert_eq!(o.samples_tried, 4);
    let t = o
        .trajectory
        .as_ref()
        .expect("the best attempt is returned even when invalid");
    let report = o.report.as_ref().unwrap();
    assert_eq!(report.valid, o.found);
    // Whatever the model produced, endpoints and ξ hold by construction.
    assert_eq!(t.positions[0], START);
    assert_eq!(*t.positions.last().unwrap(), goal);
    assert!(t.positions.iter().all(|q| e.contains(q, 1e-9)));
    assert!(o.timings.inference > std::time::Duration::ZERO);
    // With fallback, a result is found (RRT-Connect solves this easy problem) and it is valid.
    let o = rt
        .block_on(p.plan(
            problem,
            PlanOptions {
                samples: 4,
                seed: 3,
                fallback: true,
                strategy: Strategy::DeftFirst,
                ..Default::default()
            },
        ))
        .unwrap();
    assert!(o.found, "{:?}", o.report.map(|r| r.summary()));
    let report = Validator::new(&robot).validate(&problem, o.trajectory.as_ref().unwrap());
    assert!(report.valid, "{}", report.summary());
    if o.planner != PlannedBy::Deft {
        assert_eq!(
            o.planner,
            PlannedBy::Classical(ClassicalPlanner::RrtConnect)
        );
        assert!(o.timings.fallback > std::time::Duration::ZERO);
    }
}

#[test]
fn classical_planners_work_without_a_model() {
    let p = planner(false);
    let robot = Robot::panda().unwrap();
    let rt = rt();
    let e = Embodiment::nominal(&robot.limits);
    let goal = [1.2, -0.2, -0.4, -1.8, 0.3, 2.2, 0.1];
    let problem = Problem::new(START, goal, e, Task::Unconstrained, 5.0).unwrap();
    let o = rt
        .block_on(p.plan(problem, PlanOptions::default()))
        .unwrap();
    assert_eq!(
        o.planner,
        PlannedBy::Classical(ClassicalPlanner::RrtConnect)
    );
    assert!(o.found);
    // Constrained: a level pose moved along the table (joints 1 and 7 together keep the yaw).
    let mut goal = START;
    goal[0] = 0.3;
    goal[6] += 0.3;
    let problem = Problem::new(START, goal, e, Task::Constrained, 5.0).unwrap();
    let o = rt
        .block_on(p.plan(
            problem,
            PlanOptions {
                planner: PlannerKind::Classical(ClassicalPlanner::Cartesian),
                ..Default::default()
            },
        ))
        .unwrap();
    assert_eq!(o.planner, PlannedBy::Classical(ClassicalPlanner::Cartesian));
    assert!(
        o.found,
        "{:?} {:?}",
        o.message,
        o.report.map(|r| r.summary())
    );
    // DEFT asked for without a model: unavailable, not a panic.
    let err = rt
        .block_on(p.plan(
            problem,
            PlanOptions {
                planner: PlannerKind::Deft,
                ..Default::default()
            },
        ))
        .unwrap_err();
    assert!(matches!(err, PlanError::Unavailable(_)), "{err}");
}

#[test]
fn a_start_in_self_collision_is_the_callers_error() {
    let p = planner(false);
    let robot = Robot::panda().unwrap();
    let start = [0.0, 0.0, 0.0, -3.0, 0.0, 0.2, 0.0];
    assert!(robot.in_self_collision(&start));
    let problem = Problem::new(
        start,
        START,
        Embodiment::nominal(&robot.limits),
        Task::Unconstrained,
        5.0,
    )
    .unwrap();
    let err = rt()
        .block_on(p.plan(problem, PlanOptions::default()))
        .unwrap_err();
    match err {
        PlanError::Invalid { field, reason } => {
            assert_eq!(field, "start");
            assert!(reason.contains("self-collision"), "{reason}");
        }
        other => panic!("{other}"),
    }
}

/// Evaluation pair (seed 1, condition 39, pair 8, unconstrained): the time-optimal timing of the RRT
/// path cut a corner through the floor on its blends, so the fallback answered with the 10 s
/// minimum-jerk stretch, which fails a 5 s deadline. Post-processing now tightens the blends until the
/// timing is collision free.
#[test]
fn a_timing_whose_blends_cut_through_the_floor_is_tightened() {
    use deft::planning::postprocess::PostOptions;
    let robot = Robot::panda().unwrap();
    let (problem, seed) = evaluation_pair(&robot, 39, 8, 10.0);
    assert_eq!(problem.task, Task::Unconstrained);
    let p = planner(false).with_post_options(PostOptions::default());
    let out = rt()
        .block_on(p.plan(
            problem,
            PlanOptions {
                samples: 1,
                seed,
                planner: PlannerKind::Classical(ClassicalPlanner::RrtConnect),
                ..PlanOptions::default()
            },
        ))
        .unwrap();
    assert!(out.found, "{:?}", out.message);
    let t = out.trajectory.unwrap();
    assert!(
        t.duration() <= 5.0,
        "answered with a {:.2} s trajectory",
        t.duration()
    );
    let mut p5 = problem;
    p5.max_duration = 5.0;
    assert!(Validator::new(&robot).validate(&p5, &t).valid);
}

/// A failed joint can leave the exact line out of reach by a few millimetres: the Cartesian planner's
/// own 1 mm gives up, the service's `CARTESIAN_POSITION_TOLERANCE` answers, and the answer is valid
/// (the quick evaluation's condition 6, pair 3).
#[test]
fn the_service_answers_a_line_a_failed_joint_misses_by_millimetres() {
    use deft::classical::{CartesianConfig, ClassicalError, cartesian};
    use deft::planning::CARTESIAN_POSITION_TOLERANCE;
    let robot = Robot::panda().unwrap();
    let (problem, seed) = evaluation_pair(&robot, 6, 3, 5.0);
    assert_eq!(problem.task, Task::Constrained);
    let strict = cartesian::plan(
        &robot,
        &problem.embodiment,
        &problem.start,
        &problem.goal,
        &CartesianConfig::default(),
    );
    match strict {
        Err(ClassicalError::IkFailed { position_error, .. }) => assert!(
            position_error > 1e-3 && position_error <= CARTESIAN_POSITION_TOLERANCE,
            "{position_error}"
        ),
        other => panic!("expected the 1 mm planner to miss the line: {other:?}"),
    }
    let out = rt()
        .block_on(planner(false).plan(
            problem,
            PlanOptions {
                seed,
                planner: PlannerKind::Classical(ClassicalPlanner::Cartesian),
                ..PlanOptions::default()
            },
        ))
        .unwrap();
    assert!(out.found, "{:?}", out.message);
    let t = out.trajectory.unwrap();
    assert!(Validator::new(&robot).validate(&problem, &t).valid);
}

/// Pair `index` of condition `condition` of the quick evaluation's draws (seed 1, 10 pairs per
/// condition) as a problem with `max_duration`, and the pair's seed.
fn evaluation_pair(
    robot: &Robot,
    condition: usize,
    index: usize,
    max_duration: f64,
) -> (Problem, u64) {
    use deft::eval::draw::{draw_condition, draw_pairs};
    use deft::sampling::{FailureDistribution, PairConfig};
    let c = draw_condition(&robot.limits, &FailureDistribution::default(), 1, condition);
    let drawn = draw_pairs(robot, &c, 10, &PairConfig::default());
    let pair = drawn.pairs.iter().find(|p| p.index == index).unwrap();
    let problem = Problem::new(
        pair.start,
        pair.goal,
        *c.embodiment(),
        pair.task,
        max_duration,
    )
    .unwrap();
    (problem, pair.seed)
}

fn easy_problem(robot: &Robot) -> Problem {
    let e = Embodiment::nominal(&robot.limits);
    let goal = [0.9, -0.4, 0.3, -2.0, 0.2, 1.9, 0.5];
    Problem::new(START, goal, e, Task::Unconstrained, 5.0).unwrap()
}

#[test]
fn the_cascade_answers_with_the_classical_planner_when_it_is_valid() {
    let p = planner(true);
    let robot = Robot::panda().unwrap();
    let problem = easy_problem(&robot);
    let o = rt()
        .block_on(p.plan(
            problem,
            PlanOptions {
                samples: 4,
                seed: 3,
                ..Default::default()
            },
        ))
        .unwrap();
    assert_eq!(o.strategy, Some(Strategy::Cascade));
    assert!(o.found);
    assert_eq!(
        o.planner,
        PlannedBy::Classical(ClassicalPlanner::RrtConnect)
    );
    // The model never ran.
    assert_eq!(o.samples_tried, 0);
    assert_eq!(o.attempts.len(), 1);
    let a = &o.attempts[0];
    assert_eq!(
        (a.planner, a.valid, a.reason.as_deref()),
        (
            PlannedBy::Classical(ClassicalPlanner::RrtConnect),
            true,
            None
        )
    );
    assert_eq!(a.duration, o.trajectory.as_ref().map(|t| t.duration()));
    assert!(a.planning_time > std::time::Duration::ZERO);
    assert_eq!(o.timings.inference, std::time::Duration::ZERO);
}

#[test]
fn the_cascade_runs_one_deft_round_when_the_classical_answer_is_invalid() {
    let p = planner(true);
    let robot = Robot::panda().unwrap();
    // Constrained, but the goal is not on the start's plane: the Cartesian answer cannot be valid,
    // while the motion itself fits in 5 s, so DEFT runs.
    let mut problem = easy_problem(&robot);
    problem.task = Task::Constrained;
    let o = rt()
        .block_on(p.plan(
            problem,
            PlanOptions {
                samples: 5,
                seed: 3,
                ..Default::default()
            },
        ))
        .unwrap();
    assert!(!o.found);
    let planners: Vec<_> = o.attempts.iter().map(|a| a.planner).collect();
    assert_eq!(
        planners,
        [
            PlannedBy::Classical(ClassicalPlanner::Cartesian),
            PlannedBy::Deft
        ]
    );
    assert!(o.attempts.iter().all(|a| !a.valid && a.reason.is_some()));
    // One round of CASCADE_SAMPLES of the 5 asked for.
    assert_eq!(deft::planning::strategy::CASCADE_SAMPLES, 2);
    assert_eq!((o.attempts[1].samples, o.samples_tried), (2, 2));
    // Exactly the first 2 samples of the request's seed: DEFT first's answer with 2 samples.
    let d = rt()
        .block_on(p.plan(
            problem,
            PlanOptions {
                samples: 2,
                seed: 3,
                strategy: Strategy::DeftFirst,
                fallback: false,
                ..Default::default()
            },
        ))
        .unwrap();
    assert_eq!(o.attempts[1].duration, d.trajectory.map(|t| t.duration()));
    assert_eq!(
        o.attempts[1].reason,
        d.report
            .and_then(|r| r.failures().next().map(|c| c.name.name().to_string()))
    );
    assert_eq!(o.valid_samples, 0);
    // The returned answer is the better one by the selection rule: no attempt has fewer failures.
    let failed = o.report.as_ref().unwrap().failures().count();
    assert!(failed > 0);
    assert!(o.timings.inference > std::time::Duration::ZERO);
    assert!(o.timings.fallback > std::time::Duration::ZERO);
}

#[test]
fn the_cascade_skips_deft_when_no_trajectory_can_arrive_in_time() {
    let p = planner(true);
    let robot = Robot::panda().unwrap();
    let mut problem = easy_problem(&robot);
    // Far too short for this motion at any speed the limits allow.
    problem.max_duration = 0.3;
    let o = rt()
        .block_on(p.plan(
            problem,
            PlanOptions {
                samples: 5,
                seed: 3,
                ..Default::default()
            },
        ))
        .unwrap();
    assert!(!o.found);
    let planners: Vec<_> = o.attempts.iter().map(|a| a.planner).collect();
    assert_eq!(
        planners,
        [PlannedBy::Classical(ClassicalPlanner::RrtConnect)]
    );
    assert_eq!(
        (o.samples_tried, o.timings.inference),
        (0, std::time::Duration::ZERO)
    );
    let message = o.message.unwrap_or_default();
    assert!(
        message.contains("no trajectory reaches the goal in time"),
        "{message}"
    );
    // DEFT first still runs the model (the skip is the cascade's policy).
    let d = rt()
        .block_on(p.plan(
            problem,
            PlanOptions {
                samples: 2,
                seed: 3,
                strategy: Strategy::DeftFirst,
                ..Default::default()
            },
        ))
        .unwrap();
    assert_eq!(d.samples_tried, 2);
}

#[test]
fn best_runs_every_planner_and_returns_the_shortest_valid_answer() {
    let p = planner(true);
    let robot = Robot::panda().unwrap();
    let problem = easy_problem(&robot);
    let o = rt()
        .block_on(p.plan(
            problem,
            PlanOptions {
                samples: 4,
                seed: 3,
                strategy: Strategy::Best,
                ..Default::default()
            },
        ))
        .unwrap();
    assert_eq!(o.strategy, Some(Strategy::Best));
    assert!(o.found);
    let planners: Vec<_> = o.attempts.iter().map(|a| a.planner).collect();
    assert_eq!(
        planners,
        [
            PlannedBy::Classical(ClassicalPlanner::RrtConnect),
            PlannedBy::Deft,
            PlannedBy::Classical(ClassicalPlanner::Cartesian)
        ]
    );
    let d = o.trajectory.as_ref().unwrap().duration();
    let shortest = o
        .attempts
        .iter()
        .filter(|a| a.valid)
        .filter_map(|a| a.duration)
        .fold(f64::INFINITY, f64::min);
    assert_eq!(d, shortest);
    // (Two planners may time the same straight path alike: the answer is one of those attempts.)
    assert!(
        o.attempts
            .iter()
            .any(|a| a.duration == Some(d) && a.planner == o.planner),
        "{:?}",
        o.attempts
    );
    // A named planner runs alone, with no strategy.
    let o = rt()
        .block_on(p.plan(
            problem,
            PlanOptions {
                planner: PlannerKind::Classical(ClassicalPlanner::RrtConnect),
                strategy: Strategy::Best,
                ..Default::default()
            },
        ))
        .unwrap();
    assert_eq!(o.strategy, None);
    assert_eq!(o.attempts.len(), 1);
}

#[test]
fn per_request_steps_reach_the_engine() {
    let p = planner(true);
    let robot = Robot::panda().unwrap();
    let problem = easy_problem(&robot);
    let run = |steps| {
        rt().block_on(p.plan(
            problem,
            PlanOptions {
                samples: 2,
                seed: 11,
                steps,
                planner: PlannerKind::Deft,
                fallback: false,
                ..Default::default()
            },
        ))
    };
    // The engine runs 5 steps; 5 given is the same as unset; other steps run (the samples
    // themselves are compared in tests/suite/engine.rs: post-processing may straighten them alike).
    let base = run(None).unwrap().trajectory.unwrap();
    assert_eq!(run(Some(5)).unwrap().trajectory.unwrap(), base);
    for k in [2, 50] {
        let o = run(Some(k)).unwrap();
        assert_eq!(o.samples_tried, 2, "steps {k}");
    }
    // Out of range: the engine's error.
    let err = run(Some(101)).unwrap_err();
    assert!(err.to_string().contains("steps"), "{err}");
}

/// A box in the way of the base turning 1.6 rad from READY: the straight segment drives the hand
/// through it.
fn boxed_in(robot: &Robot) -> (Problem, deft::robot::Obstacles) {
    use deft::pose::Pose;
    use deft::scene::{CollisionObject, Scene, Shape};
    let mut goal = START;
    goal[0] += 1.6;
    let mid = robot
        .tcp(&deft::robot::lerp(&START, &goal, 0.5))
        .translation
        .vector;
    let scene = Scene::new(
        vec![CollisionObject {
            id: "crate".into(),
            pose: Pose::new([mid.x, mid.y, mid.z], [0.0, 0.0, 0.0, 1.0]).unwrap(),
            shape: Shape::Box {
                size: [0.12, 0.12, 0.12],
            },
        }],
        0.01,
    )
    .unwrap();
    let obstacles = deft::robot::Obstacles::new(Some(Arc::new(scene)), vec![]);
    let problem = Problem::nominal(robot, START, goal, Task::Unconstrained, 5.0).unwrap();
    (problem, obstacles)
}

#[test]
fn rrt_connect_goes_around_a_box_on_the_straight_segment() {
    use deft::classical::{RrtConfig, path_collision, rrt_connect};
    use deft::robot::CollisionWorld;
    let robot = Robot::panda().unwrap();
    let (p, obstacles) = boxed_in(&robot);
    let world = CollisionWorld::with_obstacles(&robot, &obstacles);
    assert!(world.is_free(&p.start) && world.is_free(&p.goal));
    assert!(!world.segment_is_free(&p.start, &p.goal, 0.05));
    // Without the scene the direct segment is the answer; with it, a detour.
    let bare = rrt_connect::plan(
        &robot,
        &p.embodiment,
        &p.start,
        &p.goal,
        &RrtConfig::default(),
    )
    .unwrap();
    assert_eq!(bare.path.len(), 2);
    let plan = rrt_connect::plan(
        &world,
        &p.embodiment,
        &p.start,
        &p.goal,
        &RrtConfig::default(),
    )
    .unwrap();
    assert!(!plan.stats.direct && plan.path.len() > 2);
    assert_eq!(path_collision(&world, &plan.path, 0.05), None);
    assert_eq!(plan.path[0], p.start);
    assert_eq!(plan.path[plan.path.len() - 1], p.goal);
}

#[test]
fn the_facade_plans_around_the_scene_and_refuses_a_start_inside_it() {
    use deft::validate::CheckKind;
    let robot = Robot::panda().unwrap();
    let (problem, obstacles) = boxed_in(&robot);
    for (with_model, strategy) in [(false, Strategy::Cascade), (true, Strategy::DeftFirst)] {
        let p = planner(with_model);
        let o = rt()
            .block_on(p.plan_in(
                problem,
                PlanOptions {
                    samples: 2,
                    strategy,
                    ..Default::default()
                },
                obstacles.clone(),
            ))
            .unwrap();
        assert!(o.found, "{strategy:?}: {:?}", o.message);
        let report = o.report.unwrap();
        assert!(
            report.passed(CheckKind::SceneCollision),
            "{}",
            report.summary()
        );
        // An independent validator in the same world agrees; the robot alone would not have needed
        // the detour.
        let t = o.trajectory.unwrap();
        let v = p.validator_in(None, &obstacles).unwrap();
        assert!(v.validate(&problem, &t).valid);
        assert!(p.validator(None).unwrap().validate(&problem, &t).valid);
    }
    // A goal inside the box: the caller's error, naming the link and the object.
    let inside = robot.tcp(&problem.goal).translation.vector;
    let scene = deft::scene::Scene::new(
        vec![deft::scene::CollisionObject {
            id: "post".into(),
            pose: deft::pose::Pose::new([inside.x, inside.y, inside.z], [0.0, 0.0, 0.0, 1.0])
                .unwrap(),
            shape: deft::scene::Shape::Sphere { radius: 0.05 },
        }],
        0.0,
    )
    .unwrap();
    let obstacles = deft::robot::Obstacles::new(Some(Arc::new(scene)), vec![]);
    let err = rt()
        .block_on(planner(false).plan_in(problem, PlanOptions::default(), obstacles))
        .unwrap_err();
    match err {
        PlanError::Invalid { field, reason } => {
            assert_eq!(field, "goal");
            assert!(
                reason.contains("object `post`") && reason.contains("panda_"),
                "{reason}"
            );
        }
        other => panic!("{other}"),
    }
}

/// The EVALUATION.md §6 baseline (`planning::plan_baseline`) on two easy problems: RRT-Connect around
/// an obstacle of the arm itself, the Cartesian planner on a level line; both answers valid.
#[test]
fn baseline_plans_pass_the_validator_on_easy_problems() {
    use deft::validate::Validator;
    let r = Robot::panda().unwrap();
    let e = Embodiment::nominal(&r.limits);
    let v = Validator::new(&r);
    // Unconstrained: a detour is needed (the straight segment collides).
    let pair = deft::sampling::draw_hard_unconstrained_pair(
        &r,
        &e,
        &mut deft::sampling::rng(4),
        &Default::default(),
    )
    .unwrap();
    let (s, g) = (pair.start, pair.goal);
    let p = Problem::new(s, g, e, Task::Unconstrained, 5.0).unwrap();
    assert!(!r.motion_is_collision_free(&s, &g, 0.05));
    let b = plan_baseline(&r, &p, &BaselineConfig::default()).unwrap();
    assert_eq!(b.planner, ClassicalPlanner::RrtConnect);
    assert!(b.path.len() > 2);
    assert_eq!(b.trajectory.len(), 64);
    let report = v.validate(&p, &b.trajectory);
    assert!(report.valid, "{}", report.summary());
    // Constrained: 20 cm along y at the ready pose's height.
    let t = r.tcp(&READY);
    let q = t.translation.vector;
    let goal = ik::solve_level(
        &r,
        &e,
        [q.x, q.y + 0.2, q.z],
        0.0,
        &READY,
        &IkConfig::default(),
    )
    .unwrap()
    .q;
    let p = Problem::new(READY, goal, e, Task::Constrained, 5.0).unwrap();
    let b = plan_baseline(&r, &p, &BaselineConfig::default()).unwrap();
    assert_eq!(b.planner, ClassicalPlanner::Cartesian);
    let report = v.validate(&p, &b.trajectory);
    assert!(report.valid, "{}", report.summary());
}
