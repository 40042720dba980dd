//! Loading the robot model: the URDF's kinematic chain (fixed and held prismatic joints folded into
//! offsets from the last moving frame, the tuned self-collision spheres, the position and velocity
//! limits) and the extras JSON (acceleration and jerk limits, checked pairs, floor links, TCP frame,
//! the covering sphere model), checked against each other.

use super::collision::{MAX_LINKS, MAX_SPHERES};
use super::{DOF, Joints, Link, NominalLimits, RevoluteJoint, Robot, RobotError, Sphere};
use crate::transform::Transform;
use nalgebra::{Point3, Rotation3, Translation3, Unit, Vector3};
use serde::Deserialize;
use std::collections::HashMap;

#[derive(Debug, Deserialize)]
struct Extras {
    base_link: String,
    flange_link: String,
    tcp_link: String,
    joints: Vec<String>,
    acceleration_limits: Vec<f64>,
    jerk_limits: Vec<f64>,
    floor: FloorSpec,
    self_collision_pairs: Vec<(String, String)>,
    environment: EnvironmentSpec,
}

/// The covering model's section of the extras (`scripts/fit_environment_spheres.py` writes it; its
/// other keys are records of the fit).
#[derive(Debug, Deserialize)]
struct EnvironmentSpec {
    model: String,
    /// Per link: `[x, y, z, r]` in the link frame, m.
    spheres: HashMap<String, Vec<[f64; 4]>>,
}

#[derive(Debug, Deserialize)]
struct FloorSpec {
    z: f64,
    links: Vec<String>,
}

/// The URDF's serial chain walked from the base: the actuated joints in order with their limits,
/// and every link hanging from a moving frame.
#[derive(Default)]
struct Chain {
    joints: Vec<RevoluteJoint>,
    joint_names: Vec<String>,
    q_min: Vec<f64>,
    q_max: Vec<f64>,
    qd_max: Vec<f64>,
    links: Vec<Link>,
}

/// The extras' link names resolved against the chain's links.
struct LinkIndices {
    collision_pairs: Vec<(usize, usize)>,
    floor_links: Vec<usize>,
}

/// Start of each link's spheres (and of its environment spheres) in a flat buffer of them.
struct Offsets {
    spheres: Vec<usize>,
    environment: Vec<usize>,
}

fn parse_err(e: impl std::fmt::Display) -> RobotError {
    RobotError::Urdf(e.to_string())
}

fn transform_of(pose: &urdf_rs::Pose) -> Transform {
    let [x, y, z] = pose.xyz.0;
    let [r, p, yaw] = pose.rpy.0;
    Transform::from_parts(
        Translation3::new(x, y, z),
        Rotation3::from_euler_angles(r, p, yaw),
    )
}

impl Robot {
    /// Load from the URDF text and the extras JSON text.
    pub fn from_strs(urdf: &str, extras: &str) -> Result<Self, RobotError> {
        let model = urdf_rs::read_from_string(urdf).map_err(parse_err)?;
        let extras: Extras =
            serde_json::from_str(extras).map_err(|e| RobotError::Extras(e.to_string()))?;
        let chain = walk_chain(&model, &extras)?;
        check_chain(&chain, &extras)?;
        let find = |name: &str| find_link(&chain.links, name);
        let indices = link_indices(&chain.links, &extras)?;
        let limits = nominal_limits(&chain, &extras)?;
        let offsets = sphere_offsets(&chain.links)?;
        let flange = find(&extras.flange_link)?;
        let tcp = find(&extras.tcp_link)?;
        let Chain {
            joints,
            joint_names,
            links,
            ..
        } = chain;
        Ok(Robot {
            sphere_offsets: offsets.spheres,
            environment_offsets: offsets.environment,
            environment_model: extras.environment.model,
            robot_padding: 0.0,
            surface: None,
            lanes: Default::default(),
            name: model.name,
            joint_names,
            limits,
            joints,
            flange,
            tcp,
            links,
            collision_pairs: indices.collision_pairs,
            floor_links: indices.floor_links,
            floor_z: extras.floor.z,
        })
    }
}

