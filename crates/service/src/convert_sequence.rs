//! Proto ↔ domain conversion of sequences: the PlanSequence request into a
//! [`Sequence`] and options, its answer into the response, and the segments of a Validate request.

use super::convert::{attempt_to_pb, report_to_pb, trajectory_to_pb};
use super::convert_base::{FromProto, Violations, joints, nest};
use super::convert_goal::{goal, pose_goal_solution_to_pb};
use super::convert_problem::{MAX_DURATION_LIMIT, ProblemContext, task};
use super::error::Violation;
use super::options::{OptionsContext, RequestOptions};
use super::pb;
use deft_core::embodiment::Embodiment;
use deft_core::problem::{Problem, RANGE_TOL};
use deft_core::trajectory::Trajectory;
use deft_planning::sequence::{MAX_SEGMENTS, Segment, SegmentOutcome, Sequence, SequenceOutcome};
use deft_planning::{Goal, Timings};

fn seconds(field: &str, x: f64, zero_ok: bool, v: &mut Violations) -> f64 {
    let ok = x.is_finite() && x <= MAX_DURATION_LIMIT && (x > 0.0 || (zero_ok && x == 0.0));
    if !ok {
        let lo = if zero_ok { "[0" } else { "(0" };
        v.push(Violation::new(
            field,
            format!("is {x}, must be a number of seconds in {lo}, {MAX_DURATION_LIMIT}]"),
        ));
    }
    x
}

fn segment(
    s: pb::SequenceSegment,
    e: &Embodiment,
    default_max_duration: f64,
) -> Result<Segment, Violations> {
    let pb::SequenceSegment {
        goal: q_goal,
        pose_goal,
        task: task_value,
        max_duration,
        hold_seconds,
        attached,
    } = s;
    let mut v = Vec::new();
    let attached = super::convert_scene::attached(&attached)
        .map_err(|e| v.extend(e))
        .ok();
    let g = goal(&q_goal, pose_goal).map_err(|e| v.extend(e)).ok();
    if let Some(Goal::Joints(q)) = g
        && let Some((j, value, min, max)) = e.first_violation(&q, RANGE_TOL)
    {
        v.push(Violation::new(
            format!("goal[{j}]"),
            format!("= {value} is outside the failure's position range [{min}, {max}]"),
        ));
    }
    let t = task(task_value).map_err(|e| v.extend(nest("task")(e))).ok();
    let max_duration = seconds(
        "max_duration",
        max_duration.unwrap_or(default_max_duration),
        false,
        &mut v,
    );
    let hold_seconds = seconds("hold_seconds", hold_seconds, true, &mut v);
    match (g, t, attached) {
        (Some(goal), Some(task), Some(attached)) if v.is_empty() => Ok(Segment {
            goal,
            task,
            max_duration,
            hold_seconds,
            attached,
        }),
        _ => Err(v),
    }
}

/// A PlanSequence request: the sequence (start inside ξ, 1 to 64 segments, each goal and its attached
/// objects well formed, the scene through [`super::convert_scene::obstacles`]: `scene…`, `scene_id`)
/// and the options (as Plan's).
pub fn sequence_request(
    r: pb::PlanSequenceRequest,
    pctx: ProblemContext<'_>,
    octx: OptionsContext,
) -> Result<(Sequence, RequestOptions), Violations> {
    let pb::PlanSequenceRequest {
        start,
        failure,
        segments,
        options,
        scene,
        scene_id,
    } = r;
    let mut v = Vec::new();
    let obstacles = super::convert_scene::obstacles(pctx.scenes, scene.as_ref(), &scene_id, &[])
        .map_err(|e| v.extend(e))
        .ok();
    let start = joints("start", &start).map_err(|e| v.extend(e)).ok();
    let embodiment = match failure {
        None => Some(Embodiment::nominal(pctx.limits)),
        Some(f) => Embodiment::from_proto((f, pctx.limits))
            .map_err(|e| v.extend(nest("failure")(e)))
            .ok(),
    };
    if let (Some(s), Some(e)) = (start, embodiment)
        && let Err(err) = Problem::new(s, s, e, deft_core::Task::Unconstrained, 1.0)
    {
        v.push(Violation::new(err.field(), err.to_string()));
    }
    if segments.is_empty() || segments.len() > MAX_SEGMENTS {
        v.push(Violation::new(
            "segments",
            format!(
                "has {} entries, expected 1 to {MAX_SEGMENTS}",
                segments.len()
            ),
        ));
    }
    let mut list = Vec::with_capacity(segments.len());
    if let Some(e) = embodiment {
        for (i, s) in segments.into_iter().take(MAX_SEGMENTS).enumerate() {
            match segment(s, &e, pctx.default_max_duration) {
                Ok(s) => list.push(s),
                Err(err) => v.extend(nest(&format!("segments[{i}]"))(err)),
            }
        }
    }
    let options = RequestOptions::try_from((options, octx))
        .map_err(|e| v.extend(nest("options")(e)))
        .ok();
    match (start, embodiment, options, obstacles) {
        (Some(start), Some(embodiment), Some(o), Some(obstacles)) if v.is_empty() => Ok((
            Sequence {
                start,
                embodiment,
                obstacles,
                segments: list,
            },
            o,
        )),
        _ => Err(v),
    }
}

fn timings_to_pb(t: &Timings) -> pb::Timings {
    pb::Timings {
        queue_seconds: t.queue.as_secs_f64(),
        inference_seconds: t.inference.as_secs_f64(),
        postprocess_seconds: t.postprocess.as_secs_f64(),
        fallback_seconds: t.fallback.as_secs_f64(),
        total_seconds: t.total.as_secs_f64(),
    }
}

