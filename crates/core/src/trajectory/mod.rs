//! Joint-space trajectories: waypoints with positions, optional velocities and accelerations, and times
//! from start; finite-difference derivatives; the JSON file format (ROS `JointTrajectory`-shaped).
//!
//! Timing (minimum jerk, time-optimal retiming, scaling, one-sided projection) lives in [`timing`].

pub mod interp;
pub mod timing;

use crate::robot::{DOF, Joints};
use serde::{Deserialize, Serialize};

/// Why a trajectory file was refused: not the JSON format, or the trajectory in it is malformed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrajectoryJsonError {
    #[error("trajectory JSON: {reason}")]
    Json { reason: String },
    #[error(transparent)]
    Invalid(#[from] TrajectoryError),
}

/// Why a trajectory is malformed. `field` is a JSON path such as `points[3].positions`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrajectoryError {
    #[error("a trajectory needs at least {required} points, got {input}")]
    TooShort { input: usize, required: usize },
    #[error("{field} has {input} values, expected {required}")]
    WrongLength {
        field: String,
        input: usize,
        required: usize,
    },
    #[error("{field} is {value}, not a finite number")]
    NotFinite { field: String, value: f64 },
    #[error("points[{index}].time_from_start = {time} does not increase from {previous}")]
    TimeNotIncreasing {
        index: usize,
        previous: f64,
        time: f64,
    },
    #[error("points[0].time_from_start is {time}, must be 0")]
    StartTimeNotZero { time: f64 },
    #[error(
        "points[{index}].{field} is missing while other points have it: give it for every point or none"
    )]
    Inconsistent { index: usize, field: &'static str },
    #[error("joint_names has {input} names, expected {required}")]
    JointNames { input: usize, required: usize },
}

impl TrajectoryError {
    /// The offending field, for field violations.
    pub fn field(&self) -> String {
        match self {
            TrajectoryError::TooShort { .. } => "points".into(),
            TrajectoryError::WrongLength { field, .. }
            | TrajectoryError::NotFinite { field, .. } => field.clone(),
            TrajectoryError::TimeNotIncreasing { index, .. } => {
                format!("points[{index}].time_from_start")
            }
            TrajectoryError::StartTimeNotZero { .. } => "points[0].time_from_start".into(),
            TrajectoryError::Inconsistent { index, field } => format!("points[{index}].{field}"),
            TrajectoryError::JointNames { .. } => "joint_names".into(),
        }
    }
}

/// A validated trajectory (struct of arrays; every vector has one entry per waypoint).
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// Seconds from start; starts at 0, strictly increasing.
    pub times: Vec<f64>,
    pub positions: Vec<Joints>,
    pub velocities: Option<Vec<Joints>>,
    pub accelerations: Option<Vec<Joints>>,
}

/// One point of the JSON file format.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PointJson {
    pub positions: Vec<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocities: Option<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accelerations: Option<Vec<f64>>,
    /// Seconds from the start of the trajectory.
    pub time_from_start: f64,
}

/// The trajectory JSON file format, shaped like ROS `trajectory_msgs/JointTrajectory`:
///
/// ```json
/// { "joint_names": ["panda_joint1", "...", "panda_joint7"],
///   "points": [ { "positions": [7 numbers], "velocities": [7 numbers], "time_from_start": 0.0 }, ... ] }
/// ```
///
/// `joint_names` is optional (when given it must have 7 entries); `velocities` and `accelerations` are
/// optional but, when present, present on every point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryJson {
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub joint_names: Vec<String>,
    pub points: Vec<PointJson>,
}

fn joints_from(field: String, v: &[f64]) -> Result<Joints, TrajectoryError> {
    let arr: Joints = v.try_into().map_err(|_| TrajectoryError::WrongLength {
        field: field.clone(),
        input: v.len(),
        required: DOF,
    })?;
    if let Some((j, x)) = arr.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        return Err(TrajectoryError::NotFinite {
            field: format!("{field}[{j}]"),
            value: *x,
        });
    }
    Ok(arr)
}

