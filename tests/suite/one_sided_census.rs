//! How many generated training samples drive a joint against its one-sided velocity range:
//! `DEFT_CENSUS_SLOTS` slots per task (default 2 000) through [`deft::data::generate_sample`]
//! with the default configuration and global seed 0, the same slots `deft gen-data --seed 0` draws.
//! A sample counts when a joint whose planning range is one-sided (a bound of 0) moves the forbidden
//! way faster than the validator's numeric slack (1e-6 rad/s). Ignored by default (a census, not a
//! check): `cargo test --release --test one_sided_census -- --ignored --nocapture`.

use deft::data::{SampleConfig, generate_sample};
use deft::sampling::derive_seed;
use deft::{Robot, Task};

#[test]
#[ignore]
fn census_of_samples_against_a_one_sided_range() {
    let robot = Robot::panda().unwrap();
    let config = SampleConfig::default();
    let slots: u64 = std::env::var("DEFT_CENSUS_SLOTS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2_000);
    for task in [Task::Unconstrained, Task::Constrained] {
        let (mut accepted, mut one_sided, mut against) = (0usize, 0usize, 0usize);
        let mut worst = 0.0f64;
        for slot in 0..slots {
            let seed = derive_seed(0, task.index() as u64, slot);
            let Ok(s) = generate_sample(&robot, &config, task, seed) else {
                continue;
            };
            accepted += 1;
            let e = &s.planned;
            let sided: Vec<usize> = (0..7)
                .filter(|&j| e.qd_min[j] >= 0.0 || e.qd_max[j] <= 0.0)
                .collect();
            if sided.is_empty() {
                continue;
            }
            one_sided += 1;
            let mut bad = 0.0f64;
            for v in s.trajectory.fd_velocities() {
                for &j in &sided {
                    if e.qd_min[j] >= 0.0 {
                        bad = bad.max(-v[j]);
                    }
                    if e.qd_max[j] <= 0.0 {
                        bad = bad.max(v[j]);
                    }
                }
            }
            if bad > 1e-6 {
                against += 1;
                worst = worst.max(bad);
            }
        }
        println!(
            "census {}: {slots} slots, {accepted} samples, {one_sided} planned with a one-sided joint, {against} move against it (> 1e-6 rad/s), worst {worst:.4} rad/s",
            task.name()
        );
    }
}
