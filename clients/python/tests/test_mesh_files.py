"""Mesh files: binary and ASCII STL and OBJ read into deft.v1.Mesh's flat arrays, shared
vertices merged (STL is a triangle soup), OBJ faces triangulated, the unit scaled. No server."""

from __future__ import annotations

import struct

from deft_client import meshes

# A tetrahedron: 4 vertices, 4 triangles.
V = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)]
T = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]


def test_binary_and_ascii_stl_merge_shared_vertices(tmp_path):
    b = tmp_path / "tet.stl"
    with b.open("wb") as f:
        f.write(b"\0" * 80 + struct.pack("<I", len(T)))
        for t in T:
            f.write(struct.pack("<12fH", 0, 0, 0, *[c for i in t for c in V[i]], 0))
    a = tmp_path / "tet_ascii.stl"
    a.write_text("solid tet\n" + "".join(
        "facet normal 0 0 0\nouter loop\n" + "".join(f"vertex {x} {y} {z}\n" for x, y, z in (V[i] for i in t))
        + "endloop\nendfacet\n" for t in T) + "endsolid tet\n")
    for path in (b, a):
        v, t = meshes.read_mesh(path, scale=0.5)
        assert len(v) == 3 * 4 and len(t) == 3 * 4
        assert max(v) == 0.5
        assert max(t) == 3


def test_obj_faces_are_triangulated_and_indices_from_zero(tmp_path):
    p = tmp_path / "quad.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1/1 2/2 3/3 4/4\nf -4 -3 -2\n")
    v, t = meshes.read_mesh(p)
    assert len(v) == 12
    assert t == [0, 1, 2, 0, 2, 3, 0, 1, 2]