impl TryFrom<&TrajectoryJson> for Trajectory {
    type Error = TrajectoryError;

    fn try_from(t: &TrajectoryJson) -> Result<Self, Self::Error> {
        if !t.joint_names.is_empty() && t.joint_names.len() != DOF {
            return Err(TrajectoryError::JointNames {
                input: t.joint_names.len(),
                required: DOF,
            });
        }
        let n = t.points.len();
        let has_vel = t.points.first().is_some_and(|p| p.velocities.is_some());
        let has_acc = t.points.first().is_some_and(|p| p.accelerations.is_some());
        let mut times = Vec::with_capacity(n);
        let mut positions = Vec::with_capacity(n);
        let mut velocities = Vec::new();
        let mut accelerations = Vec::new();
        for (i, p) in t.points.iter().enumerate() {
            positions.push(joints_from(format!("points[{i}].positions"), &p.positions)?);
            match (&p.velocities, has_vel) {
                (Some(v), true) => {
                    velocities.push(joints_from(format!("points[{i}].velocities"), v)?)
                }
                (None, false) => {}
                _ => {
                    return Err(TrajectoryError::Inconsistent {
                        index: i,
                        field: "velocities",
                    });
                }
            }
            match (&p.accelerations, has_acc) {
                (Some(a), true) => {
                    accelerations.push(joints_from(format!("points[{i}].accelerations"), a)?)
                }
                (None, false) => {}
                _ => {
                    return Err(TrajectoryError::Inconsistent {
                        index: i,
                        field: "accelerations",
                    });
                }
            }
            times.push(p.time_from_start);
        }
        Trajectory::new(
            times,
            positions,
            has_vel.then_some(velocities),
            has_acc.then_some(accelerations),
        )
    }
}

impl From<&Trajectory> for TrajectoryJson {
    fn from(t: &Trajectory) -> Self {
        TrajectoryJson {
            joint_names: Vec::new(),
            points: (0..t.len())
                .map(|i| PointJson {
                    positions: t.positions[i].to_vec(),
                    velocities: t.velocities.as_ref().map(|v| v[i].to_vec()),
                    accelerations: t.accelerations.as_ref().map(|a| a[i].to_vec()),
                    time_from_start: t.times[i],
                })
                .collect(),
        }
    }
}

impl Trajectory {
    /// Build and check a trajectory: at least 2 points, finite values, times from 0 strictly increasing,
    /// derivative arrays (when given) as long as the positions.
    pub fn new(
        times: Vec<f64>,
        positions: Vec<Joints>,
        velocities: Option<Vec<Joints>>,
        accelerations: Option<Vec<Joints>>,
    ) -> Result<Self, TrajectoryError> {
        let n = positions.len();
        if n < 2 {
            return Err(TrajectoryError::TooShort {
                input: n,
                required: 2,
            });
        }
        if times.len() != n {
            return Err(TrajectoryError::WrongLength {
                field: "times".into(),
                input: times.len(),
                required: n,
            });
        }
        for (name, arr) in [
            ("velocities", &velocities),
            ("accelerations", &accelerations),
        ] {
            if let Some(a) = arr
                && a.len() != n
            {
                return Err(TrajectoryError::WrongLength {
                    field: name.into(),
                    input: a.len(),
                    required: n,
                });
            }
        }
        for (i, &t) in times.iter().enumerate() {
            if !t.is_finite() {
                return Err(TrajectoryError::NotFinite {
                    field: format!("points[{i}].time_from_start"),
                    value: t,
                });
            }
        }
        if times[0] != 0.0 {
            return Err(TrajectoryError::StartTimeNotZero { time: times[0] });
        }
        for i in 1..n {
            if times[i] <= times[i - 1] {
                return Err(TrajectoryError::TimeNotIncreasing {
                    index: i,
                    previous: times[i - 1],
                    time: times[i],
                });
            }
        }
        for (field, arr) in [
            ("positions", Some(&positions)),
            ("velocities", velocities.as_ref()),
            ("accelerations", accelerations.as_ref()),
        ] {
            if let Some(arr) = arr {
                for (i, p) in arr.iter().enumerate() {
                    if let Some((j, x)) = p.iter().enumerate().find(|(_, x)| !x.is_finite()) {
                        return Err(TrajectoryError::NotFinite {
                            field: format!("points[{i}].{field}[{j}]"),
                            value: *x,
                        });
                    }
                }
            }
        }
        Ok(Trajectory {
            times,
            positions,
            velocities,
            accelerations,
        })
    }

