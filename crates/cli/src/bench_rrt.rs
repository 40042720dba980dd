//! `deft bench-rrt`: RRT-Connect per problem, each problem timed alone, on the vectorized collision
//! checks (the default world: [`deft_core::robot::LANES`] configurations at a time in `f32` lanes)
//! and, side by side, on the scalar reference (`--scalar`: [`CollisionWorld::one_at_a_time`]) and on a
//! robot without the real-surface self check (`--without-surface`). The figure to set beside VAMP's
//! (`scripts/vamp_side_by_side.py` plans the same start–goal pairs with VAMP's RRT-Connect).
//!
//! The problems come from a problem-set file (`--problems set.json`:
//! `{"problems": [{"start": [7], "goal": [7]}, …], "scene": <a `deft plan --scene` scene>}`, the scene
//! optional) or are drawn with the project's own samplers (`--draw random|hard --count N --seed S`, on
//! the nominal embodiment, collision free in `--scene` if given; "hard": the straight segment collides),
//! and can be written out (`--write set.json`) for the other planner. Each problem is planned with
//! `rrt_connect::plan` (`RrtConfig::default()`, no wall-time budget, seed = the problem's index, as
//! `benches/planners.rs` does) `--repeats` times; its time is the median of those. JSON on stdout (and
//! `--out`): per problem times, median, p95, successes per variant, and the checks' throughput (one
//! batch of uniform configurations through `free_flags`, amortized per configuration).

use anyhow::{Context, bail};
use deft_bench::sampling::{self, PairConfig};
use deft_classical::{DEFAULT_RESOLUTION, RrtConfig, ShortcutConfig, rrt_connect};
use deft_core::robot::{CollisionWorld, DOF, Joints, Obstacles, interpolation_steps, lerp};
use deft_core::scene::{Scene, SceneJson};
use deft_core::{Embodiment, Robot};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Which problems `--draw` draws.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Draw {
    /// Start and goal uniform inside the nominal limits, both collision free.
    Random,
    /// As `random`, and the straight joint-space segment between them collides.
    Hard,
}

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Problem-set JSON: `{"problems": [{"start": [7 floats], "goal": [7 floats]}, …], "scene": …}`.
    #[arg(long, conflicts_with = "draw", required_unless_present = "draw")]
    pub problems: Option<PathBuf>,
    /// Draw the problems instead, with the project's samplers (nominal embodiment).
    #[arg(long, value_enum)]
    pub draw: Option<Draw>,
    /// Problems drawn.
    #[arg(long, default_value_t = 200)]
    pub count: usize,
    /// Seed of the draws.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Scene of the drawn problems (a `deft plan --scene` file): starts and goals are drawn free of it,
    /// and it is planned among. Not with `--problems` (whose file carries its own scene).
    #[arg(long, requires = "draw")]
    pub scene: Option<PathBuf>,
    /// Write the problem set (problems and scene) here, for another planner.
    #[arg(long)]
    pub write: Option<PathBuf>,
    /// Times each problem is planned (its time: the median).
    #[arg(long, default_value_t = 5)]
    pub repeats: usize,
    /// Also plan on the scalar checks (`CollisionWorld::one_at_a_time`: one configuration at a time).
    #[arg(long)]
    pub scalar: bool,
    /// Also plan on the robot without its real surface (no `self_surface` check; scene checks on the
    /// covering spheres).
    #[arg(long)]
    pub without_surface: bool,
    /// Also plan each variant with the search alone (no shortcut smoothing): what VAMP's `rrtc`
    /// returns before its `simplify`.
    #[arg(long)]
    pub search_only: bool,
    /// Uniform configurations checked for the throughput figure (0: none).
    #[arg(long, default_value_t = 8192)]
    pub throughput: usize,
    /// Draw (and `--write`) only: plan nothing.
    #[arg(long)]
    pub write_only: bool,
    /// Instead of planning, check another planner's paths with deft's checks in the set's world
    /// (lanes, real surface, nominal limits, 0.05 rad): a JSON object `{"label": [path or null per
    /// problem], …}`, a path a list of 7-float waypoints.
    #[arg(long, conflicts_with = "write_only")]
    pub check_paths: Option<PathBuf>,
    /// The floor's height, m (default: the robot's, z = 0), for the draws, the plans and the checks:
    /// to set deft's floor where another planner's is.
    #[arg(long, allow_negative_numbers = true)]
    pub floor_z: Option<f64>,
    /// Also write the JSON report here.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// One problem of a set: the file's shape.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProblemJson {
    pub start: Vec<f64>,
    pub goal: Vec<f64>,
}

