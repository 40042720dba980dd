#!/usr/bin/env python3
"""The covering sphere model for environment checks (floor, scene objects): the tuned self-collision
spheres of `models/panda.urdf`, inflated per link until they cover the real surface.

Input: `models/panda.surface-points.json` (scripts/surface_points.py): per link, points of the
detailed mesh and a covering radius `h` (every real surface point lies within `h` of a point). Each
point is assigned to the sphere it sticks out of least (`|p − c| − r` smallest); each sphere's radius
becomes its farthest assigned point's distance plus `h`, so the union of spheres contains every
point's `h`-ball, hence the real surface. Re-assigning against the inflated radii and shrinking again
repeats until nothing changes (the radii only shrink; centres stay the tuned ones, which sit on the
links' axes: spheres centred on the shell would stick out by their radius). Centres are the URDF's
(exact to 0.1 mm); radii are rounded up to 0.1 mm.

Output: the `environment` section of `models/panda.robot.json` (its last key, rewritten in place; the
rest of the file is untouched): model name, source file sha256, per-link spheres `[x, y, z, r]` and
per-link fit figures (how far the spheres reach beyond the surface along the worst direction, the
largest inflation). Run: `.venv/bin/python scripts/fit_environment_spheres.py` (numpy only; `--check`
compares instead of writing). Deterministic: the same input gives the same bytes.
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import json
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
MODEL = "panda-covering-v2"
UNIT = 1e-4


def surface_points(doc: dict, link: str) -> tuple[np.ndarray, float]:
    entry = doc["links"][link]
    raw = base64.b64decode(entry["points_i16le_b64"])
    return np.frombuffer(raw, dtype="<i2").reshape(-1, 3).astype(float) * doc["unit"], entry["covering_radius_m"]


def tuned_spheres(urdf: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    out = {}
    for link in ET.parse(urdf).getroot().findall("link"):
        centres, radii = [], []
        for c in link.findall("collision"):
            s = c.find("geometry/sphere")
            if s is None:
                continue
            o = c.find("origin")
            centres.append([float(x) for x in (o.get("xyz") if o is not None else "0 0 0").split()])
            radii.append(float(s.get("radius")))
        if centres:
            out[link.get("name")] = (np.array(centres), np.array(radii))
    return out


def inflate(points: np.ndarray, centres: np.ndarray, radii: np.ndarray, h: float) -> np.ndarray:
    """Radii covering every point's h-ball, each point by the sphere it sticks out of least."""
    r = radii.copy()
    dist = np.linalg.norm(points[:, None, :] - centres[None], axis=2)
    for _ in range(100):
        owner = np.argmin(dist - r[None], axis=1)
        new = np.zeros_like(r)
        np.maximum.at(new, owner, dist[np.arange(len(points)), owner] + h)
        new = np.ceil(new / UNIT - 1e-9) * UNIT
        if np.array_equal(new, r):
            break
        r = new
    # Spheres that own no point are dropped (radius 0).
    return r


def support_excess(points: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> tuple[float, float]:
    """How far the spheres reach beyond the points along a direction (the support functions'
    difference), worst and mean over 4000 seeded directions: what a plane check (the floor) loses."""
    u = np.random.default_rng(18).normal(size=(4000, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    d = (centres @ u.T + radii[:, None]).max(0) - (points @ u.T).max(0)
    return float(d.max()), float(d.mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--points", type=Path, default=ROOT / "models/panda.surface-points.json")
    ap.add_argument("--urdf", type=Path, default=ROOT / "models/panda.urdf")
    ap.add_argument("--extras", type=Path, default=ROOT / "models/panda.robot.json")
    ap.add_argument("--check", action="store_true", help="compare with --extras instead of writing it")
    args = ap.parse_args()

    raw = args.points.read_bytes()
    doc = json.loads(raw)
    tuned = tuned_spheres(args.urdf)
    spheres, fit = {}, {}
    for link in doc["links"]:
        points, h = surface_points(doc, link)
        centres, radii = tuned[link]
        r = inflate(points, centres, radii, h)
        keep = r > 0
        centres, r = centres[keep], r[keep]
        worst, mean = support_excess(points, centres, r)
        spheres[link] = [[round(float(x), 4) for x in c] + [round(float(s), 4)]
                         for c, s in zip(centres, r, strict=True)]
        fit[link] = {
            "spheres": int(len(r)),
            "inflated_by_max_m": round(float((r - radii[keep]).max()), 4),
            "beyond_surface_worst_m": round(worst, 4),
            "beyond_surface_mean_m": round(mean, 4),
        }
        print(f"{link}: {len(r)} spheres, inflated ≤ {fit[link]['inflated_by_max_m'] * 1000:.1f} mm, beyond "
              f"the surface ≤ {worst * 1000:.1f} mm (mean over directions {mean * 1000:.1f} mm)", file=sys.stderr)
    section = {
        "model": MODEL,
        "comment": "Spheres per link, [x, y, z, r] in the link frame, m, that cover the real surface "
                   "(scripts/fit_environment_spheres.py from the surface points); used by the floor and "
                   "scene checks. Self-collision keeps the URDF's tuned spheres.",
        "surface_points": {"file": args.points.name, "sha256": hashlib.sha256(raw).hexdigest()},
        "spheres": spheres,
        "fit": fit,
    }
    text = args.extras.read_text()
    key = ',\n  "environment": '
    head = text[: text.index(key)] if key in text else text.rstrip().removesuffix("}").rstrip()
    body = json.dumps(section, indent=2).replace("\n", "\n  ")
    # One sphere per line: the arrays of four numbers are folded back.
    body = fold_number_arrays(body)
    new = f"{head}{key}{body}\n}}\n"
    json.loads(new)
    if args.check:
        same = new == text
        print("same" if same else f"{args.extras} differs", file=sys.stderr)
        sys.exit(0 if same else 1)
    args.extras.write_text(new)
    print(f"wrote the environment section of {args.extras}", file=sys.stderr)


def fold_number_arrays(text: str) -> str:
    """`[\\n  1,\\n  2\\n]` → `[1, 2]` for arrays of numbers only."""
    import re

    pattern = re.compile(r"\[\s*(-?[\d.e-]+(?:,\s*-?[\d.e-]+)*)\s*\]")
    return pattern.sub(lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]", text)


if __name__ == "__main__":
    main()