    /// Positions at uniform spacing `dt`, no derivatives.
    pub fn from_positions(positions: Vec<Joints>, dt: f64) -> Result<Self, TrajectoryError> {
        let times = (0..positions.len()).map(|i| i as f64 * dt).collect();
        Trajectory::new(times, positions, None, None)
    }

    /// Parse the JSON file format.
    pub fn from_json(text: &str) -> Result<Self, TrajectoryJsonError> {
        let raw: TrajectoryJson =
            serde_json::from_str(text).map_err(|e| TrajectoryJsonError::Json {
                reason: e.to_string(),
            })?;
        Ok(Trajectory::try_from(&raw)?)
    }

    /// Number of waypoints.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Always false: a trajectory has at least two points.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Time of the last waypoint.
    pub fn duration(&self) -> f64 {
        self.times.last().copied().unwrap_or(0.0)
    }

    /// Segment velocities `(q[k+1] − q[k]) / (t[k+1] − t[k])`, one per segment (len − 1). They are the
    /// exact mean velocities over each segment, so a limit that holds everywhere holds for them too.
    pub fn fd_velocities(&self) -> Vec<Joints> {
        self.positions
            .windows(2)
            .zip(self.times.windows(2))
            .map(|(q, t)| {
                let dt = t[1] - t[0];
                std::array::from_fn(|j| (q[1][j] - q[0][j]) / dt)
            })
            .collect()
    }

    /// Finite-difference accelerations at interior waypoints (len − 2): the change of segment velocity
    /// over the distance between segment midpoints.
    pub fn fd_accelerations(&self) -> Vec<Joints> {
        let v = self.fd_velocities();
        (1..self.len().saturating_sub(1))
            .map(|k| {
                let h = 0.5 * (self.times[k + 1] - self.times[k - 1]);
                std::array::from_fn(|j| (v[k][j] - v[k - 1][j]) / h)
            })
            .collect()
    }

    /// Velocities at every waypoint from the positions: central differences inside (exact for
    /// quadratics on a non-uniform grid), zero at the first and last point (rest-to-rest).
    pub fn central_velocities(&self) -> Vec<Joints> {
        let n = self.len();
        let mut out = vec![[0.0; DOF]; n];
        for k in 1..n.saturating_sub(1) {
            let (h0, h1) = (
                self.times[k] - self.times[k - 1],
                self.times[k + 1] - self.times[k],
            );
            for j in 0..DOF {
                let (q0, q1, q2) = (
                    self.positions[k - 1][j],
                    self.positions[k][j],
                    self.positions[k + 1][j],
                );
                out[k][j] = (h0 * h0 * (q2 - q1) + h1 * h1 * (q1 - q0)) / (h0 * h1 * (h0 + h1));
            }
        }
        out
    }

    /// Fill velocities from the positions ([`Trajectory::central_velocities`]) and accelerations by
    /// differencing them, so that all three are consistent.
    pub fn with_derived_derivatives(mut self) -> Self {
        let (v, a) = self.derived_derivatives();
        self.velocities = Some(v);
        self.accelerations = Some(a);
        self
    }

