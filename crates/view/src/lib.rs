//! A self-contained 3D view of a plan — one HTML file that opens offline in any browser.
//!
//! [`ViewData`] is everything the page draws, computed here in Rust so that the page needs no
//! kinematics of its own: the arm's real surface (`models/panda.surface-points.json`, subsampled on a
//! voxel grid to at most [`MAX_POINTS`] points, in link frames), the link poses of every waypoint from
//! [`Robot::frames`] (the same FK the validator uses), the TCP path, the floor, the scene's objects, for
//! constrained tasks the plane and the line, a pose goal and its tolerance, and every check of the
//! validator's [`Report`] with where it failed resolved to a drawn state (a waypoint, or the
//! interpolated configuration of a segment + fraction, with its own exact link poses) and the names
//! to highlight (links, object).
//!
//! [`render_html`] writes the page: `view.html` (the template, CSS and the page's script) with the
//! vendored three.js (`vendor/three/`, npm `three@0.170.0`, MIT) and the data inlined. A
//! Content-Security-Policy of `default-src 'none'` forbids every network request; the page writes its
//! state into `<body data-status=…>` (`view-ok`, or `view-error: …` on any error or CSP violation),
//! which is what the headless-browser test reads.
//!
//! Scene shapes are drawn by kind ([`ShapeView`]: box, sphere, cylinder, mesh); a new shape is one
//! more variant there and one more case of the page's `makeObject`.

use deft_core::pose::Pose;
use deft_core::problem::{Problem, Task};
use deft_core::robot::{Obstacles, Robot, Transform, lerp};
use deft_core::scene::Shape;
use deft_core::trajectory::Trajectory;
use deft_core::validate::{Check, Report};
use nalgebra::{Point3, UnitQuaternion};
use serde::Serialize;
use std::collections::HashMap;

/// The three.js build inlined into every page.
const THREE_JS: &str = include_str!("vendor/three/three-0.170.0.module.min.js");
/// Its npm version (pinned).
pub const THREE_VERSION: &str = "0.170.0";
/// The page template (CSS + script; `/*@THREE@*/` and `/*@DATA@*/` are replaced).
const TEMPLATE: &str = include_str!("view.html");

/// Most surface points drawn for the whole arm (the voxel grid is coarsened until they fit).
pub const MAX_POINTS: usize = 6000;
/// The finest voxel side of the surface subsampling, m.
const FINEST_VOXEL: f64 = 0.008;
/// TCP path samples per segment (joint-space interpolation, as the validator's sweep).
const PATH_STEPS: usize = 4;

/// Why no page was written.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    #[error("the robot has no surface points to draw (the Panda has: Robot::panda)")]
    NoSurface,
    #[error("the trajectory has no waypoints")]
    Empty,
    #[error("the vendored three.js does not end with its export list")]
    ThreeShape,
    #[error("view data: {0}")]
    Json(#[from] serde_json::Error),
    #[error("cannot write {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
}

/// A drawn link: its name and surface points in its own frame (mm, integers, flat x, y, z).
#[derive(Debug, Clone, Serialize)]
pub struct LinkView {
    pub name: String,
    pub points_mm: Vec<i32>,
}

/// A scene object as the page draws it: id, pose `[x, y, z, qx, qy, qz, qw]` (m, base frame) and shape.
#[derive(Debug, Clone, Serialize)]
pub struct ObjectView {
    pub id: String,
    pub pose: [f64; 7],
    #[serde(flatten)]
    pub shape: ShapeView,
}

/// A shape's drawing parameters, by kind (the page's `makeObject` has one case per variant).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ShapeView {
    /// Full extents along x, y, z, m.
    Box {
        size: [f64; 3],
    },
    Sphere {
        radius: f64,
    },
    /// Axis along the object's z.
    Cylinder {
        radius: f64,
        height: f64,
    },
    /// A triangle mesh in the object's frame: vertices flat x, y, z (m, 0.1 mm), triangles flat
    /// vertex indices.
    Mesh {
        vertices: Vec<f64>,
        triangles: Vec<u32>,
    },
}

impl From<&Shape> for ShapeView {
    fn from(s: &Shape) -> Self {
        match s {
            Shape::Box { size } => ShapeView::Box { size: *size },
            Shape::Sphere { radius } => ShapeView::Sphere { radius: *radius },
            Shape::Cylinder { radius, height } => ShapeView::Cylinder {
                radius: *radius,
                height: *height,
            },
            Shape::Mesh(m) => ShapeView::Mesh {
                vertices: m.vertices().iter().flatten().map(|&c| r4(c)).collect(),
                triangles: m.triangles().iter().flatten().copied().collect(),
            },
        }
    }
}

