//! Sequences of motions: each segment planned from where the last ended, at rest, with
//! the request's options ([`Planner::plan`], segment `i` with seed + i), the answers joined into one
//! trajectory with the segment boundaries marked, and the whole validated again.
//!
//! A segment's goal is resolved first ([`super::goal::resolve`]: a pose goal by IK); a segment whose
//! goal cannot be resolved or reached (an unreachable pose, a goal in collision) or whose plan finds
//! no valid trajectory ends the sequence: the answer keeps the segments before it and says which
//! one failed and why. A hold appends one point at the segment's goal `hold_seconds` later (at rest).
//! A segment whose goal is its start (e.g. "release": only a hold) plans nothing.
//!
//! The sequence has a scene ([`Sequence::obstacles`]) and each segment its own attached
//! objects ([`Segment::attached`]: what the TCP holds during that motion): a segment's goal is
//! resolved, its next line looked ahead and its motion planned among the scene and its attached
//! objects; the joined trajectory is validated again among the scene (the attached objects are each
//! segment's, checked by its own plan).

use super::goal::{Goal, GoalProblem, ResolvedGoal, resolve_preferring};
use super::{PlanError, PlanOptions, PlanOutcome, Planner};
use deft_classical::pose_goal;
use deft_classical::{CartesianConfig, cartesian};
use deft_core::embodiment::Embodiment;
use deft_core::problem::{Problem, Task};
use deft_core::robot::{CollisionWorld, Joints, Obstacles};
use deft_core::scene::Attached;
use deft_core::trajectory::Trajectory;
use deft_core::validate::{Report, Tolerances};
use std::time::{Duration, Instant};

/// Most segments of one sequence.
pub const MAX_SEGMENTS: usize = 64;

/// Pieces the first and last interval of each segment are cut into when joined.
pub const END_SUBDIVISIONS: usize = 8;

/// One motion of a sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    pub goal: Goal,
    pub task: Task,
    /// Seconds this motion may take.
    pub max_duration: f64,
    /// Seconds at rest at the goal afterwards.
    pub hold_seconds: f64,
    /// Objects held at the TCP during this motion (and its hold).
    pub attached: Vec<Attached>,
}

/// A sequence: the start, the failure, the scene and the motions.
#[derive(Debug, Clone, PartialEq)]
pub struct Sequence {
    pub start: Joints,
    pub embodiment: Embodiment,
    /// The scene every segment plans in (its attached objects, if any, are replaced by each
    /// segment's [`Segment::attached`]).
    pub obstacles: Obstacles,
    pub segments: Vec<Segment>,
}

impl Sequence {
    /// Segment `i`'s world: the scene and that segment's attached objects.
    pub fn segment_obstacles(&self, i: usize) -> Obstacles {
        self.obstacles
            .holding(self.segments.get(i).map_or(&[], |s| s.attached.as_slice()))
    }
}

/// What became of one segment.
#[derive(Debug, Clone)]
pub struct SegmentOutcome {
    /// The resolved problem (its goal: a pose goal's IK solution); `None` when the goal was refused.
    pub resolved: Option<ResolvedGoal>,
    /// The plan (`None`: refused goal, or a goal equal to the start).
    pub outcome: Option<PlanOutcome>,
    /// Whether the segment was planned with a valid trajectory (or needed none).
    pub found: bool,
    /// Index of its first and last point in the joined trajectory.
    pub first_point: usize,
    pub last_point: usize,
    pub start_time: f64,
    pub end_time: f64,
    /// Why it failed (`segments[i].pose_goal: ...`).
    pub message: Option<String>,
    pub planning_time: Duration,
}

/// A sequence's answer.
#[derive(Debug, Clone)]
pub struct SequenceOutcome {
    /// Every segment found and the joined trajectory valid.
    pub found: bool,
    /// The segments planned, joined (`None` when none produced points).
    pub trajectory: Option<Trajectory>,
    pub segments: Vec<SegmentOutcome>,
    /// The validator on the whole trajectory (unconstrained, start to last point).
    pub report: Option<Report>,
    pub failed_segment: Option<usize>,
    pub message: Option<String>,
    pub planning_time: Duration,
}

