//! The retiming's own tests: the motion's evaluations, its quadrature, the grid.

use super::*;
use crate::robot::{READY, Robot};
use smooth::Motion;

/// The averaging integrates `position`, the samples use `eval`: both must give the same q, bit for
/// bit, or the jerk-limited timing would change with the shortcut.
#[test]
fn position_is_evals_q_bit_for_bit() {
    let robot = Robot::panda().unwrap();
    let limits = JointLimits::nominal(&robot.limits);
    // A zig-zag path: lines and blends of several sizes.
    let path: Vec<Joints> = (0..12)
        .map(|k| {
            let mut q = READY;
            let s = k as f64 / 11.0;
            q[0] += 0.8 * s;
            q[1] += 0.3 * (7.0 * s).sin();
            q[3] += if k % 2 == 0 { 0.2 } else { -0.1 } * s;
            q
        })
        .collect();
    let bp = BlendedPath::new(&path, f64::INFINITY).unwrap();
    let grid = Grid::new(&bp, 400);
    let profile = Profile::fastest(&grid, &limits, bp.length).unwrap();
    let motion = ProfileMotion {
        profile: &profile,
        bp: &bp,
        grid: &grid,
    };
    let d = motion.duration();
    let (mut h_eval, mut h_pos) = (0, 0);
    for k in 0..=2000 {
        let t = d * k as f64 / 2000.0;
        let q = motion.eval(t, &mut h_eval).0;
        assert_eq!(motion.position(t, &mut h_pos), q, "t = {t}");
        // Whatever the hint.
        assert_eq!(motion.position(t, &mut (2000 - k)), q, "t = {t}");
        let mut hint = 7;
        let u = bp.length * k as f64 / 2000.0;
        assert_eq!(bp.position_with_hint(u, &mut hint), bp.eval(u).0, "u = {u}");
    }
    // The grid nodes themselves, where u sits on a piece boundary.
    for &t in &profile.ts {
        assert_eq!(motion.position(t, &mut 0), motion.eval(t, &mut 0).0);
    }
}

/// The averaging integrates the time-optimal motion in closed form per grid interval
/// (`ProfileMotion::integral`); three Gauss points (`ProfileMotion::QUADRATURE`) are exact too,
/// because q(t) is a quartic there. Both must agree with the five-point rule (exact to degree 9) to
/// rounding on every interval and on parts of intervals, and the joints that never move must
/// integrate to exactly zero.
#[test]
fn the_closed_form_and_three_gauss_points_integrate_a_grid_interval_exactly() {
    let robot = Robot::panda().unwrap();
    let limits = JointLimits::nominal(&robot.limits);
    let path: Vec<Joints> = (0..9)
        .map(|k| {
            let mut q = READY;
            let s = k as f64 / 8.0;
            q[0] += 1.1 * s;
            q[2] -= 0.4 * (5.0 * s).sin();
            q[5] += if k % 2 == 0 { 0.3 } else { -0.2 } * s;
            q
        })
        .collect();
    let bp = BlendedPath::new(&path, f64::INFINITY).unwrap();
    let grid = Grid::new(&bp, 300);
    let profile = Profile::fastest(&grid, &limits, bp.length).unwrap();
    let motion = ProfileMotion {
        profile: &profile,
        bp: &bp,
        grid: &grid,
    };
    let integral = |rule: &[(f64, f64)], lo: f64, hi: f64| -> Joints {
        let (c, r) = (0.5 * (lo + hi), 0.5 * (hi - lo));
        let mut s = [0.0; DOF];
        for &(x, w) in rule {
            let q = motion.position(c + r * x, &mut 0);
            for j in 0..DOF {
                s[j] += w * r * (q[j] - READY[j]);
            }
        }
        s
    };
    let rules: [&[(f64, f64)]; 2] = [&smooth::GAUSS_3, &smooth::GAUSS_5];
    let both = |a, b| rules.map(|rule| integral(rule, a, b));
    let (mut worst, mut worst_closed, mut hint): (f64, f64, usize) = (0.0, 0.0, 0);
    let (mut blends, mut lines) = (0, 0);
    for (i, w) in profile.ts.windows(2).enumerate() {
        let (lo, hi) = (w[0], w[1]);
        match bp.pieces[grid.piece[i]].shape {
            Shape::Blend { .. } => blends += 1,
            Shape::Line { .. } => lines += 1,
        }
        for (x, y) in [(0.0, 1.0), (0.0, 0.3), (0.4, 1.0), (0.25, 0.75)] {
            let (a, b) = (lo + x * (hi - lo), lo + y * (hi - lo));
            let [i3, i5] = both(a, b);
            let closed = motion.integral(a, b, &mut hint).unwrap();
            for j in 0..DOF {
                // Relative to the interval's length times the largest excursion (~1 rad).
                worst = worst.max((i3[j] - i5[j]).abs() / (b - a));
                worst_closed = worst_closed.max((closed[j] - i5[j]).abs() / (b - a));
            }
            for j in [1, 3, 4, 6] {
                assert_eq!(closed[j], 0.0, "joint {j} never moves, interval {i}");
            }
        }
    }
    assert!(
        blends > 0 && lines > 0,
        "{blends} blend and {lines} line intervals"
    );
    assert!(worst < 1e-13, "three vs five points: {worst:e} rad");
    assert!(
        worst_closed < 1e-13,
        "closed form vs five points: {worst_closed:e} rad"
    );
    // Over the whole motion (hundreds of grid nodes, where the path acceleration jumps) the
    // rules differ: the agreement above is the polynomial, not a test that cannot tell.
    let (a, b) = (0.0, motion.duration());
    let [i3, i5] = both(a, b);
    let across = (0..DOF).map(|j| (i3[j] - i5[j]).abs()).fold(0.0, f64::max) / (b - a);
    assert!(across > 1e-11, "across grid nodes: {across:e} rad");
}