/// The constrained task's references (the validator's `plane`, `line`): the TCP stays at the start's
/// height `z`, its x, y on the segment from `a` to `b` (the start's and goal's TCP).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ConstraintView {
    pub z: f64,
    pub a: [f64; 2],
    pub b: [f64; 2],
}

/// A pose goal: the TCP target and its position tolerance (drawn as a sphere).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GoalPoseView {
    pub pose: [f64; 7],
    pub position_tolerance: f64,
    pub orientation_tolerance: f64,
}

/// One check of the report, with where to look.
#[derive(Debug, Clone, Serialize)]
pub struct CheckView {
    #[serde(flatten)]
    pub check: Check,
    /// The drawn state to show: an index into [`ViewData::states`] (a waypoint, or after the
    /// waypoints the interpolated configuration of `at.segment` + `at.fraction`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub state: Option<usize>,
    /// The waypoint the time slider moves to (the state's waypoint, or the nearest one).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub waypoint: Option<usize>,
    /// Drawn links to highlight (a link pair, a link, the link a failing joint moves).
    pub links: Vec<String>,
    /// Scene objects to highlight.
    pub objects: Vec<String>,
}

/// Everything the page draws. States are link poses: per drawn link (the order of `links`) `[x, y, z,
/// qx, qy, qz, qw]` flattened, then the TCP's (what held objects hang from); the first `times.len()`
/// states are the waypoints.
#[derive(Debug, Clone, Serialize)]
pub struct ViewData {
    pub title: String,
    pub three: &'static str,
    pub links: Vec<LinkView>,
    pub times: Vec<f64>,
    pub states: Vec<Vec<f64>>,
    /// What each state is (`waypoint 3`, `segment 30 + 0.40`).
    pub state_labels: Vec<String>,
    /// TCP positions along the path (waypoints and joint-space interpolation between them), flat x, y, z.
    pub tcp_path: Vec<f64>,
    pub floor_z: f64,
    pub objects: Vec<ObjectView>,
    /// Objects held at the TCP: `pose` is `tcp_from_object`.
    pub attached: Vec<ObjectView>,
    pub padding: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub task: Option<Task>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub constraint: Option<ConstraintView>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub goal_pose: Option<GoalPoseView>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub valid: Option<bool>,
    pub checks: Vec<CheckView>,
}

/// What a view is made of; only the trajectory is required.
pub struct ViewInput<'a> {
    pub robot: &'a Robot,
    pub trajectory: &'a Trajectory,
    pub problem: Option<&'a Problem>,
    pub obstacles: &'a Obstacles,
    pub report: Option<&'a Report>,
    pub goal_pose: Option<GoalPoseView>,
    pub title: String,
}

fn r4(x: f64) -> f64 {
    (x * 1e4).round() / 1e4
}

fn r5(x: f64) -> f64 {
    (x * 1e5).round() / 1e5
}

/// `[x, y, z, qx, qy, qz, qw]`, rounded (0.1 mm, 1e-5).
pub fn pose7(t: &Transform) -> [f64; 7] {
    let q = UnitQuaternion::from_rotation_matrix(&t.rotation);
    [
        r4(t.translation.x),
        r4(t.translation.y),
        r4(t.translation.z),
        r5(q.i),
        r5(q.j),
        r5(q.k),
        r5(q.w),
    ]
}

fn pose7_of(p: &Pose) -> [f64; 7] {
    pose7(&p.transform())
}

/// The links drawn: every link with surface points, subsampled on one voxel grid (the first point of
/// each occupied voxel, in the file's order: deterministic), coarsened until at most [`MAX_POINTS`].
pub fn surface_links(robot: &Robot) -> Result<Vec<(usize, LinkView)>, ViewError> {
    let surface = robot.surface().ok_or(ViewError::NoSurface)?;
    let mut voxel = FINEST_VOXEL;
    loop {
        let mut out = Vec::new();
        let mut total = 0;
        for ls in surface.links.iter().flatten() {
            let mut seen = std::collections::HashSet::new();
            let mut pts = Vec::new();
            for p in ls.points() {
                let key = (
                    (p.x / voxel).floor() as i64,
                    (p.y / voxel).floor() as i64,
                    (p.z / voxel).floor() as i64,
                );
                if seen.insert(key) {
                    pts.extend([p.x, p.y, p.z].map(|c| (c * 1e3).round() as i32));
                }
            }
            total += pts.len() / 3;
            out.push((
                ls.link,
                LinkView {
                    name: robot.links[ls.link].name.clone(),
                    points_mm: pts,
                },
            ));
        }
        if total <= MAX_POINTS {
            return Ok(out);
        }
        voxel *= 1.1;
    }
}

/// The drawn links' poses at `q`, then the TCP's, flattened.
fn state(robot: &Robot, drawn: &[usize], q: &deft_core::Joints) -> Vec<f64> {
    let frames = robot.frames(q);
    drawn
        .iter()
        .chain(std::iter::once(&robot.tcp_link()))
        .flat_map(|&l| pose7(&robot.link_pose(&frames, l)))
        .collect()
}

