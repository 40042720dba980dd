"""Mesh files for mesh collision objects: STL (binary or ASCII) and Wavefront OBJ, read into
the flat arrays of `deft.v1.Mesh` (`vertices`: x, y, z per vertex in metres; `triangles`: three vertex
indices per triangle). Pure Python, no dependencies.

The server refuses more than 20000 triangles or 60000 vertices, and an index out of range, naming the
field (`problem.scene.objects[2].mesh.triangles`). A closed mesh (watertight, consistently wound) has an
inside that collides; an open mesh is a surface with no inside.
"""

from __future__ import annotations

import struct
from pathlib import Path

MAX_TRIANGLES = 20_000
MAX_VERTICES = 3 * MAX_TRIANGLES


def _stl(data: bytes) -> tuple[list[float], list[int]]:
    vertices: list[float] = []
    index: dict[tuple[float, float, float], int] = {}
    triangles: list[int] = []

    def vertex(p: tuple[float, float, float]) -> int:
        i = index.get(p)
        if i is None:
            i = index[p] = len(index)
            vertices.extend(p)
        return i

    # Binary: an 80-byte header, a triangle count, 50 bytes a triangle (normal, 3 vertices, attribute).
    if len(data) >= 84:
        (n,) = struct.unpack_from("<I", data, 80)
        if len(data) == 84 + 50 * n:
            for k in range(n):
                f = struct.unpack_from("<12f", data, 84 + 50 * k)
                for v in range(3):
                    triangles.append(vertex(tuple(f[3 + 3 * v: 6 + 3 * v])))
            return vertices, triangles
    text = data.decode("ascii", errors="replace")
    if not text.lstrip().startswith("solid"):
        raise ValueError("not an STL file (neither binary nor ASCII)")
    for line in text.splitlines():
        words = line.split()
        if words[:1] == ["vertex"]:
            triangles.append(vertex(tuple(float(x) for x in words[1:4])))
    if len(triangles) % 3:
        raise ValueError(f"ASCII STL: {len(triangles)} vertices, not 3 per facet")
    return vertices, triangles


def _obj(text: str) -> tuple[list[float], list[int]]:
    vertices: list[float] = []
    triangles: list[int] = []
    for line in text.splitlines():
        words = line.split()
        if not words:
            continue
        if words[0] == "v":
            vertices.extend(float(x) for x in words[1:4])
        elif words[0] == "f":
            n = len(vertices) // 3
            # "i", "i/t", "i/t/n", "i//n"; negative indices count from the end; fans triangulate.
            idx = [int(w.split("/")[0]) for w in words[1:]]
            idx = [i - 1 if i > 0 else n + i for i in idx]
            for k in range(1, len(idx) - 1):
                triangles.extend((idx[0], idx[k], idx[k + 1]))
    return vertices, triangles


def read_mesh(path: str | Path, scale: float = 1.0) -> tuple[list[float], list[int]]:
    """The flat vertices (times `scale`: 0.001 for a file in millimetres) and triangles of an .stl or
    .obj file."""
    path = Path(path)
    if not (scale > 0.0):
        raise ValueError(f"scale {scale}: must be > 0")
    ext = path.suffix.lower()
    if ext == ".stl":
        vertices, triangles = _stl(path.read_bytes())
    elif ext == ".obj":
        vertices, triangles = _obj(path.read_text())
    else:
        raise ValueError(f"{path}: unknown mesh format (expected .stl or .obj)")
    return [x * scale for x in vertices], triangles