/// Walk the tree from the base, folding fixed joints into offsets from the last moving frame.
fn walk_chain(model: &urdf_rs::Robot, extras: &Extras) -> Result<Chain, RobotError> {
    let mut children: HashMap<&str, Vec<&urdf_rs::Joint>> = HashMap::new();
    for j in &model.joints {
        children.entry(j.parent.link.as_str()).or_default().push(j);
    }
    let link_by_name: HashMap<&str, &urdf_rs::Link> =
        model.links.iter().map(|l| (l.name.as_str(), l)).collect();
    if !link_by_name.contains_key(extras.base_link.as_str()) {
        return Err(RobotError::UnknownLink(extras.base_link.clone()));
    }

    let mut chain = Chain::default();
    // (link name, moving frame index, moving_from_link)
    let mut stack: Vec<(&str, usize, Transform)> =
        vec![(extras.base_link.as_str(), 0, Transform::identity())];
    while let Some((name, frame, offset)) = stack.pop() {
        let urdf_link = link_by_name
            .get(name)
            .ok_or_else(|| RobotError::UnknownLink(name.to_string()))?;
        chain
            .links
            .push(link_of(urdf_link, name, frame, offset, extras)?);
        let kids = children.get(name).cloned().unwrap_or_default();
        let revolute: Vec<_> = kids
            .iter()
            .filter(|j| matches!(j.joint_type, urdf_rs::JointType::Revolute))
            .collect();
        if revolute.len() > 1 {
            return Err(RobotError::Joint {
                joint: revolute[1].name.clone(),
                reason: "the actuated joints must form one serial chain".into(),
            });
        }
        for j in kids {
            let origin = offset * transform_of(&j.origin);
            match j.joint_type {
                urdf_rs::JointType::Fixed | urdf_rs::JointType::Prismatic => {
                    // Prismatic joints (the fingers) are held at their origin: the collision model
                    // fixes them fully open, which the URDF's finger origins already encode.
                    stack.push((j.child.link.as_str(), frame, origin));
                }
                urdf_rs::JointType::Revolute => {
                    push_revolute(&mut chain, j, frame, origin)?;
                    stack.push((
                        j.child.link.as_str(),
                        chain.joints.len(),
                        Transform::identity(),
                    ));
                }
                _ => {
                    return Err(RobotError::Joint {
                        joint: j.name.clone(),
                        reason: "only revolute, prismatic (held) and fixed joints are supported"
                            .into(),
                    });
                }
            }
        }
    }
    Ok(chain)
}

/// A link of the chain: its tuned spheres from the URDF's sphere collisions, its covering spheres from
/// the extras (each with a finite centre and a radius > 0).
fn link_of(
    urdf_link: &urdf_rs::Link,
    name: &str,
    frame: usize,
    offset: Transform,
    extras: &Extras,
) -> Result<Link, RobotError> {
    let mut spheres = Vec::new();
    for c in &urdf_link.collision {
        if let urdf_rs::Geometry::Sphere { radius } = c.geometry {
            let o = transform_of(&c.origin);
            spheres.push(Sphere {
                center: Point3::from(o.translation.vector),
                radius,
            });
        }
    }
    let environment_spheres: Vec<Sphere> = extras
        .environment
        .spheres
        .get(name)
        .map(|v| {
            v.iter()
                .map(|&[x, y, z, radius]| Sphere {
                    center: Point3::new(x, y, z),
                    radius,
                })
                .collect()
        })
        .unwrap_or_default();
    if let Some(s) = environment_spheres.iter().find(|s| {
        !(s.radius > 0.0 && s.radius.is_finite() && s.center.coords.iter().all(|c| c.is_finite()))
    }) {
        return Err(RobotError::Environment {
            link: name.to_string(),
            reason: format!("sphere {s:?} needs a finite centre and a radius > 0"),
        });
    }
    Ok(Link {
        name: name.to_string(),
        moving_frame: frame,
        moving_from_link: offset,
        bounding: bounding_sphere(&spheres),
        spheres,
        environment_bounding: bounding_sphere(&environment_spheres),
        environment_spheres,
    })
}

/// The next actuated joint of the serial chain (hanging from the last moving frame, a non-zero axis,
/// a valid position range and a velocity limit > 0) with its limits.
fn push_revolute(
    chain: &mut Chain,
    j: &urdf_rs::Joint,
    frame: usize,
    origin: Transform,
) -> Result<(), RobotError> {
    if frame != chain.joints.len() {
        return Err(RobotError::Joint {
            joint: j.name.clone(),
            reason: "actuated joints must form one serial chain".into(),
        });
    }
    let axis = Vector3::new(j.axis.xyz.0[0], j.axis.xyz.0[1], j.axis.xyz.0[2]);
    let axis = Unit::try_new(axis, 1e-9).ok_or_else(|| RobotError::Joint {
        joint: j.name.clone(),
        reason: "zero axis".into(),
    })?;
    let axis_is_z = (axis.into_inner() - Vector3::z()).norm() < 1e-12;
    chain.joints.push(RevoluteJoint {
        origin,
        axis,
        axis_is_z,
    });
    chain.joint_names.push(j.name.clone());
    // Negated on purpose: a NaN limit fails both comparisons and is refused.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    let bad = !(j.limit.lower < j.limit.upper) || !(j.limit.velocity > 0.0);
    if bad {
        return Err(RobotError::Joint {
            joint: j.name.clone(),
            reason: format!(
                "limits lower {} upper {} velocity {} are not a valid range",
                j.limit.lower, j.limit.upper, j.limit.velocity
            ),
        });
    }
    chain.q_min.push(j.limit.lower);
    chain.q_max.push(j.limit.upper);
    chain.qd_max.push(j.limit.velocity);
    Ok(())
}

