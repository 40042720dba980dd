//! Subcommand implementations of the `deft` binary (each in its own file).

pub mod bench_engine;
pub mod bench_plan;
pub mod bench_timing;
pub mod client;
pub mod eval;
pub mod eval_scenes;
pub mod eval_tasks;
pub mod fk;
pub mod gen_data;
pub mod healthcheck;
pub mod loadgen;
pub mod plan;
pub mod scene;
pub mod serve;
pub mod validate;

/// Exit status for bad input (a message on stderr names the field and the reason).
pub const EXIT_BAD_INPUT: u8 = 2;

/// Parse a comma- or space-separated list of 7 joint values.
pub fn parse_joints(field: &str, s: &str) -> anyhow::Result<deft::Joints> {
    let v: Vec<f64> = s
        .split(|c: char| c == ',' || c.is_whitespace())
        .filter(|t| !t.is_empty())
        .map(|t| {
            t.parse::<f64>()
                .map_err(|e| anyhow::anyhow!("{field}: `{t}` is not a number: {e}"))
        })
        .collect::<Result<_, _>>()?;
    let q: deft::Joints = v
        .as_slice()
        .try_into()
        .map_err(|_| anyhow::anyhow!("{field}: {} values, expected {}", v.len(), deft::DOF))?;
    if let Some((j, x)) = q.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        anyhow::bail!("{field}[{j}] is {x}, not a finite number");
    }
    Ok(q)
}

/// Load the robot: the embedded model, or `--urdf` with its extras beside it (`<name>.robot.json`).
pub fn load_robot(urdf: Option<&std::path::Path>) -> anyhow::Result<deft::Robot> {
    Ok(match urdf {
        None => deft::Robot::panda()?,
        Some(p) => {
            let extras = p.with_extension("robot.json");
            deft::Robot::from_files(p, &extras)?
        }
    })
}
