//! The robot model: loaded from `models/panda.urdf` (kinematic chain, position and velocity limits,
//! the tuned self-collision spheres) and `models/panda.robot.json` (what URDF has no field for:
//! acceleration and jerk limits, the checked self-collision pairs, the floor links, the TCP frame, and
//! the covering sphere model for environment checks).
//!
//! Two sphere models per link: [`Link::spheres`], the tuned self-collision spheres of PANDA.md (fast,
//! not an enclosure: the real surface sticks out of them by up to 26 mm), and
//! [`Link::environment_spheres`], the covering model (`panda-covering-v2`: the tuned spheres inflated by
//! `scripts/fit_environment_spheres.py` until every point of the real surface, sampled in
//! `models/panda.surface-points.json`, is inside), which the floor check (and the scene checks) use,
//! grown by the robot padding ([`Robot::robot_padding`]).
//!
//! Nothing about the robot is hard-coded outside those two files: [`Robot::panda`] parses copies of them
//! embedded in the binary, [`Robot::from_files`] parses them from disk.

mod checks;
mod collision;
mod kinematics;
mod lanes;
mod load;
mod probe;
mod surface;
mod surface_tree;
mod world;

pub use collision::{Contact, FloorContact, interpolation_steps, lerp};
pub use kinematics::{Frames, MatrixPose, rotation_vector};
pub(crate) use lanes::{Beyond, Gaps};
pub use lanes::{LANES, MARGIN as LANE_MARGIN};
pub use probe::WorldProbe;
pub use surface::surface_contact_configuration;
pub use surface::{
    LinkSurface, PANDA_SURFACE_POINTS, PANDA_SURFACE_POINTS_FILE, SurfaceAudit, SurfaceClearance,
    SurfaceError, SurfacePoints,
};
pub use surface_tree::PointTree;
pub use world::{
    Clearance, CollisionWorld, FixedDistances, Obstacles, REAL_SURFACE_BELOW, SceneContact,
};

pub use crate::transform::Transform;
use nalgebra::{Point3, Unit, Vector3};
use std::path::Path;
use std::sync::{Arc, OnceLock};

/// Number of actuated joints. The service is built for the 7-DoF Panda; the loader refuses any other
/// URDF so that fixed-size arrays can be used on the hot paths (FK, collision, validation).
pub const DOF: usize = 7;

/// The Panda's ready pose `[0, −π/4, 0, −3π/4, 0, π/2, π/4]` (PANDA.md's reference configuration: TCP
/// at (0.30689, 0, 0.48688) m pointing down, collision free, inside the nominal limits). Examples,
/// tests and benchmarks start from it; it is defined here once.
pub const READY: Joints = [
    0.0,
    -std::f64::consts::FRAC_PI_4,
    0.0,
    -3.0 * std::f64::consts::FRAC_PI_4,
    0.0,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_4,
];

/// One value per actuated joint.
pub type Joints = [f64; DOF];

/// The embedded robot description (the files under `models/`).
pub const PANDA_URDF: &str = include_str!("../../../../models/panda.urdf");
/// The embedded robot extras (acceleration/jerk limits, collision pairs).
pub const PANDA_EXTRAS: &str = include_str!("../../../../models/panda.robot.json");

/// Errors while loading a robot description.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("URDF: {0}")]
    Urdf(String),
    #[error("robot extras JSON: {0}")]
    Extras(String),
    #[error("expected {required} actuated (revolute) joints in a serial chain, found {found}")]
    JointCount { found: usize, required: usize },
    #[error("unknown link `{0}`")]
    UnknownLink(String),
    #[error("joint `{joint}`: {reason}")]
    Joint { joint: String, reason: String },
    #[error("environment model: link `{link}`: {reason}")]
    Environment { link: String, reason: String },
    #[error("robot padding {padding} m: must be a finite number in [0, {max}] m")]
    Padding { padding: f64, max: f64 },
    #[error("the embedded surface points: {0}")]
    Surface(#[source] Arc<SurfaceError>),
}

/// The largest robot padding accepted, m: beyond it the arm could not move near anything.
pub const MAX_ROBOT_PADDING: f64 = 0.1;

/// The robot's nominal limits, per joint, in rad, rad/s, rad/s², rad/s³.
#[derive(Debug, Clone, PartialEq)]
pub struct NominalLimits {
    pub q_min: Joints,
    pub q_max: Joints,
    pub qd_max: Joints,
    pub qdd_max: Joints,
    pub jerk_max: Joints,
}

/// A collision sphere, its centre in its link's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sphere {
    pub center: Point3<f64>,
    pub radius: f64,
}

