//! A gRPC client of a running `deft serve`: one Plan (joint 7 locked at its start angle), the answer's
//! planner, duration and validity printed. Exit status 0: a valid trajectory; 1: none; 2: the call
//! failed.
//!
//! ```sh
//! target/release/deft serve --listen 127.0.0.1:50051 &
//! cargo run --release --example plan_client -- http://127.0.0.1:50051
//! ```

use deft::service::pb;
use deft::service::pb::planner_client::PlannerClient;
use std::process::ExitCode;

const START: [f64; 7] = [0.0, -0.6, 0.0, -2.2, 0.0, 1.6, 0.785];
const GOAL: [f64; 7] = [0.8, -0.3, 0.2, -1.8, 0.1, 1.5, 0.785];

#[tokio::main(flavor = "current_thread")]
async fn main() -> ExitCode {
    let addr = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "http://127.0.0.1:50051".into());
    match plan(addr).await {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

/// Plan once; whether the answer is a valid trajectory.
async fn plan(addr: String) -> Result<bool, Box<dyn std::error::Error>> {
    let mut client = PlannerClient::connect(addr).await?;
    let problem = pb::Problem {
        start: START.to_vec(),
        goal: GOAL.to_vec(),
        failure: Some(pb::Failure {
            spec: Some(pb::failure::Spec::Joints(pb::JointFailures {
                failures: vec![pb::JointFailure {
                    joint: 6,
                    kind: Some(pb::joint_failure::Kind::LockedAngle(START[6])),
                }],
            })),
        }),
        task: pb::Task::Unconstrained as i32,
        max_duration: Some(10.0),
        ..Default::default()
    };
    let r = client
        .plan(pb::PlanRequest {
            problem: Some(problem),
            options: None,
        })
        .await?
        .into_inner();
    let found = r.status == pb::PlanStatus::Found as i32;
    let valid = r.report.as_ref().is_some_and(|v| v.passed);
    let duration = r
        .trajectory
        .as_ref()
        .and_then(|t| t.points.last())
        .map_or(0.0, |p| p.time_from_start);
    println!(
        "planner {} ({} samples), duration {duration:.3} s, valid {valid}",
        r.planner, r.samples_tried
    );
    Ok(found && valid)
}