fn segment_to_pb(s: &SegmentOutcome) -> pb::SegmentResult {
    let o = s.outcome.as_ref();
    let mut timings = o.map(|o| timings_to_pb(&o.timings)).unwrap_or_default();
    timings.total_seconds = s.planning_time.as_secs_f64();
    pb::SegmentResult {
        status: if s.found {
            pb::PlanStatus::Found
        } else {
            pb::PlanStatus::NoValidTrajectory
        } as i32,
        planner: o.map(|o| o.planner.to_string()).unwrap_or_default(),
        report: o.and_then(|o| o.report.as_ref()).map(report_to_pb),
        timings: Some(timings),
        first_point: s.first_point as u32,
        last_point: s.last_point as u32,
        start_time: s.start_time,
        end_time: s.end_time,
        goal: s
            .resolved
            .map(|r| r.problem.goal.to_vec())
            .unwrap_or_default(),
        pose_goal_solution: s
            .resolved
            .and_then(|r| r.pose_solution)
            .as_ref()
            .map(pose_goal_solution_to_pb),
        message: s.message.clone().unwrap_or_default(),
        attempts: o
            .map(|o| o.attempts.iter().map(attempt_to_pb).collect())
            .unwrap_or_default(),
    }
}

/// A sequence's answer as the response message.
pub fn sequence_outcome_to_pb(
    out: SequenceOutcome,
    names: &[String],
    request_id: String,
    seed: u64,
) -> pb::PlanSequenceResponse {
    let SequenceOutcome {
        found,
        trajectory,
        segments,
        report,
        failed_segment,
        message,
        planning_time,
    } = out;
    pb::PlanSequenceResponse {
        status: if found {
            pb::PlanStatus::Found
        } else {
            pb::PlanStatus::NoValidTrajectory
        } as i32,
        trajectory: trajectory.as_ref().map(|t| trajectory_to_pb(t, names)),
        segments: segments.iter().map(segment_to_pb).collect(),
        report: report.as_ref().map(report_to_pb),
        failed_segment: failed_segment.map(|i| i as u32),
        message: message.unwrap_or_default(),
        planning_seconds: planning_time.as_secs_f64(),
        request_id,
        seed,
    }
}

/// A Validate segment: its problem, its span of the trajectory, and the objects it holds when it
/// names them (`None`: the problem's).
pub type ValidatePiece = (Problem, Trajectory, Option<Vec<deft_core::scene::Attached>>);

/// The segments of a Validate request: each span of points (in order, not overlapping, at least 2
/// points) from its first to its last point, times from 0, under the problem's ξ, with its attached
/// objects (fields relative to the request: `segments[1].last_point`, `segments[0].attached[0]…`).
pub fn validate_segments(
    segments: Vec<pb::ValidateSegment>,
    problem: &Problem,
    traj: &Trajectory,
) -> Result<Vec<ValidatePiece>, Violations> {
    if segments.len() > MAX_SEGMENTS {
        return Err(vec![Violation::new(
            "segments",
            format!("has {} entries, at most {MAX_SEGMENTS}", segments.len()),
        )]);
    }
    let mut v = Vec::new();
    let mut out = Vec::new();
    let mut previous_last = 0usize;
    for (i, s) in segments.into_iter().enumerate() {
        let pb::ValidateSegment {
            first_point,
            last_point,
            task: task_value,
            max_duration,
            attached,
        } = s;
        let (first, last) = (first_point as usize, last_point as usize);
        let field = |f: &str| format!("segments[{i}].{f}");
        let held = if attached.is_empty() {
            Some(None)
        } else {
            super::convert_scene::attached(&attached)
                .map_err(|e| v.extend(nest(&format!("segments[{i}]"))(e)))
                .ok()
                .map(Some)
        };
        if last >= traj.len() || first >= last {
            v.push(Violation::new(
                field("last_point"),
                format!(
                    "span [{first}, {last}] must have first_point < last_point < {} (the trajectory's points)",
                    traj.len()
                ),
            ));
            continue;
        }
        if i > 0 && first < previous_last {
            v.push(Violation::new(
                field("first_point"),
                format!("is {first}, before the previous segment's last point {previous_last}"),
            ));
        }
        previous_last = last;
        let t = task(task_value)
            .map_err(|e| v.extend(nest(&field("task"))(e)))
            .ok();
        let max_duration = seconds(
            &field("max_duration"),
            max_duration.unwrap_or(problem.max_duration),
            false,
            &mut v,
        );
        let (Some(t), Some(held)) = (t, held) else {
            continue;
        };
        let t0 = traj.times[first];
        let sub = |a: &Option<Vec<deft_core::Joints>>| a.as_ref().map(|a| a[first..=last].to_vec());
        let piece = Trajectory::new(
            traj.times[first..=last].iter().map(|x| x - t0).collect(),
            traj.positions[first..=last].to_vec(),
            sub(&traj.velocities),
            sub(&traj.accelerations),
        );
        let p = Problem::new(
            traj.positions[first],
            traj.positions[last],
            problem.embodiment,
            t,
            max_duration,
        );
        // Each segment is checked under the whole problem's scaling factors.
        let p = p.map(|p| Problem {
            scaling: problem.scaling,
            ..p
        });
        match (piece, p) {
            (Ok(piece), Ok(p)) => out.push((p, piece, held)),
            (Err(e), _) => v.push(Violation::new(field("first_point"), e.to_string())),
            (_, Err(e)) => v.push(Violation::new(field("last_point"), e.to_string())),
        }
    }
    if v.is_empty() { Ok(out) } else { Err(v) }
}