/// A link of the model: which moving frame it hangs from and at which fixed offset.
#[derive(Debug, Clone)]
pub struct Link {
    pub name: String,
    /// Index into [`Frames`]' moving frames: 0 is the base, i is the child of actuated joint i.
    pub moving_frame: usize,
    /// `moving_from_link`: the fixed transform from the moving frame to this link.
    pub moving_from_link: Transform,
    /// The tuned self-collision spheres (PANDA.md).
    pub spheres: Vec<Sphere>,
    /// A sphere enclosing all of `spheres` (radius 0 when the link has none).
    pub bounding: Sphere,
    /// The covering model's spheres: every point of the link's real surface lies inside one of them
    /// (without the robot padding, which the checks add).
    pub environment_spheres: Vec<Sphere>,
    /// A sphere enclosing all of `environment_spheres` (radius 0 when the link has none).
    pub environment_bounding: Sphere,
}

#[derive(Debug, Clone)]
struct RevoluteJoint {
    /// `parent_from_joint`: origin of the joint in the parent's moving frame (fixed links folded in).
    origin: Transform,
    axis: Unit<Vector3<f64>>,
    /// Axis is +z (every Panda joint): rotation built without the general Rodrigues formula.
    axis_is_z: bool,
}

/// The kinematic and collision model of the arm.
#[derive(Debug, Clone)]
pub struct Robot {
    pub name: String,
    pub joint_names: Vec<String>,
    pub limits: NominalLimits,
    joints: Vec<RevoluteJoint>,
    pub links: Vec<Link>,
    /// Checked self-collision pairs, as indices into `links`.
    pub collision_pairs: Vec<(usize, usize)>,
    /// Links whose environment spheres must stay above the floor.
    pub floor_links: Vec<usize>,
    pub floor_z: f64,
    /// The covering model's name (`panda-covering-v2`), reported by the validator.
    pub environment_model: String,
    /// Metres added to every environment sphere's radius in the environment checks (floor, scene):
    /// 0 for a loaded robot, set with [`Robot::with_robot_padding`].
    robot_padding: f64,
    /// The real surface's points (`models/panda.surface-points.json` for [`Robot::panda`]): what the
    /// validator's `self_surface` check bounds the checked pairs' real distances with. `None` for a
    /// robot loaded from files (the check is then absent), set with [`Robot::with_surface`].
    surface: Option<Arc<SurfacePoints>>,
    /// The kinematics and spheres in `f32` lanes ([`lanes::LaneModel`]), built on first use; reset by
    /// [`Robot::with_surface`] (the surface cuts depend on the points).
    lanes: Arc<OnceLock<Option<lanes::LaneModel>>>,
    /// Start of each link's spheres in the checker's flat sphere buffer.
    sphere_offsets: Vec<usize>,
    /// Start of each link's environment spheres in the checker's flat buffer of those.
    environment_offsets: Vec<usize>,
    flange: usize,
    tcp: usize,
}

impl Robot {
    /// The Panda from the description embedded in the binary (`models/panda.urdf`, `models/panda.robot.json`).
    pub fn panda() -> Result<Self, RobotError> {
        // Parsed once per process (about 270k points); every Panda shares them.
        static SURFACE: OnceLock<Result<Arc<SurfacePoints>, Arc<SurfaceError>>> = OnceLock::new();
        let robot = Self::from_strs(PANDA_URDF, PANDA_EXTRAS)?;
        let surface = SURFACE
            .get_or_init(|| {
                SurfacePoints::from_json(&robot, PANDA_SURFACE_POINTS)
                    .map(Arc::new)
                    .map_err(Arc::new)
            })
            .clone()
            .map_err(RobotError::Surface)?;
        Ok(robot.with_surface(Some(surface)))
    }

    /// The lane model of this robot (`None`: the scalar path decides everything).
    pub(crate) fn lanes(&self) -> Option<&lanes::LaneModel> {
        self.lanes
            .get_or_init(|| lanes::LaneModel::new(self))
            .as_ref()
    }

    /// The real surface's points the `self_surface` check uses, if this robot has them.
    pub fn surface(&self) -> Option<&SurfacePoints> {
        self.surface.as_deref()
    }

    /// This robot with `surface` as its real surface's points (`None`: no `self_surface` check).
    pub fn with_surface(&self, surface: Option<Arc<SurfacePoints>>) -> Robot {
        Robot {
            surface,
            lanes: Arc::default(),
            ..self.clone()
        }
    }

    /// Load from a URDF file and its extras JSON.
    pub fn from_files(urdf: &Path, extras: &Path) -> Result<Self, RobotError> {
        let read = |p: &Path| {
            std::fs::read_to_string(p).map_err(|source| RobotError::Io {
                path: p.display().to_string(),
                source,
            })
        };
        Self::from_strs(&read(urdf)?, &read(extras)?)
    }