/// The TCP's path through `q`: `PATH_STEPS` points per segment (the last waypoint once), flat
/// x, y, z in m.
fn tcp_path(robot: &Robot, q: &[deft_core::Joints]) -> Vec<f64> {
    let tcp = robot.tcp_link();
    let mut tcp_path = Vec::new();
    for k in 0..q.len() {
        let steps = if k + 1 < q.len() { PATH_STEPS } else { 1 };
        for i in 0..steps {
            let c = if i == 0 {
                q[k]
            } else {
                lerp(&q[k], &q[k + 1], i as f64 / steps as f64)
            };
            let p = robot.link_pose(&robot.frames(&c), tcp).translation;
            tcp_path.extend([r4(p.x), r4(p.y), r4(p.z)]);
        }
    }
    tcp_path
}

/// The scene's objects as drawn, and its padding (none without a scene).
fn scene_objects(obstacles: &Obstacles) -> (Vec<ObjectView>, f64) {
    match obstacles.scene() {
        Some(s) => (
            s.objects()
                .iter()
                .map(|o| ObjectView {
                    id: o.id.clone(),
                    pose: pose7_of(&o.pose),
                    shape: ShapeView::from(&o.shape),
                })
                .collect(),
            s.padding(),
        ),
        None => (Vec::new(), 0.0),
    }
}

/// The attached objects as drawn, each posed in the TCP frame.
fn attached_objects(obstacles: &Obstacles) -> Vec<ObjectView> {
    obstacles
        .attached()
        .iter()
        .map(|a| {
            let o = a.object();
            ObjectView {
                id: o.id.clone(),
                pose: pose7_of(&o.pose_in_tcp),
                shape: ShapeView::from(&o.shape),
            }
        })
        .collect()
}

/// A constrained problem's plane and line: the start's TCP height, its and the goal's x, y.
fn constraint_view(robot: &Robot, p: &Problem) -> ConstraintView {
    let s = robot.tcp(&p.start).translation;
    let g = robot.tcp(&p.goal).translation;
    ConstraintView {
        z: r4(s.z),
        a: [r4(s.x), r4(s.y)],
        b: [r4(g.x), r4(g.y)],
    }
}

/// Every check of `report` with where it points: the state to show (a waypoint, or a state between
/// two appended to `states` and `state_labels`), the nearest waypoint, the drawn links and the
/// objects it names.
fn check_views(
    robot: &Robot,
    links: &[(usize, LinkView)],
    q: &[deft_core::Joints],
    report: Option<&Report>,
    states: &mut Vec<Vec<f64>>,
    state_labels: &mut Vec<String>,
) -> Vec<CheckView> {
    let drawn: Vec<usize> = links.iter().map(|(i, _)| *i).collect();
    // The link a joint moves: the first drawn link hanging from the joint's child frame.
    let moved_by: HashMap<usize, String> = drawn
        .iter()
        .rev()
        .map(|&l| (robot.links[l].moving_frame, robot.links[l].name.clone()))
        .collect();
    let drawn_names: Vec<&str> = links.iter().map(|(_, l)| l.name.as_str()).collect();
    let mut checks = Vec::new();
    for c in report.map(|r| r.checks.as_slice()).unwrap_or(&[]) {
        let mut view = CheckView {
            check: c.clone(),
            state: None,
            waypoint: None,
            links: Vec::new(),
            objects: Vec::new(),
        };
        if let Some(at) = &c.at {
            if let Some(w) = at.waypoint.filter(|&w| w < q.len()) {
                view.state = Some(w);
                view.waypoint = Some(w);
            } else if let Some(k) = at.segment.filter(|&k| k + 1 < q.len()) {
                let f = at.fraction.unwrap_or(0.0).clamp(0.0, 1.0);
                states.push(state(robot, &drawn, &lerp(&q[k], &q[k + 1], f)));
                state_labels.push(format!("segment {k} + {f:.2}"));
                view.state = Some(states.len() - 1);
                view.waypoint = Some(if f < 0.5 { k } else { k + 1 });
            }
            let mut names: Vec<String> = at.links.iter().flatten().cloned().collect();
            names.extend(at.link.iter().cloned());
            if let Some(j) = at.joint
                && let Some(n) = moved_by.get(&(j + 1))
            {
                names.push(n.clone());
            }
            view.links = names
                .into_iter()
                .filter(|n| drawn_names.contains(&n.as_str()))
                .collect();
            view.objects = at.object.iter().chain(&at.attached).cloned().collect();
        }
        checks.push(view);
    }
    checks
}

