//! The checks the classical planners share: a problem's endpoints under ξ, the direction each joint may
//! move in, and collision checks of straight segments and polylines at the validator's resolution.

use super::error::{ClassicalError, Endpoint};
use deft_core::embodiment::Embodiment;
use deft_core::problem::{check_directions, check_endpoints};
use deft_core::robot::{CollisionWorld, DOF, Joints};

pub use deft_core::problem::RANGE_TOL;

/// The default edge-checking resolution (max-norm, rad): EVALUATION.md §2 checks at most 0.05 rad apart.
pub const DEFAULT_RESOLUTION: f64 = 0.05;

/// Direction a joint may move in (from its velocity range): one-sided ranges allow one way only.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    Free,
    /// qd_min = 0: the joint may only increase.
    Up,
    /// qd_max = 0: the joint may only decrease.
    Down,
    /// qd_min = qd_max = 0: the joint cannot move.
    Still,
}

/// The direction each joint may move in under ξ.
pub fn directions(e: &Embodiment) -> [Direction; DOF] {
    std::array::from_fn(|j| match (e.qd_min[j] >= 0.0, e.qd_max[j] <= 0.0) {
        (true, true) => Direction::Still,
        (true, false) => Direction::Up,
        (false, true) => Direction::Down,
        (false, false) => Direction::Free,
    })
}

/// Check a problem for the planners: ξ valid, no locked joint moving, start and goal finite and
/// inside ξ and the goal reachable under one-sided velocity ranges (the problem's own checks,
/// [`deft_core::problem::check_endpoints`] and [`deft_core::problem::check_directions`], their error
/// wrapped), and collision free (self, floor, the world's scene and attached objects). `world`: a
/// [`CollisionWorld`] or a bare `&Robot` (no scene).
pub fn check_problem<'r>(
    world: impl Into<CollisionWorld<'r>>,
    e: &Embodiment,
    start: &Joints,
    goal: &Joints,
) -> Result<(), ClassicalError> {
    let world = world.into();
    let robot = world.robot();
    e.validate(&robot.limits)?;
    for j in 0..DOF {
        // A non-finite value is the endpoint check's to name.
        let finite = start[j].is_finite() && goal[j].is_finite();
        if finite && e.is_locked(j) && (start[j] - goal[j]).abs() > RANGE_TOL {
            return Err(ClassicalError::LockedJointMoves {
                joint: j,
                angle: e.q_min[j],
                start: start[j],
                goal: goal[j],
            });
        }
    }
    check_endpoints(start, goal, e)?;
    check_directions(start, goal, e)?;
    for (which, q) in [(Endpoint::Start, start), (Endpoint::Goal, goal)] {
        check_configuration(&world, which, q)?;
    }
    Ok(())
}

/// Self-collision, floor and scene check of one endpoint, with the contact in the error.
pub fn check_configuration<'r>(
    world: impl Into<CollisionWorld<'r>>,
    which: Endpoint,
    q: &Joints,
) -> Result<(), ClassicalError> {
    let world = world.into();
    // A free configuration passes (the same verdict as the clearance's below: `Clearance::is_free`),
    // without its full distances: those are computed only to name what a refused one touches.
    if world.is_free(q) {
        return Ok(());
    }
    let robot = world.robot();
    let c = world.clearance(q);
    if c.floor.clearance < 0.0 {
        return Err(ClassicalError::BelowFloor {
            which,
            link: robot.links[c.floor.link].name.clone(),
            depth: -c.floor.clearance,
            model: world.environment_model(),
        });
    }
    if let Some(contact) = c.self_contact
        && contact.distance < 0.0
    {
        return Err(ClassicalError::SelfCollision {
            which,
            link_a: robot.links[contact.link_a].name.clone(),
            link_b: robot.links[contact.link_b].name.clone(),
            depth: -contact.distance,
        });
    }
    if let Some(contact) = c.surface {
        return Err(ClassicalError::SurfaceContact {
            which,
            link_a: robot.links[contact.link_a].name.clone(),
            link_b: robot.links[contact.link_b].name.clone(),
            depth: -contact.distance,
        });
    }
    if let Some(contact) = c.scene
        && contact.distance < 0.0
    {
        let (body, obstacle) = world.describe(&contact);
        return Err(ClassicalError::SceneCollision {
            which,
            body,
            obstacle,
            depth: -contact.distance,
            model: world.environment_model(),
        });
    }
    Ok(())
}