    pub fn link_index(&self, name: &str) -> Option<usize> {
        self.links.iter().position(|l| l.name == name)
    }

    /// Total number of collision spheres.
    pub fn sphere_count(&self) -> usize {
        self.links.iter().map(|l| l.spheres.len()).sum()
    }

    /// The covering model's spheres of `link` (link frame, radius without the padding): the spheres
    /// the floor check uses, and the ones to check scene objects against (each radius grown by
    /// [`Robot::robot_padding`]; [`deft_core::robot::WorldProbe::environment_spheres`] gives them in the
    /// world frame with the padding added).
    pub fn environment_spheres(&self, link: usize) -> &[Sphere] {
        &self.links[link].environment_spheres
    }

    /// The metres every environment sphere grows by in the environment checks.
    pub fn robot_padding(&self) -> f64 {
        self.robot_padding
    }

    /// This robot with `padding` metres on every environment sphere (floor and scene checks;
    /// self-collision is unchanged), refused outside [0, [`MAX_ROBOT_PADDING`]].
    pub fn with_robot_padding(&self, padding: f64) -> Result<Robot, RobotError> {
        if !(padding.is_finite() && (0.0..=MAX_ROBOT_PADDING).contains(&padding)) {
            return Err(RobotError::Padding {
                padding,
                max: MAX_ROBOT_PADDING,
            });
        }
        Ok(Robot {
            robot_padding: padding,
            ..self.clone()
        })
    }

    /// Whether q lies inside the nominal position limits (with `tol` rad of slack).
    pub fn within_nominal(&self, q: &Joints, tol: f64) -> bool {
        (0..DOF).all(|j| q[j] >= self.limits.q_min[j] - tol && q[j] <= self.limits.q_max[j] + tol)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loads_the_panda() {
        let r = Robot::panda().unwrap();
        assert_eq!(r.joint_names.len(), 7);
        assert_eq!(r.sphere_count(), 59);
        assert_eq!(r.collision_pairs.len(), 22);
        assert_eq!(r.limits.q_min[3], -3.0718);
        assert_eq!(r.limits.q_max[5], 3.7525);
        assert_eq!(r.limits.qd_max[4], 2.61);
        assert_eq!(r.limits.qdd_max[1], 7.5);
        assert_eq!(r.floor_links.len(), 9);
        assert_eq!(r.environment_model, "panda-covering-v2");
        let environment: usize = (0..r.links.len())
            .map(|l| r.environment_spheres(l).len())
            .sum();
        assert_eq!(environment, 56);
        assert_eq!(r.robot_padding(), 0.0);
        // The embedded surface points, one set per link with geometry, shared by every Panda.
        let s = r.surface().unwrap();
        assert_eq!(s.model, "panda-surface-v2");
        assert_eq!(s.links.iter().flatten().count(), 11);
        let again = Robot::panda().unwrap();
        assert!(std::ptr::eq(s, again.surface().unwrap()));
        assert!(r.with_surface(None).surface().is_none());
    }

    #[test]
    fn padding_is_checked_and_grows_the_floor_check_only() {
        let r = Robot::panda().unwrap();
        let p = r.with_robot_padding(0.02).unwrap();
        assert_eq!(p.robot_padding(), 0.02);
        let (a, b) = (r.floor_clearance(&READY), p.floor_clearance(&READY));
        assert!(
            (a.clearance - b.clearance - 0.02).abs() < 1e-12,
            "{a:?} {b:?}"
        );
        assert_eq!(
            r.closest_self_contact(&READY),
            p.closest_self_contact(&READY)
        );
        for bad in [-0.001, 0.2, f64::NAN] {
            assert!(matches!(
                r.with_robot_padding(bad),
                Err(RobotError::Padding { max, .. }) if max == MAX_ROBOT_PADDING
            ));
        }
    }

    #[test]
    fn bounding_spheres_enclose_their_spheres() {
        let r = Robot::panda().unwrap();
        for l in &r.links {
            for s in &l.spheres {
                assert!(
                    (s.center - l.bounding.center).norm() + s.radius <= l.bounding.radius + 1e-12
                );
            }
            for s in &l.environment_spheres {
                let b = &l.environment_bounding;
                assert!((s.center - b.center).norm() + s.radius <= b.radius + 1e-12);
            }
        }
    }

    #[test]
    fn refuses_a_wrong_joint_count() {
        let urdf = PANDA_URDF.replace(
            "<joint name=\"panda_joint7\" type=\"revolute\">",
            "<joint name=\"panda_joint7\" type=\"fixed\">",
        );
        let err = Robot::from_strs(&urdf, PANDA_EXTRAS).unwrap_err();
        assert!(
            matches!(
                err,
                RobotError::JointCount {
                    found: 6,
                    required: 7
                }
            ),
            "{err}"
        );
    }
}