/// The problem the joined trajectory `t` of `seq` is validated against: unconstrained, from the start
/// to its last point, within every segment's `max_duration` and hold, under `opts`' scaling factors.
pub fn whole_problem(
    seq: &Sequence,
    t: &Trajectory,
    opts: &PlanOptions,
) -> Result<Problem, PlanError> {
    let budget: f64 = seq
        .segments
        .iter()
        .map(|s| s.max_duration + s.hold_seconds)
        .sum();
    let last = t.positions[t.len() - 1];
    let mut whole = Problem::new(seq.start, last, seq.embodiment, Task::Unconstrained, budget)
        .map_err(|e| PlanError::Internal(format!("the whole sequence's problem: {e}")))?;
    if let Some(s) = opts.scaling {
        whole.scaling = s;
    }
    Ok(whole)
}

/// Joined points of the segments planned so far.
#[derive(Default)]
struct Joined {
    times: Vec<f64>,
    positions: Vec<Joints>,
    velocities: Vec<Joints>,
    accelerations: Vec<Joints>,
    /// Whether every piece had velocities / accelerations.
    has_velocities: bool,
    has_accelerations: bool,
}

impl Joined {
    fn new(start: Joints) -> Joined {
        Joined {
            times: vec![0.0],
            positions: vec![start],
            velocities: vec![[0.0; 7]],
            accelerations: vec![[0.0; 7]],
            has_velocities: true,
            has_accelerations: true,
        }
    }

    fn end_time(&self) -> f64 {
        self.times.last().copied().unwrap_or(0.0)
    }

    /// Append `t` (its first point is the current last point: skipped), its first and last
    /// intervals subdivided ([`END_SUBDIVISIONS`], cubic Hermite on positions and velocities,
    /// accelerations linear). Why: inside a joined trajectory a segment's end is an interior point,
    /// where the validator compares the provided velocity (0, at rest) with the central difference
    /// of the samples; over a coarse last interval of a stop at full deceleration that difference is
    /// a·h/2 (up to 0.3 rad/s), over a subdivided one it is a·h/(2·m).
    fn push(&mut self, t: &Trajectory) {
        let t0 = self.end_time();
        self.has_velocities &= t.velocities.is_some();
        self.has_accelerations &= t.accelerations.is_some();
        let n = t.len();
        let fd = t.fd_velocities();
        let vel = |i: usize| match &t.velocities {
            Some(v) => v[i],
            // Without velocities: the one-sided difference into the point (0 at the ends).
            None if i == 0 || i + 1 == n => [0.0; 7],
            None => fd[i - 1],
        };
        let acc = |i: usize| t.accelerations.as_ref().map_or([0.0; 7], |a| a[i]);
        // A jerk-limited answer (positions, velocities and accelerations) starts and stops
        // with zero acceleration and its points already satisfy the central differences: joined as it
        // is, so that the controller's quintic through it stays the planned motion.
        let subdivide = t.velocities.is_none() || t.accelerations.is_none();
        for i in 1..n {
            if subdivide && (i == 1 || i + 1 == n) {
                let (h, v0, v1) = (t.times[i] - t.times[i - 1], vel(i - 1), vel(i));
                let (q0, q1, a0, a1) = (t.positions[i - 1], t.positions[i], acc(i - 1), acc(i));
                for k in 1..END_SUBDIVISIONS {
                    let s = k as f64 / END_SUBDIVISIONS as f64;
                    let (h00, h10, h01, h11) = (
                        2.0 * s * s * s - 3.0 * s * s + 1.0,
                        s * s * s - 2.0 * s * s + s,
                        -2.0 * s * s * s + 3.0 * s * s,
                        s * s * s - s * s,
                    );
                    let (d00, d10, d01, d11) = (
                        (6.0 * s * s - 6.0 * s) / h,
                        3.0 * s * s - 4.0 * s + 1.0,
                        (-6.0 * s * s + 6.0 * s) / h,
                        3.0 * s * s - 2.0 * s,
                    );
                    self.times.push(t0 + t.times[i - 1] + s * h);
                    self.positions.push(std::array::from_fn(|j| {
                        h00 * q0[j] + h10 * h * v0[j] + h01 * q1[j] + h11 * h * v1[j]
                    }));
                    self.velocities.push(std::array::from_fn(|j| {
                        d00 * q0[j] + d10 * v0[j] + d01 * q1[j] + d11 * v1[j]
                    }));
                    self.accelerations
                        .push(std::array::from_fn(|j| a0[j] + s * (a1[j] - a0[j])));
                }
            }
            self.times.push(t0 + t.times[i]);
            self.positions.push(t.positions[i]);
            self.velocities.push(vel(i));
            self.accelerations.push(acc(i));
        }
    }

