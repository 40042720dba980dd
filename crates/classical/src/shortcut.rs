//! Deterministic shortcut smoothing of a joint-space polyline.
//!
//! Two passes, both seeded and therefore reproducible:
//! 1. **greedy**: from each kept waypoint, jump to the farthest later waypoint that it connects to by a
//!    collision-free straight segment;
//! 2. **random shortcuts**: pick two points on the path by arc length (anywhere on its segments), and
//!    replace the stretch between them with a straight segment when that segment is free.
//!
//! Shortcuts keep every property the planner enforced: a locked joint has the same value at every
//! point of the path, so it keeps it on every shortcut; a joint that moves monotonically along the path
//! (one-sided velocity range) moves monotonically on a chord between two of its points, too.

use super::{distance, lerp, segment_interior_free};
use deft_core::robot::{CollisionWorld, Joints};
use rand::{Rng, RngExt};

/// Options of the smoother.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ShortcutConfig {
    /// Run the greedy pass first.
    pub greedy: bool,
    /// Most random shortcut attempts after the greedy pass ...
    pub iterations: usize,
    /// ... stopping after this many attempts in a row that cut nothing.
    pub patience: usize,
}

/// A random cut must shorten the path by at least this share of its length to be checked.
const MIN_GAIN: f64 = 1e-3;

impl Default for ShortcutConfig {
    fn default() -> Self {
        ShortcutConfig {
            greedy: true,
            iterations: 48,
            patience: 8,
        }
    }
}

/// Smooth `path` (whose edges are collision free at `resolution`). The result starts and ends at the
/// same configurations, is collision free at `resolution` in `world` (a [`CollisionWorld`], its scene
/// included, or a bare `&Robot`), and is never longer.
pub fn shortcut<'r, R: Rng + ?Sized>(
    world: impl Into<CollisionWorld<'r>>,
    path: &[Joints],
    resolution: f64,
    config: &ShortcutConfig,
    rng: &mut R,
) -> Vec<Joints> {
    let world = world.into();
    let mut path = dedup(path);
    if path.len() <= 2 {
        return path;
    }
    if config.greedy {
        path = greedy(&world, &path, resolution);
    }
    let mut misses = 0;
    for _ in 0..config.iterations {
        if path.len() <= 2 || misses >= config.patience {
            break;
        }
        if random_shortcut(&world, &mut path, resolution, rng) {
            misses = 0;
        } else {
            misses += 1;
        }
    }
    dedup(&path)
}

/// Greedy pass: from each kept waypoint, the farthest later waypoint it sees.
fn greedy(world: &CollisionWorld, path: &[Joints], resolution: f64) -> Vec<Joints> {
    let n = path.len();
    let mut out = vec![path[0]];
    let mut i = 0;
    while i < n - 1 {
        let mut next = i + 1;
        for k in (i + 2..n).rev() {
            if segment_interior_free(world, &path[i], &path[k], resolution) {
                next = k;
                break;
            }
        }
        out.push(path[next]);
        i = next;
    }
    out
}

/// One random shortcut attempt between two arc-length positions.
fn random_shortcut<R: Rng + ?Sized>(
    world: &CollisionWorld,
    path: &mut Vec<Joints>,
    resolution: f64,
    rng: &mut R,
) -> bool {
    let cumulative: Vec<f64> = std::iter::once(0.0)
        .chain(path.windows(2).scan(0.0, |acc, w| {
            *acc += distance(&w[0], &w[1]);
            Some(*acc)
        }))
        .collect();
    let total = cumulative[cumulative.len() - 1];
    if total <= 0.0 {
        return false;
    }
    let (mut u, mut v) = (rng.random_range(0.0..total), rng.random_range(0.0..total));
    if u > v {
        std::mem::swap(&mut u, &mut v);
    }
    let seg = |s: f64| -> usize {
        // Index i of the segment [cumulative[i], cumulative[i + 1]] holding s.
        let i = cumulative.partition_point(|&c| c <= s);
        i.saturating_sub(1).min(cumulative.len() - 2)
    };
    let (ia, ib) = (seg(u), seg(v));
    if ib <= ia + 1 {
        // Same or adjacent segments: nothing (or only a corner) to cut.
        if ib == ia {
            return false;
        }
    }
    let point = |s: f64, i: usize| -> Joints {
        let len = cumulative[i + 1] - cumulative[i];
        let t = if len > 0.0 {
            ((s - cumulative[i]) / len).clamp(0.0, 1.0)
        } else {
            0.0
        };
        lerp(&path[i], &path[i + 1], t)
    };
    let (a, b) = (point(u, ia), point(v, ib));
    // Skip cuts that would save almost nothing before paying for their collision checks.
    if (v - u) - distance(&a, &b) < MIN_GAIN * total {
        return false;
    }
    // The cut's ends and interior in one batched pass; then the pieces kept of the cut segments,
    // checked again: at their own discretization the interpolated points differ from the ones
    // checked on the whole segment.
    if !world.segment_is_free(&a, &b, resolution)
        || !segment_interior_free(world, &path[ia], &a, resolution)
        || !segment_interior_free(world, &b, &path[ib + 1], resolution)
    {
        return false;
    }
    let mut out = Vec::with_capacity(path.len() + 2);
    out.extend_from_slice(&path[..=ia]);
    out.push(a);
    out.push(b);
    out.extend_from_slice(&path[ib + 1..]);
    *path = out;
    true
}