/// Whether the straight motion a → b is collision free at configurations at most `resolution` apart
/// (max-norm), the end points excluded (the caller knows them to be free): the robot's
/// [`CollisionWorld::segment_interior_is_free`] (midpoint first, allocation free).
pub fn segment_interior_free<'r>(
    world: impl Into<CollisionWorld<'r>>,
    a: &Joints,
    b: &Joints,
    resolution: f64,
) -> bool {
    world.into().segment_interior_is_free(a, b, resolution)
}

/// Whether the whole polyline is collision free at `resolution` (every waypoint and every edge).
/// Returns the first colliding edge (waypoint indices) on failure: the robot's
/// [`CollisionWorld::path_collision`].
pub fn path_collision<'r>(
    world: impl Into<CollisionWorld<'r>>,
    path: &[Joints],
    resolution: f64,
) -> Option<(usize, usize)> {
    world.into().path_collision(path, resolution)
}

pub(crate) fn check_resolution(resolution: f64) -> Result<(), ClassicalError> {
    if !(resolution > 0.0 && resolution <= DEFAULT_RESOLUTION) {
        return Err(ClassicalError::BadOption {
            name: "resolution",
            value: resolution,
            reason: "edges are checked at most 0.05 rad apart (EVALUATION.md §2): use (0, 0.05]",
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use deft_core::embodiment::JointFailure;
    use deft_core::problem::ProblemError;
    use deft_core::robot::Robot;
    use deft_core::robot::{READY, interpolation_steps};

    #[test]
    fn segment_interior_visits_every_interior_point_once() {
        // Count the checks through a path that is free: compare with the step count.
        let r = Robot::panda().unwrap();
        let mut b = READY;
        b[0] += 0.05 * 37.0;
        assert_eq!(interpolation_steps(&READY, &b, 0.05), 37);
        assert!(segment_interior_free(&r, &READY, &b, 0.05));
        // And it agrees with the robot's own motion check on colliding and free segments.
        let a = [0.0, 1.0, 0.0, -0.5, 0.0, 1.5, 0.0];
        let c = [0.0, -1.0, 0.0, -0.5, 0.0, 1.5, 0.0];
        for (x, y) in [(a, c), (READY, b), (a, READY)] {
            let ends = r.is_collision_free(&x) && r.is_collision_free(&y);
            assert_eq!(
                ends && segment_interior_free(&r, &x, &y, 0.05),
                r.motion_is_collision_free(&x, &y, 0.05)
            );
        }
    }

    #[test]
    fn a_configuration_passes_exactly_when_its_clearance_is_free() {
        use deft_core::pose::Pose;
        use deft_core::scene::{CollisionObject, Scene, Shape};
        use rand::{RngExt, SeedableRng};
        let r = Robot::panda().unwrap();
        let table = CollisionObject {
            id: "table".into(),
            pose: Pose::new([0.55, 0.0, 0.1], [0.0, 0.0, 0.0, 1.0]).unwrap(),
            shape: Shape::Box {
                size: [0.5, 0.8, 0.2],
            },
        };
        let scene = std::sync::Arc::new(Scene::new(vec![table], 0.005).unwrap());
        let worlds = [
            CollisionWorld::new(&r),
            CollisionWorld::with_scene(&r, Some(scene), vec![]),
        ];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
        let (mut ok, mut refused) = (0, 0);
        for w in &worlds {
            for _ in 0..1500 {
                let q: Joints =
                    std::array::from_fn(|j| rng.random_range(r.limits.q_min[j]..r.limits.q_max[j]));
                let passed = check_configuration(w.clone(), Endpoint::Start, &q).is_ok();
                assert_eq!(passed, w.clearance(&q).is_free(), "{q:?}");
                if passed {
                    ok += 1;
                } else {
                    refused += 1;
                }
            }
        }
        assert!(ok > 300 && refused > 300, "{ok} passed, {refused} refused");
    }

    #[test]
    fn problems_are_checked_with_precise_errors() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::from_failures(
            &[
                JointFailure::Locked {
                    joint: 2,
                    angle: 0.0,
                },
                JointFailure::VelocityRange {
                    joint: 0,
                    min: 0.0,
                    max: 1.0,
                },
            ],
            &r.limits,
        )
        .unwrap();
        let mut g = READY;
        g[0] = 0.5;
        assert_eq!(check_problem(&r, &e, &READY, &g), Ok(()));
        let mut moved = g;
        moved[2] = 0.3;
        assert_eq!(
            check_problem(&r, &e, &READY, &moved),
            Err(ClassicalError::LockedJointMoves {
                joint: 2,
                angle: 0.0,
                start: 0.0,
                goal: 0.3
            })
        );
        let mut out = g;
        out[5] = 3.9;
        assert!(matches!(
            check_problem(&r, &e, &READY, &out),
            Err(ClassicalError::Problem(ProblemError::OutsideRange {
                field: "goal",
                joint: 5,
                value: 3.9,
                ..
            }))
        ));
        let err = check_problem(&r, &e, &g, &READY).unwrap_err();
        assert!(
            matches!(
                err,
                ClassicalError::Problem(ProblemError::WrongDirection {
                    joint: 0,
                    delta: -0.5,
                    ..
                })
            ),
            "{err}"
        );
        let folded = [0.0, 0.0, 0.0, -3.0, 0.0, 0.2, 0.0];
        let err = check_problem(&r, &e, &folded, &folded).unwrap_err();
        assert!(
            matches!(err, ClassicalError::SelfCollision { which: Endpoint::Start, depth, .. } if depth > 0.0),
            "{err}"
        );
        // Tuned spheres apart, real surfaces touching: refused, naming the pair.
        let (touching, _) =
            deft_core::robot::surface_contact_configuration(&r).expect("a touching configuration");
        let free = Embodiment::nominal(&r.limits);
        let err = check_problem(&r, &free, &READY, &touching).unwrap_err();
        assert!(
            matches!(&err, ClassicalError::SurfaceContact { which: Endpoint::Goal, depth, link_a, .. }
                if *depth > 0.002 && link_a.starts_with("panda_")),
            "{err}"
        );
        assert!(err.to_string().contains("real surfaces"), "{err}");
        let down = [0.0, 1.76, 0.0, -0.07, 0.0, 1.5, 0.0];
        assert!(matches!(
            check_problem(&r, &e, &READY, &down),
            Err(ClassicalError::BelowFloor {
                which: Endpoint::Goal,
                ..
            })
        ));
        let mut nan = READY;
        nan[6] = f64::NAN;
        assert!(matches!(
            check_problem(&r, &e, &nan, &g),
            Err(ClassicalError::Problem(ProblemError::NotFinite {
                field: "start",
                joint: 6,
                ..
            }))
        ));
        let mut bad = e;
        bad.q_min[1] = 1.0;
        bad.q_max[1] = 0.0;
        assert!(matches!(
            check_problem(&r, &bad, &READY, &g),
            Err(ClassicalError::Embodiment(_))
        ));
    }

    #[test]
    fn directions_follow_the_velocity_range() {
        let r = Robot::panda().unwrap();
        let mut e = Embodiment::nominal(&r.limits);
        e.qd_min[1] = 0.0;
        e.qd_max[2] = 0.0;
        e.qd_min[3] = 0.0;
        e.qd_max[3] = 0.0;
        let d = directions(&e);
        assert_eq!(
            &d[..4],
            &[
                Direction::Free,
                Direction::Up,
                Direction::Down,
                Direction::Still
            ]
        );
    }
}