    fn hold(&mut self, seconds: f64) {
        if seconds > 0.0
            && let Some(&q) = self.positions.last()
        {
            self.times.push(self.end_time() + seconds);
            self.positions.push(q);
            self.velocities.push([0.0; 7]);
            self.accelerations.push([0.0; 7]);
        }
    }

    fn trajectory(&self) -> Option<Trajectory> {
        Trajectory::new(
            self.times.clone(),
            self.positions.clone(),
            self.has_velocities.then(|| self.velocities.clone()),
            self.has_accelerations.then(|| self.accelerations.clone()),
        )
        .ok()
    }
}

/// Every joint goal checked before anything is planned, the way Plan checks its goal:
/// inside ξ (`segments[i].goal[j]`), free of self-collision, the floor and the segment's scene and
/// attached objects (`segments[i].goal`). A pose goal is checked when it is solved, in order. The
/// service calls it before [`plan_sequence`] (which, given such a goal, fails at that segment).
pub fn check_joint_goals(planner: &Planner, seq: &Sequence) -> Result<(), PlanError> {
    use deft_classical::{Endpoint, RANGE_TOL, check_configuration};
    for (i, s) in seq.segments.iter().enumerate() {
        let Goal::Joints(q) = s.goal else { continue };
        if let Some((joint, value, min, max)) = seq.embodiment.first_violation(&q, RANGE_TOL) {
            return Err(PlanError::Invalid {
                field: format!("segments[{i}].goal[{joint}]"),
                reason: format!("{value} rad is outside ξ's range [{min}, {max}] rad"),
            });
        }
        let obstacles = seq.segment_obstacles(i);
        check_configuration(planner.world(&obstacles), Endpoint::Goal, &q).map_err(|e| {
            PlanError::Invalid {
                field: format!("segments[{i}].goal"),
                reason: e.to_string(),
            }
        })?;
    }
    Ok(())
}

/// Plan a sequence (see the module documentation). Errors are the engine's or internal ones (and a
/// malformed sequence: no segment, too many); a segment that cannot be planned is an answer.
pub async fn plan_sequence(
    planner: &Planner,
    seq: &Sequence,
    opts: PlanOptions,
) -> Result<SequenceOutcome, PlanError> {
    let t0 = Instant::now();
    if seq.segments.is_empty() || seq.segments.len() > MAX_SEGMENTS {
        return Err(PlanError::Invalid {
            field: "segments".into(),
            reason: format!(
                "has {} entries, expected 1 to {MAX_SEGMENTS}",
                seq.segments.len()
            ),
        });
    }
    let tolerances = Tolerances::default();
    let mut joined = Joined::new(seq.start);
    let mut segments = Vec::with_capacity(seq.segments.len());
    let mut failed = None;
    let mut start = seq.start;
    for (i, s) in seq.segments.iter().enumerate() {
        let mut out = plan_segment(planner, seq, i, start, &opts, &tolerances, &mut joined).await?;
        if !out.found {
            failed = Some(i);
            segments.push(out);
            break;
        }
        out.last_point = joined.positions.len() - 1;
        out.end_time = joined.end_time();
        joined.hold(s.hold_seconds);
        start = out.resolved.map_or(start, |r| r.problem.goal);
        segments.push(out);
    }
    let trajectory = joined.trajectory();
    let report = match &trajectory {
        Some(t) => {
            let whole = whole_problem(seq, t, &opts)?;
            let v = planner.validator_in(None, &seq.obstacles.holding(&[]))?;
            Some(v.validate(&whole, t))
        }
        None => None,
    };
    let message = failed
        .and_then(|i| segments[i].message.clone())
        .or_else(|| {
            report
                .as_ref()
                .filter(|r| !r.valid)
                .and_then(|r| r.checks.iter().find(|c| !c.passed))
                .map(|c| format!("the joined trajectory fails {}", c.name))
        });
    Ok(SequenceOutcome {
        found: failed.is_none() && report.as_ref().is_some_and(|r| r.valid),
        trajectory,
        segments,
        report,
        failed_segment: failed,
        message,
        planning_time: t0.elapsed(),
    })
}