/// How a set was drawn (written by `--write`, informational when read back).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DrawnJson {
    pub kind: Draw,
    pub count: usize,
    pub seed: u64,
}

/// A problem set: the `--problems` / `--write` file.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProblemSet {
    pub problems: Vec<ProblemJson>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene: Option<SceneJson>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drawn: Option<DrawnJson>,
}

/// Problems as joints, and the scene they are planned in.
pub struct Problems {
    pub pairs: Vec<(Joints, Joints)>,
    pub scene: Option<Scene>,
    pub drawn: Option<DrawnJson>,
}

fn joints(field: &str, v: &[f64]) -> anyhow::Result<Joints> {
    let q: Joints = v
        .try_into()
        .map_err(|_| anyhow::anyhow!("{field}: {} values, expected {DOF}", v.len()))?;
    if let Some((j, x)) = q.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        bail!("{field}[{j}] is {x}, not a finite number");
    }
    Ok(q)
}

/// Checks a parsed set: every start and goal 7 finite numbers, the scene valid; errors name the field.
pub fn problems_of(set: &ProblemSet) -> anyhow::Result<Problems> {
    if set.problems.is_empty() {
        bail!("problems: empty, give at least one {{\"start\": […], \"goal\": […]}}");
    }
    let pairs = set
        .problems
        .iter()
        .enumerate()
        .map(|(i, p)| {
            Ok((
                joints(&format!("problems[{i}].start"), &p.start)?,
                joints(&format!("problems[{i}].goal"), &p.goal)?,
            ))
        })
        .collect::<anyhow::Result<_>>()?;
    let scene = set
        .scene
        .as_ref()
        .map(Scene::try_from)
        .transpose()
        .map_err(|e| anyhow::anyhow!("scene.{e}"))?;
    Ok(Problems {
        pairs,
        scene,
        drawn: set.drawn.clone(),
    })
}

/// Reads a `--problems` file.
pub fn read_problems(path: &Path) -> anyhow::Result<Problems> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("--problems: cannot read {}", path.display()))?;
    let set: ProblemSet = serde_json::from_str(&text)
        .map_err(|e| anyhow::anyhow!("--problems {}: {e}", path.display()))?;
    problems_of(&set).map_err(|e| anyhow::anyhow!("--problems {}: {e}", path.display()))
}

/// Draws `count` problems of `kind` free in `obstacles`, with the project's samplers.
pub fn draw_problems(
    robot: &Robot,
    obstacles: &Obstacles,
    kind: Draw,
    count: usize,
    seed: u64,
) -> anyhow::Result<Vec<(Joints, Joints)>> {
    let world = CollisionWorld::with_obstacles(robot, obstacles);
    let e = Embodiment::nominal(&robot.limits);
    let cfg = PairConfig::default();
    let mut rng = sampling::rng(seed);
    (0..count)
        .map(|i| {
            let p = match kind {
                Draw::Random => sampling::draw_unconstrained_pair(&world, &e, &mut rng, &cfg),
                Draw::Hard => sampling::draw_hard_unconstrained_pair(&world, &e, &mut rng, &cfg),
            };
            p.map(|p| (p.start, p.goal))
                .map_err(|err| anyhow::anyhow!("--draw {kind:?}: problem {i}: {err}"))
        })
        .collect()
}

/// The set's file shape.
pub fn problem_set(p: &Problems) -> ProblemSet {
    ProblemSet {
        problems: p
            .pairs
            .iter()
            .map(|(s, g)| ProblemJson {
                start: s.to_vec(),
                goal: g.to_vec(),
            })
            .collect(),
        scene: p.scene.as_ref().map(SceneJson::from),
        drawn: p.drawn.clone(),
    }
}

