//! Tests of `convert.rs` (beside it: the file is at its size limit).

use super::*;
use crate::convert::FromProto;
use deft_core::{Problem, Robot};

static NO_SCENES: deft_core::scene::SceneStore = deft_core::scene::SceneStore::in_memory();

fn ctx(robot: &Robot) -> ProblemContext<'_> {
    ProblemContext {
        limits: &robot.limits,
        default_max_duration: 5.0,
        scenes: &NO_SCENES,
    }
}

fn problem() -> pb::Problem {
    pb::Problem {
        start: vec![0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.0],
        goal: vec![0.3, 0.2, 0.3, -1.5, 0.2, 2.0, 0.4],
        failure: None,
        task: pb::Task::Unconstrained as i32,
        max_duration: None,
        ..Default::default()
    }
}

fn fields(e: Violations) -> Vec<String> {
    e.into_iter().map(|v| v.field).collect()
}

#[test]
fn a_good_problem_converts_and_defaults_apply() {
    let r = Robot::panda().unwrap();
    let p = Problem::from_proto((problem(), ctx(&r))).unwrap();
    assert_eq!(p.max_duration, 5.0);
    assert_eq!(p.task, Task::Unconstrained);
    assert_eq!(p.embodiment, Embodiment::nominal(&r.limits));
}

#[test]
fn unset_options_refine_and_fall_back_and_explicit_false_is_kept() {
    let octx = || OptionsContext {
        max_steps: 100,
        default_samples: 8,
        max_samples: 64,
        default_scaling: deft_core::problem::Scaling::FULL,
    };
    // No options at all, and options without refine/fallback: the service's full planner.
    for o in [None, Some(pb::PlanOptions::default())] {
        let p = PlanOptions::try_from((o, octx())).unwrap();
        assert!(
            p.refine && p.fallback,
            "unset refine/fallback must default to true"
        );
        assert_eq!(p.samples, 8);
        assert_eq!(p.strategy, Strategy::Cascade, "unset strategy: the cascade");
    }
    let o = pb::PlanOptions {
        refine: Some(false),
        fallback: Some(false),
        ..Default::default()
    };
    let p = PlanOptions::try_from((Some(o), octx())).unwrap();
    assert!(!p.refine && !p.fallback);
}

#[test]
fn independent_errors_are_all_reported() {
    let r = Robot::panda().unwrap();
    let mut p = problem();
    p.start[2] = f64::NAN;
    p.goal.pop();
    p.task = 0;
    p.max_duration = Some(-1.0);
    let f = fields(Problem::from_proto((p, ctx(&r))).unwrap_err());
    assert_eq!(f, ["start[2]", "goal", "task", "max_duration"]);
}

#[test]
fn per_joint_failures_name_the_entry() {
    use pb::joint_failure::Kind;
    let r = Robot::panda().unwrap();
    let mut p = problem();
    p.failure = Some(pb::Failure {
        spec: Some(pb::failure::Spec::Joints(pb::JointFailures {
            failures: vec![
                pb::JointFailure {
                    joint: 3,
                    kind: Some(Kind::LockedAngle(-2.0)),
                },
                pb::JointFailure {
                    joint: 5,
                    kind: Some(Kind::VelocityRange(pb::Range { min: 0.2, max: 1.0 })),
                },
            ],
        })),
    });
    let f = fields(Problem::from_proto((p, ctx(&r))).unwrap_err());
    assert_eq!(f, ["failure.joints.failures[1].velocity_range.min"]);
}

#[test]
fn raw_xi_errors_name_the_index() {
    let r = Robot::panda().unwrap();
    let mut xi = Embodiment::nominal(&r.limits).to_xi().to_vec();
    xi[7 + 2] = xi[2] - 0.1; // q_max[2] below q_min[2]
    let f = pb::Failure {
        spec: Some(pb::failure::Spec::Xi(pb::Xi { values: xi })),
    };
    let e = Embodiment::from_proto((f, &r.limits)).unwrap_err();
    assert_eq!(fields(e), ["xi.values[2]"]);
}

#[test]
fn trajectories_round_trip() {
    let r = Robot::panda().unwrap();
    let t = Trajectory::from_positions(vec![[0.1; DOF], [0.2; DOF], [0.3; DOF]], 0.5)
        .unwrap()
        .with_derived_derivatives();
    let msg = trajectory_to_pb(&t, &r.joint_names);
    let back = Trajectory::from_proto((msg, r.joint_names.as_slice())).unwrap();
    assert_eq!(back, t);
}

#[test]
fn required_and_optional_messages_nest_their_violations() {
    let r = Robot::panda().unwrap();
    let conv = |p| Problem::from_proto((p, ctx(&r)));
    let mut v = Vec::new();
    assert!(required("problem", None::<pb::Problem>, conv, &mut v).is_none());
    assert_eq!(fields(v), ["problem"]);
    let mut v = Vec::new();
    let bad = pb::Problem {
        start: vec![0.0; 3],
        ..problem()
    };
    assert!(required("problem", Some(bad), conv, &mut v).is_none());
    assert_eq!(fields(v), ["problem.start"]);
    let mut v = Vec::new();
    assert!(required("problem", Some(problem()), conv, &mut v).is_some());
    assert_eq!(
        optional("problem", None::<pb::Problem>, conv, &mut v),
        Some(None)
    );
    assert!(v.is_empty());
}
