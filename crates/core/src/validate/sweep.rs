//! The configuration sweep: one pass over every waypoint and the interpolated configurations between
//! them (at most `interpolation_resolution` apart, max-norm), one FK each through a [`WorldProbe`] of
//! the [`CollisionWorld`], shared by the self-collision and floor checks (at every configuration), the
//! scene check (at every configuration, only when the world has a scene or attached objects) and, for
//! constrained tasks, the plane, line and orientation checks (at the waypoints).
//!
//! The collision queries prune against the smallest distance found so far over the whole trajectory,
//! so the reported worst distance is exact at little cost; in fast mode they look only for overlaps
//! and the sweep stops at the first failing configuration. The real-surface check (`self_surface`)
//! computes its bound only below [`SURFACE_REPORTED_BELOW`] (exact at or below zero, within 5.3 %
//! above: `robot::PointTree::bound_below`); a trajectory whose checked pairs all stay further apart
//! reports that value, unlocated.

use super::Tolerances;
use super::budget::{CHECK_EVERY, METER_EVERY, Stop, StopReason, thread_cpu_time};
use super::report::{CheckKind, Comparison, Loc, Worst};
use crate::problem::{Problem, Task};
use crate::robot::{
    Beyond, CollisionWorld, DOF, Gaps, Joints, LANES, WorldProbe, interpolation_steps,
};
use crate::trajectory::Trajectory;

/// The `self_surface` check's reporting range, m: its worst value is computed when below this; above it
/// the check reports this value (proving more would visit every facing leaf pair of links far apart:
/// about 3 ms a 64-waypoint trajectory instead of a few hundred µs).
pub const SURFACE_REPORTED_BELOW: f64 = 0.01;

/// The TCP references of a constrained problem.
struct Reference {
    z: f64,
    a: [f64; 2],
    b: [f64; 2],
    rot: nalgebra::Matrix3<f64>,
}

impl Reference {
    fn new(world: &CollisionWorld, problem: &Problem) -> Self {
        let robot = world.robot();
        let s = robot.tcp(&problem.start);
        let g = robot.tcp(&problem.goal);
        Reference {
            z: s.translation.z,
            a: [s.translation.x, s.translation.y],
            b: [g.translation.x, g.translation.y],
            rot: *s.rotation.matrix(),
        }
    }

    #[inline]
    fn line_distance(&self, p: [f64; 2]) -> f64 {
        let d = [self.b[0] - self.a[0], self.b[1] - self.a[1]];
        let e = [p[0] - self.a[0], p[1] - self.a[1]];
        let l2 = d[0] * d[0] + d[1] * d[1];
        let s = if l2 > 0.0 {
            ((e[0] * d[0] + e[1] * d[1]) / l2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        ((e[0] - s * d[0]).powi(2) + (e[1] - s * d[1]).powi(2)).sqrt()
    }
}

/// What the sweep found: the configurations it checked and the worst of each configuration check, in
/// report order (self-collision, floor, scene collision with a scene, then plane, line, orientation for
/// constrained tasks).
pub(super) struct Sweep {
    pub configurations: usize,
    /// Set when the [`Stop`] ended the sweep early (the checks are then incomplete).
    pub stopped: Option<StopReason>,
    pub checks: Vec<(CheckKind, Worst)>,
}

/// How many configurations [`sweep`] checks for `traj` (it stops early only in fast mode or when
/// stopped): the waypoints and, per segment, `interpolation_steps − 1` interpolated ones (capped at
/// `max_steps` per segment). O(points × joints), no FK.
pub(super) fn count(traj: &Trajectory, tol: &Tolerances, max_steps: usize) -> usize {
    let q = &traj.positions;
    q.windows(2).fold(q.len().min(1), |acc, w| {
        acc.saturating_add(
            interpolation_steps(&w[0], &w[1], tol.interpolation_resolution).min(max_steps),
        )
    })
}

/// The configurations [`sweep`] checks, in order, with where each lies: every waypoint, and after
/// each waypoint but the last the `interpolation_steps − 1` interpolated ones of its segment (capped
/// at `max_steps` per segment). One list for every check of the sweep and for the measurements that
/// must look at the same configurations ([`super::Validator::swept_configurations`]).
pub(super) fn configurations<'t>(
    traj: &'t Trajectory,
    tol: &Tolerances,
    max_steps: usize,
) -> impl Iterator<Item = (crate::robot::Joints, Loc)> + 't {
    let q = &traj.positions;
    let n = q.len();
    let resolution = tol.interpolation_resolution;
    (0..n).flat_map(move |k| {
        let steps = if k + 1 < n {
            interpolation_steps(&q[k], &q[k + 1], resolution).min(max_steps)
        } else {
            1
        };
        (0..steps).map(move |i| {
            if i == 0 {
                (
                    q[k],
                    Loc {
                        waypoint: Some(k),
                        ..Loc::default()
                    },
                )
            } else {
                let s = i as f64 / steps as f64;
                (
                    std::array::from_fn(|j| q[k][j] + (q[k + 1][j] - q[k][j]) * s),
                    Loc {
                        segment: Some(k),
                        fraction: Some(s),
                        ..Loc::default()
                    },
                )
            }
        })
    })
}