/// Segment `i` of `seq` from `start`: its goal resolved (looking ahead to the next segment's line),
/// its motion planned with seed + i among the scene and its attached objects, its trajectory appended
/// to `joined` when valid. A segment that cannot be planned is an answer (`found: false`, the
/// message); errors are the engine's or internal ones.
async fn plan_segment(
    planner: &Planner,
    seq: &Sequence,
    i: usize,
    start: Joints,
    opts: &PlanOptions,
    tolerances: &Tolerances,
    joined: &mut Joined,
) -> Result<SegmentOutcome, PlanError> {
    let s = &seq.segments[i];
    let ts = Instant::now();
    let first_point = joined.positions.len() - 1;
    let start_time = joined.end_time();
    let mut out = SegmentOutcome {
        resolved: None,
        outcome: None,
        found: false,
        first_point,
        last_point: first_point,
        start_time,
        end_time: start_time,
        message: None,
        planning_time: Duration::ZERO,
    };
    let gp = GoalProblem {
        start,
        goal: s.goal,
        embodiment: seq.embodiment,
        task: s.task,
        max_duration: s.max_duration,
    };
    // Look ahead: when the next motion follows a line to a pose, prefer a goal here from which
    // that line can be planned (IK continuation reaches its end, and the Cartesian planner
    // follows it there), among this pose goal's solutions, in the next segment's world.
    let next_line = seq.segments.get(i + 1).and_then(|n| match n.goal {
        Goal::Pose(g) if n.task == Task::Constrained => Some(g.pose.transform()),
        _ => None,
    });
    let obstacles = seq.segment_obstacles(i);
    let next_obstacles = seq.segment_obstacles(i + 1);
    let next_world = planner.world(&next_obstacles);
    let prefer =
        |q: &Joints| next_line.is_none_or(|t| line_plannable(&next_world, &seq.embodiment, q, &t));
    let resolved = resolve_blocking(planner, &obstacles, &gp, tolerances, prefer);
    let plan = match resolved {
        Ok(r) => {
            out.resolved = Some(r);
            if r.problem.goal == r.problem.start {
                Ok(None)
            } else {
                let o = PlanOptions {
                    seed: opts.seed.wrapping_add(i as u64),
                    ..opts.clone()
                };
                planner
                    .plan_in(r.problem, o, obstacles.clone())
                    .await
                    .map(Some)
            }
        }
        Err(e) => Err(e),
    };
    match plan {
        Ok(None) => out.found = true,
        Ok(Some(o)) => {
            out.found = o.found;
            if !o.found {
                out.message = Some(format!(
                    "segments[{i}]: no valid trajectory{}",
                    o.message
                        .as_deref()
                        .map(|m| format!(": {m}"))
                        .or_else(|| o
                            .report
                            .as_ref()
                            .and_then(|r| r.checks.iter().find(|c| !c.passed))
                            .map(|c| format!(" (first failed check: {})", c.name)))
                        .unwrap_or_default()
                ));
            } else if let Some(t) = &o.trajectory {
                joined.push(t);
            }
            out.outcome = Some(o);
        }
        Err(PlanError::Invalid { field, reason }) => {
            out.message = Some(format!("segments[{i}].{field}: {reason}"));
        }
        Err(e) => return Err(e),
    }
    out.planning_time = ts.elapsed();
    Ok(out)
}

/// Whether the constrained line from `q`'s TCP to `target` can be planned from `q` in `world`: IK
/// continuation reaches its end ([`pose_goal::follow_line`], the goal a constrained pose goal
/// resolves to) and the Cartesian planner follows the line to it (which refuses joint jumps that
/// continuation in 1 cm steps lets through, e.g. next to the J1/J3 alignment at J2 ≈ 0).
pub fn line_plannable(
    world: &CollisionWorld<'_>,
    e: &Embodiment,
    q: &Joints,
    target: &deft_core::robot::Transform,
) -> bool {
    let limited = pose_goal::directional(e, q);
    pose_goal::follow_line(world, &limited, q, target, 0.01)
        .is_some_and(|g| cartesian::plan(world, e, q, &g, &CartesianConfig::default()).is_ok())
}