impl ViewData {
    /// The page's data for `input`.
    pub fn new(input: &ViewInput) -> Result<ViewData, ViewError> {
        let robot = input.robot;
        let traj = input.trajectory;
        if traj.is_empty() {
            return Err(ViewError::Empty);
        }
        let links = surface_links(robot)?;
        let drawn: Vec<usize> = links.iter().map(|(i, _)| *i).collect();
        let q = &traj.positions;
        let mut states: Vec<Vec<f64>> = q.iter().map(|c| state(robot, &drawn, c)).collect();
        let mut state_labels: Vec<String> = (0..q.len()).map(|k| format!("waypoint {k}")).collect();
        let tcp_path = tcp_path(robot, q);
        let (objects, padding) = scene_objects(input.obstacles);
        let attached = attached_objects(input.obstacles);
        let constraint = input
            .problem
            .filter(|p| p.task == Task::Constrained)
            .map(|p| constraint_view(robot, p));
        let checks = check_views(
            robot,
            &links,
            q,
            input.report,
            &mut states,
            &mut state_labels,
        );
        Ok(ViewData {
            title: input.title.clone(),
            three: THREE_VERSION,
            links: links.into_iter().map(|(_, l)| l).collect(),
            times: traj.times.iter().map(|&t| r4(t)).collect(),
            states,
            state_labels,
            tcp_path,
            floor_z: robot.floor_z,
            objects,
            attached,
            padding,
            task: input.problem.map(|p| p.task),
            constraint,
            goal_pose: input.goal_pose,
            valid: input.report.map(|r| r.valid),
            checks,
        })
    }

    /// The world-frame points of the drawn arm at state `s` (for tests: where the arm is).
    pub fn arm_points(&self, s: usize) -> Vec<Point3<f64>> {
        let mut out = Vec::new();
        let Some(st) = self.states.get(s) else {
            return out;
        };
        for (l, link) in self.links.iter().enumerate() {
            let p = &st[7 * l..7 * l + 7];
            let q =
                UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(p[6], p[3], p[4], p[5]));
            for c in link.points_mm.chunks_exact(3) {
                let local = nalgebra::Vector3::new(c[0] as f64, c[1] as f64, c[2] as f64) * 1e-3;
                out.push(Point3::from(
                    q * local + nalgebra::Vector3::new(p[0], p[1], p[2]),
                ));
            }
        }
        out
    }
}

/// `export{a as B,…};` at the end of the module build → `globalThis.THREE={B:a,…};`, so the build runs
/// as an inline module script and the page's own script (a second one) reads `THREE`.
fn three_as_global() -> Result<String, ViewError> {
    let src = THREE_JS.trim_end();
    let start = src.rfind("export{").ok_or(ViewError::ThreeShape)?;
    let list = src[start + "export{".len()..]
        .strip_suffix("};")
        .ok_or(ViewError::ThreeShape)?;
    let mut out = String::with_capacity(src.len() + 64);
    out.push_str(&src[..start]);
    out.push_str("globalThis.THREE={");
    for (i, item) in list.split(',').enumerate() {
        let (local, exported) = match item.split_once(" as ") {
            Some((l, e)) => (l.trim(), e.trim()),
            None => (item.trim(), item.trim()),
        };
        if local.is_empty()
            || !exported
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_')
        {
            return Err(ViewError::ThreeShape);
        }
        if i > 0 {
            out.push(',');
        }
        out.push_str(exported);
        out.push(':');
        out.push_str(local);
    }
    out.push_str("};");
    if out.contains("</script") {
        return Err(ViewError::ThreeShape);
    }
    Ok(out)
}

/// JSON that is safe inside a `<script>` element: every `<` (only possible inside strings) escaped.
fn script_json(data: &ViewData) -> Result<String, ViewError> {
    Ok(serde_json::to_string(data)?.replace('<', "\\u003c"))
}

/// The page: the template with three.js and the data inlined.
pub fn render_html(data: &ViewData) -> Result<String, ViewError> {
    let three = three_as_global()?;
    let json = script_json(data)?;
    let title: String = data
        .title
        .chars()
        .map(|c| match c {
            '<' => "&lt;".to_string(),
            '>' => "&gt;".to_string(),
            '&' => "&amp;".to_string(),
            c => c.to_string(),
        })
        .collect();
    Ok(TEMPLATE
        .replacen("@TITLE@", &title, 1)
        .replacen("/*@THREE@*/", &three, 1)
        .replacen("/*@DATA@*/", &json, 1))
}

/// Build the page for `input` and write it to `path`; returns its size in bytes.
pub fn write_view(path: &std::path::Path, input: &ViewInput) -> Result<usize, ViewError> {
    let html = render_html(&ViewData::new(input)?)?;
    std::fs::write(path, &html).map_err(|source| ViewError::Io {
        path: path.display().to_string(),
        source,
    })?;
    Ok(html.len())
}

#[cfg(test)]
mod tests;