/// The worst of each configuration check so far (self-collision, real surface, floor, scene; plane,
/// line, orientation).
struct Worsts {
    self_collision: Worst,
    surface: Worst,
    floor: Worst,
    scene: Worst,
    plane: Worst,
    line: Worst,
    orientation: Worst,
}

/// The robot checks the lanes proved a configuration beyond (see [`Worsts::collisions`]).
#[derive(Clone, Copy, Default)]
struct Skipped {
    self_spheres: bool,
    surface: bool,
    floor: bool,
}

impl Skipped {
    fn lane(b: &Beyond, k: usize) -> Self {
        Skipped {
            self_spheres: b.self_spheres & (1 << k) != 0,
            surface: b.surface & (1 << k) != 0,
            floor: b.floor & (1 << k) != 0,
        }
    }
}

/// What the sweep checks, for every configuration: whether the robot has surface points, whether
/// the world has a scene or attached objects, whether only overlaps count (fast mode).
#[derive(Clone, Copy)]
struct Checked {
    surface: bool,
    scene: bool,
    fast: bool,
}

impl Worsts {
    fn new(tol: &Tolerances) -> Self {
        Worsts {
            self_collision: Worst::new(0.0, Comparison::AtLeast),
            floor: Worst::new(0.0, Comparison::AtLeast),
            surface: Worst::new(0.0, Comparison::AtLeast),
            plane: Worst::new(tol.plane, Comparison::AtMost),
            line: Worst::new(tol.line, Comparison::AtMost),
            orientation: Worst::new(tol.orientation, Comparison::AtMost),
            scene: Worst::new(0.0, Comparison::AtLeast),
        }
    }

    /// The running worsts as the lanes' thresholds ([`CollisionWorld::robot_beyond_lanes`]): what each
    /// robot check of [`Worsts::collisions`] asks below.
    fn gaps(&self) -> Gaps {
        Gaps {
            self_spheres: self.self_collision.margin,
            surface: self.surface.margin.min(SURFACE_REPORTED_BELOW),
            floor: self.floor.margin,
        }
    }

    /// The collision checks of the probe's configuration at `loc`, each below its running worst (in
    /// fast mode: looking only for overlaps, distance < 0). A robot check whose bit is set in `skip`
    /// is not asked: the lanes proved this configuration beyond its running worst (the query would
    /// find nothing below it).
    fn collisions(&mut self, probe: &mut WorldProbe, loc: Loc, checked: Checked, skip: Skipped) {
        let fast = checked.fast;
        // Each check updates only its own worst, so the three thresholds can be read at once.
        let below = if fast {
            Gaps {
                self_spheres: 0.0,
                surface: 0.0,
                floor: 0.0,
            }
        } else {
            self.gaps()
        };
        if !skip.self_spheres
            && let Some(c) = probe.closest_self_below(below.self_spheres, fast)
        {
            self.self_collision.at_least(
                c.distance,
                0.0,
                Loc {
                    links: Some((c.link_a, c.link_b)),
                    ..loc
                },
            );
        }
        if checked.surface
            && !skip.surface
            && let Some(c) = probe.closest_surface_below(below.surface)
        {
            self.surface.at_least(
                c.distance,
                0.0,
                Loc {
                    links: Some((c.link_a, c.link_b)),
                    ..loc
                },
            );
        }
        if !skip.floor
            && let Some(f) = probe.lowest_floor_below(below.floor)
        {
            self.floor.at_least(
                f.clearance,
                0.0,
                Loc {
                    link: Some(f.link),
                    ..loc
                },
            );
        }
        self.scene_collision(probe, loc, checked);
    }

    /// The scene check of the probe's configuration at `loc` (see [`Worsts::collisions`]).
    fn scene_collision(&mut self, probe: &mut WorldProbe, loc: Loc, checked: Checked) {
        let fast = checked.fast;
        let below = if fast { 0.0 } else { self.scene.margin };
        if checked.scene
            && let Some(c) = probe.closest_scene_below(below, fast)
        {
            self.scene.at_least(
                c.distance,
                0.0,
                Loc {
                    link: c.link,
                    object: c.object,
                    attached: c.attached,
                    ..loc
                },
            );
        }
    }

    /// The plane, line and orientation checks of the probe's TCP at a waypoint `loc`.
    fn constraint(
        &mut self,
        probe: &mut WorldProbe,
        tcp_link: usize,
        r: &Reference,
        tol: &Tolerances,
        loc: Loc,
    ) {
        let p = probe.link_pose(tcp_link);
        self.plane
            .at_most((p.translation.z - r.z).abs(), tol.plane, loc);
        self.line.at_most(
            r.line_distance([p.translation.x, p.translation.y]),
            tol.line,
            loc,
        );
        self.orientation
            .at_most((p.rotation.matrix() - r.rot).norm(), tol.orientation, loc);
    }

    fn all_passed(&self) -> bool {
        self.self_collision.passed()
            && self.surface.passed()
            && self.floor.passed()
            && self.scene.passed()
            && self.plane.passed()
            && self.line.passed()
            && self.orientation.passed()
    }