/// Per-problem times of one variant and their summary.
#[derive(Debug, Clone, Serialize)]
pub struct VariantReport {
    pub name: String,
    /// What decides the checks, in words.
    pub checks: String,
    pub smoothing: bool,
    pub problems: usize,
    pub successes: usize,
    /// Problems the straight segment solved (no trees grown).
    pub direct: usize,
    /// Their indices.
    pub direct_indices: Vec<usize>,
    pub median_ms: f64,
    pub p95_ms: f64,
    pub mean_ms: f64,
    pub max_ms: f64,
    /// The median of `repeats` plans, per problem (failed ones included: the time to give up).
    pub times_ms: Vec<f64>,
    /// Indices of the problems not solved, with the reason (the first 20).
    pub failures: Vec<(usize, String)>,
}

/// The checks' throughput: one batch of configurations, amortized.
#[derive(Debug, Clone, Serialize)]
pub struct Throughput {
    pub name: String,
    pub configurations: usize,
    pub free: usize,
    pub ns_per_check: f64,
    pub checks_per_s: f64,
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// The median of `repeats` timings of `f`, and its (last) result.
fn timed<T>(repeats: usize, mut f: impl FnMut() -> T) -> (Duration, T) {
    let mut run = || {
        let t = Instant::now();
        let r = f();
        (t.elapsed(), r)
    };
    let (first, mut last) = run();
    let mut times = vec![first];
    for _ in 1..repeats {
        let (t, r) = run();
        times.push(t);
        last = r;
    }
    times.sort();
    (times[times.len() / 2], last)
}

/// Plans every problem in `world`, each `repeats` times (after one untimed warm-up plan).
pub fn run_variant(
    name: &str,
    world: &CollisionWorld,
    pairs: &[(Joints, Joints)],
    repeats: usize,
    smoothing: bool,
) -> VariantReport {
    let e = Embodiment::nominal(&world.robot().limits);
    let mut base = RrtConfig {
        max_time: None,
        ..RrtConfig::default()
    };
    if !smoothing {
        base.shortcut = ShortcutConfig {
            greedy: false,
            iterations: 0,
            patience: 0,
        };
    }
    let plan = |i: usize| {
        let (s, g) = &pairs[i];
        let cfg = RrtConfig {
            seed: i as u64,
            ..base
        };
        rrt_connect::plan(world, &e, s, g, &cfg)
    };
    let _ = plan(0); // lane model, caches
    let (mut times, mut failures) = (Vec::with_capacity(pairs.len()), Vec::new());
    let (mut successes, mut direct) = (0, Vec::new());
    for i in 0..pairs.len() {
        let (t, r) = timed(repeats, || plan(i));
        times.push(ms(t));
        match r {
            Ok(p) => {
                successes += 1;
                if p.stats.direct {
                    direct.push(i);
                }
            }
            Err(err) if failures.len() < 20 => failures.push((i, err.to_string())),
            Err(_) => {}
        }
    }
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    VariantReport {
        name: name.to_string(),
        checks: world.environment_model(),
        smoothing,
        problems: pairs.len(),
        successes,
        direct: direct.len(),
        direct_indices: direct,
        median_ms: percentile(&sorted, 0.5),
        p95_ms: percentile(&sorted, 0.95),
        mean_ms: sorted.iter().sum::<f64>() / sorted.len() as f64,
        max_ms: sorted[sorted.len() - 1],
        times_ms: times,
        failures,
    }
}

/// `free_flags` over `qs` (median of `repeats`), amortized per configuration.
pub fn throughput(name: &str, world: &CollisionWorld, qs: &[Joints], repeats: usize) -> Throughput {
    let _ = world.free_flags(&qs[..qs.len().min(64)]);
    let (t, flags) = timed(repeats, || world.free_flags(qs));
    let ns = t.as_secs_f64() * 1e9 / qs.len() as f64;
    Throughput {
        name: name.to_string(),
        configurations: qs.len(),
        free: flags.iter().filter(|&&f| f).count(),
        ns_per_check: ns,
        checks_per_s: 1e9 / ns,
    }
}

/// Another planner's paths as deft's checks see them.
#[derive(Debug, Clone, Serialize)]
pub struct PathCheck {
    pub label: String,
    /// What decided (the world's environment model, and whether the real-surface self check ran).
    pub checks: String,
    /// Paths given (problems without one left out).
    pub paths: usize,
    /// Paths with a colliding waypoint or edge (`path_collision` at 0.05 rad).
    pub colliding: usize,
    /// Paths with a waypoint outside the nominal limits (beyond `RANGE_TOL`).
    pub outside_limits: usize,
    /// Problem indices of the colliding paths (the first 20).
    pub colliding_indices: Vec<usize>,
    /// What fails at each colliding path's first colliding configuration (waypoints first, then the
    /// edges at 0.05 rad): `floor`, `self_collision` (the tuned spheres), `self_surface`, `scene`.
    pub failing_checks: std::collections::BTreeMap<&'static str, usize>,
}

/// The first configuration of `path` that is not free: a waypoint, else an edge's interior point.
fn first_collision(world: &CollisionWorld, path: &[Joints], resolution: f64) -> Option<Joints> {
    if let Some(q) = path.iter().find(|q| !world.is_free(q)) {
        return Some(*q);
    }
    path.windows(2).find_map(|w| {
        let steps = interpolation_steps(&w[0], &w[1], resolution);
        (1..steps)
            .map(|k| lerp(&w[0], &w[1], k as f64 / steps as f64))
            .find(|q| !world.is_free(q))
    })
}

/// The checks that fail at `q`.
fn failing_checks(world: &CollisionWorld, q: &Joints) -> Vec<&'static str> {
    let c = world.clearance(q);
    let mut out = Vec::new();
    if c.floor.clearance < 0.0 {
        out.push("floor");
    }
    if c.self_contact.is_some_and(|x| x.distance < 0.0) {
        out.push("self_collision");
    }
    if c.surface.is_some() {
        out.push("self_surface");
    }
    if c.scene.is_some_and(|x| x.distance < 0.0) {
        out.push("scene");
    }
    out
}