/// Drop consecutive duplicates and interior points that lie on the segment between their neighbours.
fn dedup(path: &[Joints]) -> Vec<Joints> {
    let mut out: Vec<Joints> = Vec::with_capacity(path.len());
    for q in path {
        if out.last().is_some_and(|p| distance(p, q) < 1e-12) {
            continue;
        }
        while out.len() >= 2 {
            let (a, b) = (&out[out.len() - 2], &out[out.len() - 1]);
            if (distance(a, b) + distance(b, q) - distance(a, q)).abs() < 1e-12 {
                out.pop();
            } else {
                break;
            }
        }
        out.push(*q);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{path_collision, path_length};
    use deft_core::robot::Robot;
    use rand::SeedableRng;

    #[test]
    fn dedup_removes_duplicates_and_collinear_points() {
        let a = [0.0; 7];
        let mut b = a;
        b[0] = 1.0;
        let mut c = a;
        c[0] = 2.0;
        let mut d = c;
        d[1] = 1.0;
        assert_eq!(dedup(&[a, a, b, c, d]), vec![a, c, d]);
    }

    #[test]
    fn shortcut_straightens_a_detour_around_free_space() {
        let r = Robot::panda().unwrap();
        let s = [0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.0];
        let mut g = s;
        g[0] = 1.0;
        // A zig-zag in free space: every corner is cut back to the straight segment.
        let zig: Vec<Joints> = (0..=6)
            .map(|k| {
                let mut q = lerp(&s, &g, k as f64 / 6.0);
                q[2] = if k % 2 == 1 { 0.3 } else { 0.0 };
                q
            })
            .collect();
        assert!(path_collision(&r, &zig, 0.05).is_none());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let out = shortcut(&r, &zig, 0.05, &ShortcutConfig::default(), &mut rng);
        assert_eq!(out, vec![s, g]);
        assert!(path_length(&out) < path_length(&zig));
    }

    #[test]
    fn shortcut_is_deterministic_and_keeps_the_path_free() {
        let r = Robot::panda().unwrap();
        // A detour through waypoints around the folded-elbow collision; no greedy pass, only random cuts.
        let path = vec![
            [0.0, 0.8, 0.0, -0.5, 0.0, 1.5, 0.0],
            [0.9, 0.8, 0.0, -0.5, 0.0, 1.5, 0.0],
            [0.9, -0.8, 0.0, -0.5, 0.0, 1.5, 0.0],
            [0.0, -0.8, 0.0, -0.5, 0.0, 1.5, 0.0],
        ];
        assert!(path_collision(&r, &path, 0.05).is_none());
        let cfg = ShortcutConfig {
            greedy: false,
            iterations: 64,
            patience: 64,
        };
        let run = |seed| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            shortcut(&r, &path, 0.05, &cfg, &mut rng)
        };
        let (a, b) = (run(3), run(3));
        assert_eq!(a, b);
        assert!(path_collision(&r, &a, 0.05).is_none());
        assert!(path_length(&a) <= path_length(&path) + 1e-12);
        assert_eq!(a.first(), path.first());
        assert_eq!(a.last(), path.last());
    }
}