/// The chain has [`DOF`] actuated joints, named as the extras name them.
fn check_chain(chain: &Chain, extras: &Extras) -> Result<(), RobotError> {
    if chain.joints.len() != DOF {
        return Err(RobotError::JointCount {
            found: chain.joints.len(),
            required: DOF,
        });
    }
    if chain.joint_names != extras.joints {
        return Err(RobotError::Extras(format!(
            "joint names {:?} do not match the URDF's chain {:?}",
            extras.joints, chain.joint_names
        )));
    }
    Ok(())
}

fn find_link(links: &[Link], name: &str) -> Result<usize, RobotError> {
    links
        .iter()
        .position(|l| l.name == name)
        .ok_or_else(|| RobotError::UnknownLink(name.to_string()))
}

/// The extras' checked pairs and floor links as link indices; every covering-model link known, every
/// floor link with covering spheres.
fn link_indices(links: &[Link], extras: &Extras) -> Result<LinkIndices, RobotError> {
    let find = |name: &str| find_link(links, name);
    let collision_pairs = extras
        .self_collision_pairs
        .iter()
        .map(|(a, b)| Ok((find(a)?, find(b)?)))
        .collect::<Result<Vec<_>, RobotError>>()?;
    let floor_links = extras
        .floor
        .links
        .iter()
        .map(|l| find(l))
        .collect::<Result<Vec<_>, _>>()?;
    if let Some(l) = extras.environment.spheres.keys().find(|l| find(l).is_err()) {
        return Err(RobotError::UnknownLink(l.clone()));
    }
    if let Some(&l) = floor_links
        .iter()
        .find(|&&l| links[l].environment_spheres.is_empty())
    {
        return Err(RobotError::Environment {
            link: links[l].name.clone(),
            reason: "a floor link needs environment spheres".into(),
        });
    }
    Ok(LinkIndices {
        collision_pairs,
        floor_links,
    })
}

/// The URDF's position and velocity limits with the extras' acceleration and jerk limits, [`DOF`]
/// values each.
fn nominal_limits(chain: &Chain, extras: &Extras) -> Result<NominalLimits, RobotError> {
    let to_joints = |v: &[f64], what: &str| -> Result<Joints, RobotError> {
        <Joints>::try_from(v)
            .map_err(|_| RobotError::Extras(format!("{what}: {} values, expected {DOF}", v.len())))
    };
    Ok(NominalLimits {
        q_min: to_joints(&chain.q_min, "q_min")?,
        q_max: to_joints(&chain.q_max, "q_max")?,
        qd_max: to_joints(&chain.qd_max, "qd_max")?,
        qdd_max: to_joints(&extras.acceleration_limits, "acceleration_limits")?,
        jerk_max: to_joints(&extras.jerk_limits, "jerk_limits")?,
    })
}

/// Each link's start in the checker's flat buffers of spheres and environment spheres, refused
/// beyond what the checker holds on the stack.
fn sphere_offsets(links: &[Link]) -> Result<Offsets, RobotError> {
    let mut spheres = Vec::with_capacity(links.len());
    let mut total = 0;
    for l in links {
        spheres.push(total);
        total += l.spheres.len();
    }
    let mut environment = Vec::with_capacity(links.len());
    let mut environment_total = 0;
    for l in links {
        environment.push(environment_total);
        environment_total += l.environment_spheres.len();
    }
    if total.max(environment_total) > MAX_SPHERES || links.len() > MAX_LINKS {
        return Err(RobotError::Urdf(format!(
            "{total} collision and {environment_total} environment spheres on {} links: the checker holds at most {} spheres on {} links",
            links.len(),
            MAX_SPHERES,
            MAX_LINKS
        )));
    }
    Ok(Offsets {
        spheres,
        environment,
    })
}

/// A sphere enclosing `spheres`: centred at their centroid, radius to the farthest surface. Derived from
/// the spheres (rather than tabulated) so that it always encloses them.
fn bounding_sphere(spheres: &[Sphere]) -> Sphere {
    if spheres.is_empty() {
        return Sphere {
            center: Point3::origin(),
            radius: 0.0,
        };
    }
    let n = spheres.len() as f64;
    let c = spheres
        .iter()
        .fold(Vector3::zeros(), |acc, s| acc + s.center.coords)
        / n;
    let center = Point3::from(c);
    let radius = spheres
        .iter()
        .map(|s| (s.center - center).norm() + s.radius)
        .fold(0.0, f64::max);
    Sphere { center, radius }
}