/// [`resolve_preferring`] among `obstacles`, off the async workers where the runtime allows it (a
/// multi-thread runtime), inline otherwise (a few milliseconds of IK).
pub fn resolve_blocking(
    planner: &Planner,
    obstacles: &Obstacles,
    gp: &GoalProblem,
    tolerances: &Tolerances,
    prefer: impl Fn(&Joints) -> bool,
) -> Result<ResolvedGoal, PlanError> {
    let world = planner.world(obstacles);
    let run = || resolve_preferring(&world, gp, tolerances, prefer);
    match tokio::runtime::Handle::try_current() {
        Ok(h) if h.runtime_flavor() == tokio::runtime::RuntimeFlavor::MultiThread => {
            tokio::task::block_in_place(run)
        }
        _ => run(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deft_classical::pose_goal::PoseGoal;
    use deft_core::pose::Pose;
    use deft_core::robot::{READY, Robot};
    use std::sync::Arc;

    fn rt() -> tokio::runtime::Runtime {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap()
    }

    #[test]
    fn joins_segments_at_rest_and_stops_at_a_failing_one() {
        let robot = Arc::new(Robot::panda().unwrap());
        let planner = Planner::new(robot.clone(), None);
        let e = Embodiment::nominal(&robot.limits);
        let mut a = READY;
        a[0] = 0.6;
        let mut tcp = robot.tcp(&a);
        tcp.translation.x -= 0.1;
        let seg = |goal, task, hold| Segment {
            goal,
            task,
            max_duration: 5.0,
            hold_seconds: hold,
            attached: Vec::new(),
        };
        let pose = Goal::Pose(PoseGoal::new(Pose::from_transform(&tcp), 0.0, 0.0, false).unwrap());
        let seq = Sequence {
            start: READY,
            embodiment: e,
            obstacles: Obstacles::default(),
            segments: vec![
                seg(Goal::Joints(a), Task::Unconstrained, 0.5),
                seg(pose, Task::Constrained, 0.0),
                seg(Goal::Joints(READY), Task::Unconstrained, 0.0),
            ],
        };
        let out = rt()
            .block_on(plan_sequence(&planner, &seq, PlanOptions::default()))
            .unwrap();
        assert!(out.found, "{:?}", out.message);
        let t = out.trajectory.unwrap();
        assert_eq!(out.segments.len(), 3);
        assert_eq!(out.segments[0].first_point, 0);
        // The hold: one point at rest 0.5 s later, where segment 1 starts.
        let (s0, s1) = (&out.segments[0], &out.segments[1]);
        assert_eq!(s1.first_point, s0.last_point + 1);
        assert!((s1.start_time - s0.end_time - 0.5).abs() < 1e-12);
        assert_eq!(t.positions[s1.first_point], a);
        let reached = robot.tcp(&t.positions[s1.last_point]);
        assert!((reached.translation.vector - tcp.translation.vector).norm() < 1e-3);
        assert_eq!(out.segments[2].last_point, t.len() - 1);
        assert_eq!(t.positions[t.len() - 1], READY);
        assert!(out.report.unwrap().valid);
        // A middle segment whose pose is out of reach: the first segment is kept.
        let far = Pose::new([2.0, 0.0, 0.5], [1.0, 0.0, 0.0, 0.0]).unwrap();
        let mut bad = seq.clone();
        bad.segments[1] = seg(
            Goal::Pose(PoseGoal::new(far, 0.0, 0.0, false).unwrap()),
            Task::Unconstrained,
            0.0,
        );
        let out = rt()
            .block_on(plan_sequence(&planner, &bad, PlanOptions::default()))
            .unwrap();
        assert!(!out.found);
        assert_eq!(out.failed_segment, Some(1));
        assert_eq!(out.segments.len(), 2);
        let m = out.message.unwrap();
        assert!(
            m.starts_with("segments[1].pose_goal: ") && m.contains("out of reach"),
            "{m}"
        );
        assert_eq!(out.trajectory.unwrap().positions.last(), Some(&a));
    }
}
