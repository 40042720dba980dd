//! Triangle-mesh collision objects: machine beds, jigs, fixtures exported from CAD.
//!
//! The geometry is `parry3d-f64`'s [`TriMesh`] (its BVH and exact point projection) rather than
//! hand-written mesh code; its math types (glam) are converted here, at the boundary, and nowhere
//! else. What the checker asks of a mesh is the same as of a primitive: the signed distance of a point
//! in the mesh's frame ([`Mesh::signed_distance`], 1-Lipschitz), and a bounding sphere.
//!
//! **Inside.** A *closed* mesh (every edge shared by exactly two triangles, consistently oriented:
//! parry's half-edge topology builds) has an inside: its signed distance is negative there (parry's
//! pseudo-normal test; the winding may be either way round, it is made outward from the signed
//! volume). An *open* mesh (any boundary edge, or a topology that does not build: non-manifold edges,
//! inconsistent winding) is a surface with no inside: its distance is the unsigned distance to the
//! nearest triangle (≥ 0), so the arm is in contact only when its real surface comes closer than the
//! points' covering radius (plus the paddings). A point deep inside an open box-shaped mesh is
//! therefore free; close a mesh if its inside must be kept out.
//!
//! Limits (refused by name, with the numbers): at most [`MAX_TRIANGLES`] triangles and
//! [`MAX_VERTICES`] vertices, every coordinate finite and within ±[`MAX_SIZE`](MAX_SIZE) m,
//! every index below the vertex count, at least one triangle that is not degenerate.

use super::size::{MAX_SIZE, ShapeError};
use nalgebra::Point3;
use parry3d_f64::math::Vector as PVec;
use parry3d_f64::query::PointQuery;
use parry3d_f64::shape::{TriMesh, TriMeshFlags};

/// Most triangles of one mesh object.
pub const MAX_TRIANGLES: usize = 20_000;
/// Most vertices of one mesh object (a triangle soup, as STL files are, has 3 per triangle).
pub const MAX_VERTICES: usize = 3 * MAX_TRIANGLES;

/// A checked triangle mesh in its own frame (metres), with its BVH.
#[derive(Clone)]
pub struct Mesh {
    vertices: Vec<[f64; 3]>,
    triangles: Vec<[u32; 3]>,
    trimesh: TriMesh,
    closed: bool,
    /// Centre of the vertices' bounding box (mesh frame) and the radius of the sphere about it that
    /// holds every vertex.
    center: Point3<f64>,
    radius: f64,
    /// Half extents of the bounding box.
    half: [f64; 3],
}

impl std::fmt::Debug for Mesh {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Mesh")
            .field("vertices", &self.vertices.len())
            .field("triangles", &self.triangles.len())
            .field("closed", &self.closed)
            .finish()
    }
}

/// Equal when the vertices and triangles are (what was given; the BVH follows from them).
impl PartialEq for Mesh {
    fn eq(&self, other: &Self) -> bool {
        self.vertices == other.vertices && self.triangles == other.triangles
    }
}

fn mesh_error(field: &str, reason: String) -> ShapeError {
    ShapeError::Mesh {
        field: format!("mesh.{field}"),
        reason,
    }
}