    /// The checks in report order: self-collision, the real surface (with surface points), floor,
    /// scene (with a scene), then plane, line, orientation (`constrained`).
    fn into_checks(self, checked: Checked, constrained: bool) -> Vec<(CheckKind, Worst)> {
        let mut checks = vec![(CheckKind::SelfCollision, self.self_collision)];
        if checked.surface {
            let mut wr = self.surface;
            if wr.margin == f64::INFINITY && !checked.fast {
                // No pair came within the reported range: its edge is the value, unlocated.
                wr = Worst::unlocated(SURFACE_REPORTED_BELOW, 0.0, Comparison::AtLeast);
            }
            checks.push((CheckKind::SelfSurface, wr));
        }
        checks.push((CheckKind::Floor, self.floor));
        if checked.scene {
            checks.push((CheckKind::SceneCollision, self.scene));
        }
        if constrained {
            checks.extend([
                (CheckKind::Plane, self.plane),
                (CheckKind::Line, self.line),
                (CheckKind::Orientation, self.orientation),
            ]);
        }
        checks
    }
}

/// The work budget of a [`Stop`]: this thread's CPU time, reported to the stop as the sweep goes.
struct Meter<'s> {
    metered: Option<&'s Stop>,
    cpu: Option<std::time::Duration>,
}

impl<'s> Meter<'s> {
    fn new(stop: Option<&'s Stop>) -> Self {
        let metered = stop.filter(|s| s.budget().is_some());
        Meter {
            metered,
            cpu: metered.map(|_| thread_cpu_time()),
        }
    }

    /// Reports the CPU time spent since the last report.
    fn spend(&mut self) {
        if let (Some(s), Some(last)) = (self.metered, self.cpu.as_mut()) {
            let now = thread_cpu_time();
            s.spend(now.saturating_sub(*last));
            *last = now;
        }
    }

    /// Reports the rest, at the end.
    fn finish(self) {
        if let (Some(s), Some(last)) = (self.metered, self.cpu) {
            s.spend(thread_cpu_time().saturating_sub(last));
        }
    }
}

/// Sweep `traj` (checked input) for `problem`. A segment is checked at no more than `max_steps`
/// configurations, so that absurd input cannot stall the validator. With `fast`, stop at the first
/// failure; with a `stop`, also when it says so (looked at every [`CHECK_EVERY`] configurations).
pub(super) fn sweep(
    world: &CollisionWorld,
    problem: &Problem,
    traj: &Trajectory,
    tol: &Tolerances,
    max_steps: usize,
    fast: bool,
    stop: Option<&Stop>,
) -> Sweep {
    let constrained = problem.task == Task::Constrained;
    let reference = constrained.then(|| Reference::new(world, problem));
    let tcp_link = world.robot().tcp_link();
    let mut probe = world.probe();
    let checked = Checked {
        surface: world.robot().surface().is_some(),
        scene: world.has_scene(),
        fast,
    };
    let mut worst = Worsts::new(tol);
    let mut configs = 0usize;
    let mut stopped = None;
    let mut meter = Meter::new(stop);
    let every = if meter.metered.is_some() {
        METER_EVERY
    } else {
        CHECK_EVERY
    };
    // In fast mode only overlaps count: a configuration the lanes prove free of the floor and of
    // self-collision skips those scalar checks (the same verdict, proven in f32 beyond a margin). In
    // the full report, a configuration the lanes prove beyond a robot check's running worst skips that
    // check: a running worst only falls, and only a value below it changes it, so the report (worst
    // values and where they are) is the same as asking every configuration.
    let mut batch = [([0.0; DOF], Loc::default()); LANES];
    let mut all = configurations(traj, tol, max_steps).fuse();
    'sweep: loop {
        let mut n = 0;
        for item in all.by_ref().take(LANES) {
            batch[n] = item;
            n += 1;
        }
        if n == 0 {
            break;
        }
        let qs: [Joints; LANES] = std::array::from_fn(|k| batch[k].0);
        let (lanes_free, beyond) = if fast {
            (world.robot_free_lanes(&qs[..n]), Beyond::default())
        } else {
            (0, world.robot_beyond_lanes(&qs[..n], worst.gaps()))
        };
        for (k, (cfg, loc)) in batch[..n].iter().enumerate() {
            if configs % every == 0 {
                meter.spend();
                if let Some(r) = stop.and_then(Stop::reason) {
                    stopped = Some(r);
                    break 'sweep;
                }
            }
            probe.set(cfg);
            configs += 1;
            if lanes_free & (1 << k) != 0 {
                worst.scene_collision(&mut probe, *loc, checked);
            } else {
                worst.collisions(&mut probe, *loc, checked, Skipped::lane(&beyond, k));
            }
            if loc.waypoint.is_some()
                && let Some(r) = &reference
            {
                worst.constraint(&mut probe, tcp_link, r, tol, *loc);
            }
            if fast && !worst.all_passed() {
                break 'sweep;
            }
        }
    }
    meter.finish();
    Sweep {
        configurations: configs,
        stopped,
        checks: worst.into_checks(checked, constrained),
    }
}