type PathsJson = std::collections::BTreeMap<String, Vec<Option<Vec<Vec<f64>>>>>;

/// Checks the paths of `file` (see `--check-paths`) in `world`.
pub fn check_paths(world: &CollisionWorld, file: &Path) -> anyhow::Result<Vec<PathCheck>> {
    let text = std::fs::read_to_string(file)
        .with_context(|| format!("--check-paths: cannot read {}", file.display()))?;
    let all: PathsJson = serde_json::from_str(&text)
        .map_err(|e| anyhow::anyhow!("--check-paths {}: {e}", file.display()))?;
    let e = Embodiment::nominal(&world.robot().limits);
    let tol = deft_classical::RANGE_TOL;
    let outside = |q: &Joints| (0..DOF).any(|j| q[j] < e.q_min[j] - tol || q[j] > e.q_max[j] + tol);
    let mut out = Vec::new();
    for (label, paths) in &all {
        let surface = world.robot().surface().is_some();
        let mut c = PathCheck {
            label: label.clone(),
            checks: format!("{}; self_surface {surface}", world.environment_model()),
            paths: 0,
            colliding: 0,
            outside_limits: 0,
            colliding_indices: Vec::new(),
            failing_checks: Default::default(),
        };
        for (i, p) in paths.iter().enumerate() {
            let Some(p) = p else { continue };
            let qs = p
                .iter()
                .enumerate()
                .map(|(k, q)| joints(&format!("--check-paths {label}[{i}][{k}]"), q))
                .collect::<anyhow::Result<Vec<_>>>()?;
            c.paths += 1;
            c.outside_limits += qs.iter().any(outside) as usize;
            if deft_classical::path_collision(world, &qs, DEFAULT_RESOLUTION).is_some() {
                c.colliding += 1;
                let q = first_collision(world, &qs, DEFAULT_RESOLUTION);
                for name in q.map(|q| failing_checks(world, &q)).unwrap_or_default() {
                    *c.failing_checks.entry(name).or_default() += 1;
                }
                if c.colliding_indices.len() < 20 {
                    c.colliding_indices.push(i);
                }
            }
        }
        out.push(c);
    }
    Ok(out)
}