impl Mesh {
    /// A mesh from flat arrays, as the proto carries them: `vertices` x, y, z per vertex (m),
    /// `triangles` three vertex indices per triangle. Checked (see the module documentation); the
    /// errors name the field relative to the shape (`mesh.triangles`, `mesh.triangles[7]`,
    /// `mesh.vertices[3]`).
    pub fn from_flat(vertices: &[f64], triangles: &[u64]) -> Result<Mesh, ShapeError> {
        if vertices.len() % 3 != 0 {
            return Err(mesh_error(
                "vertices",
                format!("{} values, expected x, y, z per vertex", vertices.len()),
            ));
        }
        if triangles.len() % 3 != 0 {
            return Err(mesh_error(
                "triangles",
                format!("{} indices, expected 3 per triangle", triangles.len()),
            ));
        }
        // Sizes first, before anything is copied.
        let (nv, nt) = (vertices.len() / 3, triangles.len() / 3);
        if nt > MAX_TRIANGLES {
            return Err(mesh_error(
                "triangles",
                format!("{nt} triangles, at most {MAX_TRIANGLES}"),
            ));
        }
        if nv > MAX_VERTICES {
            return Err(mesh_error(
                "vertices",
                format!("{nv} vertices, at most {MAX_VERTICES}"),
            ));
        }
        let v: Vec<[f64; 3]> = vertices
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect();
        let mut t = Vec::with_capacity(nt);
        for (k, c) in triangles.chunks_exact(3).enumerate() {
            let mut tri = [0u32; 3];
            for (slot, &i) in tri.iter_mut().zip(c) {
                if i >= nv as u64 {
                    return Err(mesh_error(
                        &format!("triangles[{k}]"),
                        format!("vertex index {i} is out of range: the mesh has {nv} vertices"),
                    ));
                }
                *slot = i as u32;
            }
            t.push(tri);
        }
        Mesh::new(v, t)
    }