/// A blend's fewest intervals follow how far dq/du turns across it: one for a nearly straight
/// corner, all sixteen for a sharp one (and for a turn too small or too large to measure).
#[test]
fn a_gentle_blend_gets_few_intervals_a_sharp_one_sixteen() {
    // A corner at v between unit directions d1 and d2 (|v − p0| = |p2 − v| = r = len/2).
    let corner = |angle: f64| {
        let r = 0.1;
        let v = READY;
        let p0: Joints = std::array::from_fn(|j| v[j] - if j == 0 { r } else { 0.0 });
        let p2: Joints = std::array::from_fn(|j| match j {
            0 => v[0] + r * angle.cos(),
            1 => v[1] + r * angle.sin(),
            _ => v[j],
        });
        let shape = Shape::Blend { p0, v, p2 };
        blend_intervals(&Piece {
            u0: 0.0,
            len: 2.0 * r,
            shape,
        })
    };
    assert_eq!(corner(0.0), 1);
    assert_eq!(corner(0.01), 1); // a Cartesian line's typical corner
    // |d2 − d1| = 2·sin(angle/2): just past 3/64 rad of change is 4 intervals.
    assert_eq!(corner(2.0 * (3.5 / 128.0f64).asin()), 4);
    assert_eq!(corner(0.5), MAX_BLEND_MIN_INTERVALS);
    assert_eq!(corner(3.0), MAX_BLEND_MIN_INTERVALS);
    let nan = [f64::NAN; DOF];
    let shape = Shape::Blend {
        p0: nan,
        v: READY,
        p2: READY,
    };
    let piece = Piece {
        u0: 0.0,
        len: 0.2,
        shape,
    };
    assert_eq!(blend_intervals(&piece), MAX_BLEND_MIN_INTERVALS);
}

/// With gentle blends on fewer intervals (a Cartesian-like path: 64 waypoints along a curve, every
/// corner ~0.02 rad), the time-optimal motion's velocity between the grid nodes, where the cap is not
/// enforced, stays within the retiming's margin of the limit (`limit_fraction` 0.999 of it: at most
/// the limit itself), for the nominal limits and for a joint slowed to 5 % that barely moves. (On
/// a 40-interval grid, one interval per blend, the slowed joint passes its limit: the test can tell.)
#[test]
fn the_velocity_inside_gentle_blends_stays_within_the_limit() {
    let robot = Robot::panda().unwrap();
    let nominal = JointLimits::nominal(&robot.limits);
    let mut slowed = nominal;
    slowed.qd_min[0] *= 0.05;
    slowed.qd_max[0] *= 0.05;
    let path: Vec<Joints> = (0..64)
        .map(|k| {
            let s = k as f64 / 63.0;
            let mut q = READY;
            q[0] += 0.05 * (3.0 * s).sin();
            q[1] += 2.0 * s;
            q[3] += 1.0 * (1.0 - (1.3 * s).cos());
            q[5] -= 0.3 * s * s;
            q
        })
        .collect();
    let bp = BlendedPath::new(&path, f64::INFINITY).unwrap();
    let blends = bp
        .pieces
        .iter()
        .filter(|p| matches!(p.shape, Shape::Blend { .. }))
        .count();
    let grid = Grid::new(&bp, 400);
    // The change under test is in force: far fewer than 16 intervals per blend.
    assert!(blends > 50, "{blends} blends");
    assert!(
        grid.intervals() < 8 * blends,
        "{} intervals, {blends} blends",
        grid.intervals()
    );
    for limits in [&nominal, &slowed] {
        let used = JointLimits {
            qd_min: limits.qd_min.map(|v| v * 0.999),
            qd_max: limits.qd_max.map(|v| v * 0.999),
            ..*limits
        };
        let profile = Profile::fastest(&grid, &used, bp.length).unwrap();
        let motion = ProfileMotion {
            profile: &profile,
            bp: &bp,
            grid: &grid,
        };
        let mut worst: f64 = 0.0;
        let mut hint = 0;
        for w in profile.ts.windows(2) {
            for k in 0..=32 {
                let t = w[0] + (w[1] - w[0]) * k as f64 / 32.0;
                let (_, v, _) = motion.eval(t, &mut hint);
                for j in 0..DOF {
                    worst = worst
                        .max(v[j] / limits.qd_max[j])
                        .max(v[j] / limits.qd_min[j]);
                }
            }
        }
        // The profile rides the cap (the test is not vacuous) and never passes the limit.
        assert!(worst > 0.99, "worst velocity {worst} of the limit");
        assert!(worst <= 1.0, "worst velocity {worst} of the limit");
    }
}
