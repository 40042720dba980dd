//! `deft fk`: joint angles in, flange and TCP poses out as JSON.

use deft_core::robot::MatrixPose;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    /// Seven joint angles in rad, comma or space separated (e.g. "0,-0.785,0,-2.356,0,1.571,0.785").
    #[arg(allow_hyphen_values = true)]
    pub q: String,
    /// Robot URDF (default: the embedded models/panda.urdf); its extras are read from <name>.robot.json.
    #[arg(long)]
    pub urdf: Option<std::path::PathBuf>,
}

#[derive(serde::Serialize)]
struct Output {
    q: deft_core::Joints,
    flange: MatrixPose,
    tcp: MatrixPose,
    manipulability_tcp: f64,
    in_self_collision: bool,
    /// Whether the real surfaces of a checked pair may touch (`self_surface` below 0; false without
    /// surface points: `--urdf`).
    in_surface_contact: bool,
    floor_clearance_m: f64,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let robot = super::load_robot(args.urdf.as_deref())?;
    let q = super::parse_joints("q", &args.q)?;
    if !robot.within_nominal(&q, 1e-9) {
        anyhow::bail!("q is outside the robot's nominal joint limits");
    }
    let out = Output {
        q,
        flange: MatrixPose::from(&robot.flange(&q)),
        tcp: MatrixPose::from(&robot.tcp(&q)),
        manipulability_tcp: robot.manipulability(&q, robot.tcp_link()),
        in_self_collision: robot.in_self_collision(&q),
        in_surface_contact: robot.in_surface_contact(&q),
        floor_clearance_m: robot.floor_clearance(&q).clearance,
    };
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(ExitCode::SUCCESS)
}