    /// A mesh from vertices and triangles (indices into `vertices`), checked as [`Mesh::from_flat`].
    pub fn new(vertices: Vec<[f64; 3]>, triangles: Vec<[u32; 3]>) -> Result<Mesh, ShapeError> {
        if triangles.len() > MAX_TRIANGLES {
            return Err(mesh_error(
                "triangles",
                format!("{} triangles, at most {MAX_TRIANGLES}", triangles.len()),
            ));
        }
        if vertices.len() > MAX_VERTICES {
            return Err(mesh_error(
                "vertices",
                format!("{} vertices, at most {MAX_VERTICES}", vertices.len()),
            ));
        }
        if triangles.is_empty() {
            return Err(mesh_error("triangles", "no triangles".into()));
        }
        for (k, p) in vertices.iter().enumerate() {
            if let Some(x) = p.iter().find(|x| !(x.is_finite() && x.abs() < MAX_SIZE)) {
                return Err(mesh_error(
                    &format!("vertices[{k}]"),
                    format!(
                        "coordinate {x} m: must be finite and within ±{} m",
                        MAX_SIZE
                    ),
                ));
            }
        }
        let nv = vertices.len();
        if let Some((k, i)) = triangles
            .iter()
            .enumerate()
            .find_map(|(k, t)| t.iter().find(|&&i| i as usize >= nv).map(|&i| (k, i)))
        {
            return Err(mesh_error(
                &format!("triangles[{k}]"),
                format!("vertex index {i} is out of range: the mesh has {nv} vertices"),
            ));
        }
        // Outward winding for the pseudo-normals: flip when the signed volume is negative (a closed
        // mesh wound inward; an open one's sign means nothing and is not used).
        let volume: f64 = triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| nalgebra::Vector3::from(vertices[i as usize]));
                a.dot(&b.cross(&c))
            })
            .sum();
        let oriented: Vec<[u32; 3]> = if volume < 0.0 {
            triangles.iter().map(|t| [t[0], t[2], t[1]]).collect()
        } else {
            triangles.clone()
        };
        let pv: Vec<PVec> = vertices
            .iter()
            .map(|p| PVec::new(p[0], p[1], p[2]))
            .collect();
        let base =
            TriMeshFlags::MERGE_DUPLICATE_VERTICES | TriMeshFlags::DELETE_DEGENERATE_TRIANGLES;
        let (trimesh, closed) = match TriMesh::with_flags(
            pv.clone(),
            oriented.clone(),
            base | TriMeshFlags::HALF_EDGE_TOPOLOGY | TriMeshFlags::ORIENTED,
        ) {
            Ok(m) => {
                let closed = m
                    .topology()
                    .is_some_and(|t| t.half_edges.iter().all(|e| e.twin != u32::MAX));
                (m, closed)
            }
            Err(_) => match TriMesh::with_flags(pv, oriented, base) {
                Ok(m) => (m, false),
                Err(e) => {
                    return Err(mesh_error(
                        "triangles",
                        format!("no usable triangles ({e})"),
                    ));
                }
            },
        };
        if trimesh.num_triangles() == 0 {
            return Err(mesh_error(
                "triangles",
                format!("all {} triangles are degenerate", triangles.len()),
            ));
        }
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for t in &triangles {
            for &i in t {
                let p = vertices[i as usize];
                for a in 0..3 {
                    lo[a] = lo[a].min(p[a]);
                    hi[a] = hi[a].max(p[a]);
                }
            }
        }
        let center = Point3::new(
            0.5 * (lo[0] + hi[0]),
            0.5 * (lo[1] + hi[1]),
            0.5 * (lo[2] + hi[2]),
        );
        let radius = triangles
            .iter()
            .flatten()
            .map(|&i| (Point3::from(vertices[i as usize]) - center).norm())
            .fold(0.0, f64::max);
        let half = std::array::from_fn(|a| 0.5 * (hi[a] - lo[a]));
        Ok(Mesh {
            vertices,
            triangles,
            trimesh,
            closed,
            center,
            radius,
            half,
        })
    }

    /// A closed UV sphere of `radius` about the origin with `rings` ≥ 2 latitude bands and
    /// `segments` ≥ 3 longitude segments (`2 · segments · (rings − 1)` triangles, shared vertices):
    /// a watertight mesh for tests, benchmarks and the scene families.
    pub fn uv_sphere(radius: f64, rings: u32, segments: u32) -> Result<Mesh, ShapeError> {
        let (rings, segments) = (rings.max(2), segments.max(3));
        let mut v = vec![[0.0, 0.0, radius]];
        for i in 1..rings {
            let theta = std::f64::consts::PI * f64::from(i) / f64::from(rings);
            for j in 0..segments {
                let phi = std::f64::consts::TAU * f64::from(j) / f64::from(segments);
                v.push([
                    radius * theta.sin() * phi.cos(),
                    radius * theta.sin() * phi.sin(),
                    radius * theta.cos(),
                ]);
            }
        }
        v.push([0.0, 0.0, -radius]);
        let south = 1 + (rings - 1) * segments;
        let at = |i: u32, j: u32| 1 + (i - 1) * segments + (j % segments);
        let mut t = Vec::new();
        for j in 0..segments {
            t.push([0, at(1, j), at(1, j + 1)]);
            t.push([south, at(rings - 1, j + 1), at(rings - 1, j)]);
        }
        for i in 1..rings - 1 {
            for j in 0..segments {
                let (a, b, c, d) = (at(i, j), at(i, j + 1), at(i + 1, j), at(i + 1, j + 1));
                t.push([a, c, b]);
                t.push([b, c, d]);
            }
        }
        Mesh::new(v, t)
    }

    pub fn vertices(&self) -> &[[f64; 3]] {
        &self.vertices
    }

    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// Whether the mesh is closed and so has an inside (see the module documentation).
    pub fn is_closed(&self) -> bool {
        self.closed
    }

    /// The bounding sphere in the mesh frame: centre, radius (every vertex within it).
    pub fn bounding_sphere(&self) -> (Point3<f64>, f64) {
        (self.center, self.radius)
    }

    /// The bounding box: centre and half extents (mesh frame).
    pub fn bounding_box(&self) -> (Point3<f64>, [f64; 3]) {
        (self.center, self.half)
    }

    /// [`Mesh::signed_distance`] where it is below `max`; otherwise a value ≥ `max` (a lower bound,
    /// for a branch and bound that only needs to know the distance is at least `max`). The BVH
    /// search is cut at `max`, which is what makes a far point cheap.
    #[inline]
    pub fn distance_below(&self, p: &Point3<f64>, max: f64) -> f64 {
        if !(max.is_finite() && max > 0.0) {
            return self.signed_distance(p);
        }
        let pt = PVec::new(p.x, p.y, p.z);
        match self
            .trimesh
            .project_local_point_with_max_dist(pt, false, max)
        {
            Some(proj) => {
                let d = (pt - proj.point).length();
                if self.closed && proj.is_inside { -d } else { d }
            }
            // Farther than `max` from every triangle: outside (≥ max) unless a closed mesh holds it.
            None => {
                let inside_box = (0..3).all(|a| (p[a] - self.center[a]).abs() <= self.half[a]);
                if self.closed && inside_box && self.trimesh.contains_local_point(pt) {
                    self.signed_distance(p)
                } else {
                    max
                }
            }
        }
    }

    /// Exact Euclidean distance from `p` (mesh frame) to the mesh: signed for a closed mesh (negative
    /// inside), unsigned for an open one. 1-Lipschitz in `p`.
    #[inline]
    pub fn signed_distance(&self, p: &Point3<f64>) -> f64 {
        let pt = PVec::new(p.x, p.y, p.z);
        let proj = self.trimesh.project_local_point(pt, false);
        let d = (pt - proj.point).length();
        if self.closed && proj.is_inside { -d } else { d }
    }
}