    /// The velocities and accelerations [`Trajectory::with_derived_derivatives`] fills in.
    pub fn derived_derivatives(&self) -> (Vec<Joints>, Vec<Joints>) {
        let v = self.central_velocities();
        let n = self.len();
        let mut a = vec![[0.0; DOF]; n];
        for k in 1..n.saturating_sub(1) {
            let h = self.times[k + 1] - self.times[k - 1];
            for j in 0..DOF {
                a[k][j] = (v[k + 1][j] - v[k - 1][j]) / h;
            }
        }
        (v, a)
    }
}

/// Serialized in the JSON file format ([`TrajectoryJson`]).
impl Serialize for Trajectory {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        TrajectoryJson::from(self).serialize(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(n: usize, dt: f64) -> Trajectory {
        let pos = (0..n).map(|k| [k as f64 * 0.1; DOF]).collect();
        Trajectory::from_positions(pos, dt).unwrap()
    }

    #[test]
    fn finite_differences_of_a_line_are_constant() {
        let t = line(10, 0.5);
        assert!(
            t.fd_velocities()
                .iter()
                .all(|v| v.iter().all(|x| (x - 0.2).abs() < 1e-12))
        );
        assert!(
            t.fd_accelerations()
                .iter()
                .all(|a| a.iter().all(|x| x.abs() < 1e-9))
        );
        assert_eq!(t.fd_velocities().len(), 9);
        assert_eq!(t.fd_accelerations().len(), 8);
        let v = t.central_velocities();
        assert!((v[4][0] - 0.2).abs() < 1e-12 && v[0][0] == 0.0);
    }

    #[test]
    fn central_velocities_are_exact_for_quadratics_on_uneven_grids() {
        let times = vec![0.0, 0.1, 0.35, 0.5, 0.9];
        let pos = times.iter().map(|t: &f64| [t * t; DOF]).collect();
        let t = Trajectory::new(times.clone(), pos, None, None).unwrap();
        let v = t.central_velocities();
        for k in 1..4 {
            assert!((v[k][0] - 2.0 * times[k]).abs() < 1e-12);
        }
    }

    #[test]
    fn json_round_trip_and_precise_errors() {
        let t = line(3, 0.1).with_derived_derivatives();
        let json = serde_json::to_string(&TrajectoryJson::from(&t)).unwrap();
        assert_eq!(Trajectory::from_json(&json).unwrap(), t);

        let mut raw = TrajectoryJson::from(&t);
        raw.points[1].positions.pop();
        assert_eq!(
            Trajectory::try_from(&raw).unwrap_err(),
            TrajectoryError::WrongLength {
                field: "points[1].positions".into(),
                input: 6,
                required: 7
            }
        );
        let mut raw = TrajectoryJson::from(&t);
        raw.points[2].velocities.as_mut().unwrap()[4] = f64::NAN;
        let e = Trajectory::try_from(&raw).unwrap_err();
        assert_eq!(e.field(), "points[2].velocities[4]");
        let mut raw = TrajectoryJson::from(&t);
        raw.points[2].time_from_start = 0.1;
        assert!(matches!(
            Trajectory::try_from(&raw).unwrap_err(),
            TrajectoryError::TimeNotIncreasing { index: 2, .. }
        ));
        let mut raw = TrajectoryJson::from(&t);
        raw.points[1].velocities = None;
        assert_eq!(
            Trajectory::try_from(&raw).unwrap_err(),
            TrajectoryError::Inconsistent {
                index: 1,
                field: "velocities"
            }
        );
        let mut raw = TrajectoryJson::from(&t);
        raw.points.truncate(1);
        assert!(matches!(
            Trajectory::try_from(&raw).unwrap_err(),
            TrajectoryError::TooShort { input: 1, .. }
        ));
        let mut raw = TrajectoryJson::from(&t);
        raw.points[0].time_from_start = 0.2;
        assert!(matches!(
            Trajectory::try_from(&raw).unwrap_err(),
            TrajectoryError::StartTimeNotZero { .. }
        ));
    }
}