/// The worlds compared: `(name, robot, scalar)`.
fn variants(args: &Args, robot: &Robot) -> Vec<(String, Robot, bool)> {
    let mut v = vec![("lanes".to_string(), robot.clone(), false)];
    if args.scalar {
        v.push(("scalar".to_string(), robot.clone(), true));
    }
    if args.without_surface {
        v.push((
            "lanes_without_surface".to_string(),
            robot.with_surface(None),
            false,
        ));
    }
    v
}

fn load(args: &Args, robot: &Robot) -> anyhow::Result<Problems> {
    if let Some(path) = &args.problems {
        return read_problems(path);
    }
    let Some(kind) = args.draw else {
        bail!("give --problems FILE or --draw random|hard");
    };
    if args.count == 0 {
        bail!("--count: 0, draw at least one problem");
    }
    let scene = match &args.scene {
        Some(p) => Some(
            Scene::from_json_file(p)
                .map_err(|e| anyhow::anyhow!("--scene {}: {e}", p.display()))?,
        ),
        None => None,
    };
    let obstacles = Obstacles::new(scene.clone().map(Arc::new), vec![]);
    let pairs = draw_problems(robot, &obstacles, kind, args.count, args.seed)?;
    Ok(Problems {
        pairs,
        scene,
        drawn: Some(DrawnJson {
            kind,
            count: args.count,
            seed: args.seed,
        }),
    })
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    if args.repeats == 0 {
        bail!("--repeats: 0, plan each problem at least once");
    }
    let mut robot = Robot::panda()?;
    if let Some(z) = args.floor_z {
        if !z.is_finite() {
            bail!("--floor-z: {z} is not a finite number");
        }
        robot.floor_z = z; // a fresh robot: its lane model is built from it on first use
    }
    let problems = load(&args, &robot)?;
    if let Some(path) = &args.write {
        let text = serde_json::to_string_pretty(&problem_set(&problems))?;
        std::fs::write(path, text + "\n")
            .with_context(|| format!("--write: cannot write {}", path.display()))?;
        eprintln!(
            "wrote {} problems to {}",
            problems.pairs.len(),
            path.display()
        );
    }
    if args.write_only {
        return Ok(ExitCode::SUCCESS);
    }
    let obstacles = Obstacles::new(problems.scene.clone().map(Arc::new), vec![]);
    if let Some(file) = &args.check_paths {
        let mut checks = check_paths(&CollisionWorld::with_obstacles(&robot, &obstacles), file)?;
        if args.without_surface {
            let bare = robot.with_surface(None);
            let mut more = check_paths(&CollisionWorld::with_obstacles(&bare, &obstacles), file)?;
            more.iter_mut().for_each(|c| c.label += "_without_surface");
            checks.extend(more);
        }
        let out = serde_json::json!({ "problems": problems.pairs.len(), "path_checks": checks });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(ExitCode::SUCCESS);
    }
    let e = Embodiment::nominal(&robot.limits);
    let mut rng = sampling::rng(args.seed ^ 0x7468_726f_7567_6870);
    let qs: Vec<Joints> = (0..args.throughput)
        .map(|_| sampling::uniform_configuration(&e, &mut rng))
        .collect();
    let (mut reports, mut rates) = (Vec::new(), Vec::new());
    for (name, r, scalar) in variants(&args, &robot) {
        let mut world = CollisionWorld::with_obstacles(&r, &obstacles);
        if scalar {
            world = world.one_at_a_time();
        }
        reports.push(run_variant(
            &name,
            &world,
            &problems.pairs,
            args.repeats,
            true,
        ));
        if args.search_only {
            let n = format!("{name}_search_only");
            reports.push(run_variant(
                &n,
                &world,
                &problems.pairs,
                args.repeats,
                false,
            ));
        }
        if !qs.is_empty() {
            rates.push(throughput(&name, &world, &qs, args.repeats));
        }
    }
    let out = serde_json::json!({
        "problems": problems.pairs.len(),
        "repeats": args.repeats,
        "scene_objects": problems.scene.as_ref().map_or(0, Scene::len),
        "drawn": problems.drawn,
        "rrt_config": RrtConfig { max_time: None, ..RrtConfig::default() },
        "seed_per_problem": "the problem's index",
        "variants": reports,
        "throughput": rates,
    });
    let text = serde_json::to_string_pretty(&out)?;
    println!("{text}");
    if let Some(path) = &args.out {
        std::fs::write(path, text + "\n")
            .with_context(|| format!("--out: cannot write {}", path.display()))?;
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;
    use deft_core::robot::READY;

    fn temp(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("deft-bench-rrt-{}-{name}", std::process::id()))
    }

    #[test]
    fn a_bad_problem_set_names_the_field() {
        let set: ProblemSet = serde_json::from_str(
            r#"{"problems": [{"start": [0,0,0,-1,0,1,0], "goal": [0,0,0,-1,0,1,0]},
                             {"start": [0,0,0,-1,0,1,0], "goal": [0,0,0,-1,0,1]}]}"#,
        )
        .unwrap();
        let e = problems_of(&set).err().unwrap().to_string();
        assert_eq!(e, "problems[1].goal: 6 values, expected 7");
        let set: ProblemSet = serde_json::from_str(
            r#"{"problems": [{"start": [0,0,0,-1,0,1,0], "goal": [0,0,0,-1,0,1,0]}],
                "scene": {"objects": [{"id": "b", "box": {"size": [1, 1]}}]}}"#,
        )
        .unwrap();
        let e = problems_of(&set).err().unwrap().to_string();
        assert!(e.starts_with("scene.objects[0]"), "{e}");
        assert!(serde_json::from_str::<ProblemSet>(r#"{"problems": [], "extra": 1}"#).is_err());
    }

    #[test]
    fn drawn_hard_problems_collide_straight_and_survive_the_file() {
        let robot = Robot::panda().unwrap();
        let pairs = draw_problems(&robot, &Obstacles::default(), Draw::Hard, 3, 7).unwrap();
        let world = CollisionWorld::new(&robot);
        for (s, g) in &pairs {
            assert!(world.is_free(s) && world.is_free(g));
            assert!(!world.segment_is_free(s, g, DEFAULT_RESOLUTION));
        }
        let problems = Problems {
            pairs: pairs.clone(),
            scene: None,
            drawn: None,
        };
        let path = temp("set.json");
        std::fs::write(
            &path,
            serde_json::to_string(&problem_set(&problems)).unwrap(),
        )
        .unwrap();
        let back = read_problems(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert_eq!(back.pairs, pairs);
        let r = run_variant("lanes", &world, &pairs, 1, true);
        assert_eq!((r.problems, r.successes, r.direct), (3, 3, 0));
        assert_eq!(r.times_ms.len(), 3);
    }

    #[test]
    fn another_planners_paths_are_checked_and_the_failing_check_named() {
        let path = temp("paths.json");
        let mut up = READY;
        up[0] += 0.3;
        let paths = serde_json::json!({"a": [[READY.to_vec(), up.to_vec()], null]});
        std::fs::write(&path, paths.to_string()).unwrap();
        let robot = Robot::panda().unwrap();
        let c = check_paths(&CollisionWorld::new(&robot), &path).unwrap();
        assert_eq!((c[0].paths, c[0].colliding, c[0].outside_limits), (1, 0, 0));
        let mut high = Robot::panda().unwrap();
        high.floor_z = 2.0; // above the whole arm
        let c = check_paths(&CollisionWorld::new(&high), &path).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert_eq!(
            (c[0].colliding, c[0].colliding_indices.clone()),
            (1, vec![0])
        );
        assert_eq!(c[0].failing_checks.get("floor"), Some(&1));
    }
}