/// A mesh file that could not be read.
#[derive(Debug, thiserror::Error)]
pub enum MeshFileError {
    #[error("cannot read {path}: {reason}")]
    Read { path: String, reason: String },
    #[error("{path}: unknown mesh format (expected .stl or .obj)")]
    Format { path: String },
    #[error("{path}: {reason}")]
    Invalid { path: String, reason: String },
}

/// The vertices (flat x, y, z, m, after `scale`) and triangles (flat indices) of an STL (binary or
/// ASCII) or Wavefront OBJ file (every object of it, triangulated), by extension.
pub fn read_mesh_file(
    path: &std::path::Path,
    scale: f64,
) -> Result<(Vec<f64>, Vec<u64>), MeshFileError> {
    let name = path.display().to_string();
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let read = |reason: String| MeshFileError::Read {
        path: name.clone(),
        reason,
    };
    let (v, t): (Vec<f64>, Vec<u64>) = match ext.as_deref() {
        Some("stl") => {
            let mut f = std::fs::File::open(path).map_err(|e| read(e.to_string()))?;
            let m = stl_io::read_stl(&mut f).map_err(|e| read(e.to_string()))?;
            (
                m.vertices
                    .iter()
                    .flat_map(|v| [v[0], v[1], v[2]].map(f64::from))
                    .collect(),
                m.faces
                    .iter()
                    .flat_map(|f| f.vertices.map(|i| i as u64))
                    .collect(),
            )
        }
        Some("obj") => {
            let opts = tobj::LoadOptions {
                triangulate: true,
                single_index: false,
                ..Default::default()
            };
            let (models, _) = tobj::load_obj(path, &opts).map_err(|e| read(e.to_string()))?;
            let (mut v, mut t) = (Vec::new(), Vec::new());
            for m in models {
                let base = (v.len() / 3) as u64;
                v.extend(m.mesh.positions.iter().map(|&x| f64::from(x)));
                t.extend(m.mesh.indices.iter().map(|&i| base + u64::from(i)));
            }
            (v, t)
        }
        _ => return Err(MeshFileError::Format { path: name }),
    };
    if !(scale.is_finite() && scale > 0.0) {
        return Err(MeshFileError::Invalid {
            path: name,
            reason: format!("scale {scale}: must be finite and > 0"),
        });
    }
    Ok((v.into_iter().map(|x| x * scale).collect(), t))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A closed box mesh (12 triangles, outward) of full extents `size`, centred at the origin.
    pub(crate) fn box_mesh(size: [f64; 3]) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        let h = size.map(|s| 0.5 * s);
        let v: Vec<[f64; 3]> = (0..8)
            .map(|k| {
                [
                    if k & 1 == 0 { -h[0] } else { h[0] },
                    if k & 2 == 0 { -h[1] } else { h[1] },
                    if k & 4 == 0 { -h[2] } else { h[2] },
                ]
            })
            .collect();
        let t = vec![
            [0, 2, 1],
            [1, 2, 3],
            [4, 5, 6],
            [5, 7, 6],
            [0, 1, 4],
            [1, 5, 4],
            [2, 6, 3],
            [3, 6, 7],
            [0, 4, 2],
            [2, 4, 6],
            [1, 3, 5],
            [3, 7, 5],
        ];
        (v, t)
    }

    #[test]
    fn a_closed_box_mesh_has_the_boxs_signed_distance_either_winding() {
        let size = [0.4, 0.2, 0.1];
        let (v, t) = box_mesh(size);
        let shape = super::super::Shape::Box { size };
        let flipped: Vec<[u32; 3]> = t.iter().map(|t| [t[0], t[2], t[1]]).collect();
        for tris in [t.clone(), flipped] {
            let m = Mesh::new(v.clone(), tris).unwrap();
            assert!(m.is_closed());
            for k in 0..400 {
                let s = k as f64 / 400.0;
                let p = Point3::new(0.5 * s - 0.25, 0.3 * (1.0 - s) - 0.15, 0.2 * s - 0.1);
                let want = shape.signed_distance(&p);
                let got = m.signed_distance(&p);
                assert!((got - want).abs() < 1e-9, "{p:?}: {got} vs {want}");
            }
        }
        // Open (one face removed): no inside.
        let m = Mesh::new(v, t[2..].to_vec()).unwrap();
        assert!(!m.is_closed());
        assert!((m.signed_distance(&Point3::origin()) - 0.05).abs() < 1e-12);
    }

    #[test]
    fn a_uv_sphere_is_closed_and_close_to_the_sphere() {
        let m = Mesh::uv_sphere(0.1, 40, 64).unwrap();
        assert!(m.is_closed() && m.triangles().len() == 2 * 64 * 39);
        let d = m.signed_distance(&Point3::origin());
        assert!(d < -0.099 && d > -0.1, "{d}");
        let d = m.signed_distance(&Point3::new(0.0, 0.2, 0.0));
        assert!((d - 0.1).abs() < 1e-3, "{d}");
    }

    #[test]
    fn a_search_cut_at_max_is_exact_below_it_and_at_least_max_above() {
        let (v, t) = box_mesh([0.3, 0.2, 0.1]);
        let closed = Mesh::new(v.clone(), t.clone()).unwrap();
        let open = Mesh::new(v, t[2..].to_vec()).unwrap();
        for m in [closed, open] {
            for k in 0..300 {
                let s = k as f64 / 300.0;
                let p = Point3::new(0.8 * s - 0.4, 0.1 - 0.3 * s, 0.05 * (7.0 * s).sin());
                let exact = m.signed_distance(&p);
                for max in [0.0, 0.01, 0.05, 0.2] {
                    let got = m.distance_below(&p, max);
                    if exact < max {
                        assert!((got - exact).abs() < 1e-12, "{p:?} {max}: {got} {exact}");
                    } else {
                        assert!(got >= max && got <= exact + 1e-12, "{p:?} {max}: {got}");
                    }
                }
            }
        }
    }

    #[test]
    fn limits_and_indices_are_refused_by_name_with_the_numbers() {
        let e = Mesh::from_flat(&[0.0; 9], &vec![0; 3 * (MAX_TRIANGLES + 1)]).unwrap_err();
        assert_eq!(e.field(), "mesh.triangles");
        assert!(
            e.to_string().contains("20001 triangles, at most 20000"),
            "{e}"
        );
        let e = Mesh::from_flat(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0], &[0, 1, 3])
            .unwrap_err();
        assert_eq!(e.field(), "mesh.triangles[0]");
        assert!(e.to_string().contains("index 3 is out of range"), "{e}");
        let e = Mesh::from_flat(
            &[0.0, 0.0, f64::NAN, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            &[0, 1, 2],
        )
        .unwrap_err();
        assert_eq!(e.field(), "mesh.vertices[0]");
        let e = Mesh::from_flat(&[0.0; 8], &[0, 1, 2]).unwrap_err();
        assert_eq!(e.field(), "mesh.vertices");
        assert!(Mesh::from_flat(&[0.0; 9], &[]).is_err());
    }
}
