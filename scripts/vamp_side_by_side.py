#!/usr/bin/env python3
"""deft's RRT-Connect beside VAMP's on the same start–goal pairs, in one run on this machine.

VAMP (Thomason et al., "Motions in Microseconds via Vectorized Sampling-Based Planning", ICRA 2024) is
built from its PyPI sdist (`vamp-planner`, pinned below with its sha256) into a scratch venv under
target/vamp-venv/, then:

1. `deft bench-rrt --draw hard|random --count N --seed S --write SET` draws each problem set with the
   project's samplers (nominal embodiment): "hard" (the straight segment collides) and "random" in
   the empty scene (self-collision and floor only), and "boxes" (hard problems among a few
   axis-aligned boxes, the same boxes given to both: deft scene boxes, VAMP cuboids);
2. `deft bench-rrt --problems SET --scalar --without-surface --search-only` plans each set on the lanes
   (vectorized checks, the default), the scalar checks and the robot without its real surface, with and
   without smoothing;
3. this script, re-run under the venv's python (`--vamp-worker`), plans the same pairs with VAMP's
   RRT-Connect (`vamp.configure_robot_and_planner_with_kwargs("panda", "rrtc")`, Halton sampler reset
   before each plan) and its `simplify`; it checks that every start and goal lies inside VAMP's joint
   box and is valid in VAMP's sphere model (and counts those that are not);
4. prints one table: median, p95, successes per planner and set, and deft ÷ VAMP.

Each problem is timed alone: planned `--repeats` times, its time the median of those (deft: wall time
around `rrt_connect::plan` in the process; VAMP: the planner's own `nanoseconds`, C++ only, and the
wall time around the Python call). deft's default plan includes its shortcut smoothing; it is compared
with VAMP's plan + simplify, and deft's search alone with VAMP's plan alone.

The caveats, in the output and in docs/benchmarks.md: VAMP's joint box is compiled in and wider than
the nominal limits; its collision model is its own spheres (no floor, no real-surface check); its edges
are checked at its own resolution (1/32 of the range's unit), deft's at 0.05 rad max-norm.

Building VAMP's sdist: its CMake downloads CPM.cmake and each C++ dependency from GitHub. Here the
download step (cmake/FetchInitCPM.cmake) is replaced by a shim that takes every dependency from a local
folder: Eigen and pdqsort from Debian (`apt-get install cmake g++ libeigen3-dev pdqsort-dev`, done by
the script when run as root), nanobind from PyPI (the sdist's build requirement), and the two that no
registry here carries, KavrakiLab/nigh (commit 9713099) and lemire/SIMDxorshift (commit 857c1a0), from
`--deps DIR` (DIR/nigh, DIR/SIMDxorshift: those repositories' files at those commits). Without them the
script stops and says so.

    python3 scripts/vamp_side_by_side.py --deps target/vamp-deps [--count 200] [--repeats 5]

Standard library only (the worker needs the venv's vamp and numpy).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tarfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VAMP_VERSION = "0.6.4"
VAMP_SHA256 = "d3150c6b67ff941af9ad56480b31d3fb73b12211ea21dc684f7737b059f6daba"
# The GitHub dependencies VAMP's CMake pins (cmake/Dependencies.cmake), and a file each must have.
GITHUB_DEPS = {
    "nigh": ("KavrakiLab/nigh", "97130999440647c204e0265d05a997dbd8da4e70", "src/nigh/kdtree_batch.hpp"),
    "SIMDxorshift": (
        "lemire/SIMDxorshift",
        "857c1a01df53cf1ee1ae8db3238f0ef42ef8e490",
        "include/simdxorshift128plus.h",
    ),
}
DEBIAN_PACKAGES = {"cmake": "/usr/bin/cmake", "g++": "/usr/bin/g++", "libeigen3-dev": "/usr/include/eigen3/Eigen/Dense",
                   "pdqsort-dev": "/usr/include/pdqsort.h"}

CPM_SHIM = """\
# deft scripts/vamp_side_by_side.py: replaces VAMP's FetchInitCPM.cmake (which downloads CPM.cmake, then
# each dependency, from GitHub). Every CPMAddPackage("gh:owner/name#commit") is served from a local
# source folder given as -DVAMP_DEP_<name>=DIR; nanobind from the nanobind package of the build env.
macro(CPMAddPackage spec)
  string(REGEX MATCH "^gh:([^/]+)/([^#]+)#(.*)$" _vamp_dep_match "${spec}")
  set(_vamp_dep "${CMAKE_MATCH_2}")
  if(_vamp_dep STREQUAL "nanobind")
    execute_process(COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
      OUTPUT_VARIABLE nanobind_ROOT OUTPUT_STRIP_TRAILING_WHITESPACE)
    find_package(nanobind CONFIG REQUIRED)
  elseif(DEFINED VAMP_DEP_${_vamp_dep})
    message(STATUS "VAMP dependency ${spec}: ${VAMP_DEP_${_vamp_dep}}")
    set(${_vamp_dep}_SOURCE_DIR "${VAMP_DEP_${_vamp_dep}}")
    set(${_vamp_dep}_ADDED YES)
  else()
    message(FATAL_ERROR "VAMP dependency ${spec}: no local source; pass -DVAMP_DEP_${_vamp_dep}=DIR")
  endif()
endmacro()
"""

# A few axis-aligned boxes around the arm (deft scene JSON; VAMP gets the same as cuboids).
BOXES = {
    "objects": [
        {"id": "front", "pose": {"position": [0.55, 0.0, 0.3], "orientation": [0, 0, 0, 1]},
         "box": {"size": [0.16, 0.5, 0.6]}},
        {"id": "left", "pose": {"position": [0.0, 0.6, 0.45], "orientation": [0, 0, 0, 1]},
         "box": {"size": [0.6, 0.1, 0.9]}},
        {"id": "overhead", "pose": {"position": [0.35, -0.35, 0.95], "orientation": [0, 0, 0, 1]},
         "box": {"size": [0.3, 0.3, 0.08]}},
        {"id": "back", "pose": {"position": [-0.45, -0.3, 0.3], "orientation": [0, 0, 0, 1]},
         "box": {"size": [0.2, 0.2, 0.6]}},
    ],
    "padding": 0.0,
}


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def ensure_debian() -> list[str]:
    """Installs the Debian packages the build needs (as root); returns those installed now."""
    missing = [p for p, f in DEBIAN_PACKAGES.items() if not Path(f).exists()]
    if not missing:
        return []
    if os.geteuid() != 0:
        sys.exit(f"VAMP's build needs the Debian packages {' '.join(missing)}: apt-get install {' '.join(missing)}")
    log(f"apt-get install {' '.join(missing)}")
    subprocess.run(["apt-get", "update"], check=True, stdout=subprocess.DEVNULL)
    subprocess.run(["apt-get", "install", "-y", *missing], check=True, stdout=subprocess.DEVNULL)
    return missing


def check_deps(deps: Path | None) -> dict[str, Path]:
    """The local sources of the GitHub-only dependencies; stops with what is missing."""
    found, missing = {}, []
    for name, (repo, commit, probe) in GITHUB_DEPS.items():
        d = (deps / name) if deps else None
        if d is None or not (d / probe).is_file():
            missing.append(f"  {name}: the files of {repo} at commit {commit} in {deps or 'DIR'}/{name} "
                           f"(needs {probe})")
        else:
            found[name] = d.resolve()
    if missing:
        sys.exit("VAMP's sdist builds with C++ dependencies that neither PyPI nor Debian carries; give --deps DIR "
                 "with:\n" + "\n".join(missing))
    return found


def build_vamp(venv: Path, deps: Path | None) -> dict:
    """The scratch venv with vamp built from its sdist (skipped when it imports already)."""
    python = venv / "bin" / "python"
    if python.exists() and subprocess.run([python, "-c", "import vamp"], capture_output=True).returncode == 0:
        return {"built": False}
    found = check_deps(deps)
    apt = ensure_debian()
    t0 = time.monotonic()
    if not python.exists():
        subprocess.run([sys.executable, "-m", "venv", venv], check=True)
    sdist_dir = venv / "sdist"
    sdist = sdist_dir / f"vamp_planner-{VAMP_VERSION}.tar.gz"
    if not sdist.exists():
        subprocess.run([python, "-m", "pip", "download", "--no-deps", "--no-binary", "vamp-planner", "-d", sdist_dir,
                        f"vamp-planner=={VAMP_VERSION}"], check=True)
    if sha256(sdist) != VAMP_SHA256:
        sys.exit(f"{sdist}: sha256 {sha256(sdist)}, expected {VAMP_SHA256}")
    src = venv / "src"
    shutil.rmtree(src, ignore_errors=True)
    with tarfile.open(sdist) as t:
        t.extractall(src, filter="data")
    tree = src / f"vamp_planner-{VAMP_VERSION}"
    (tree / "cmake" / "FetchInitCPM.cmake").write_text(CPM_SHIM)
    pdq = venv / "deps" / "pdqsort"
    pdq.mkdir(parents=True, exist_ok=True)
    shutil.copy(DEBIAN_PACKAGES["pdqsort-dev"], pdq / "pdqsort.h")
    defines = {"VAMP_DEP_nigh": found["nigh"], "VAMP_DEP_SIMDxorshift": found["SIMDxorshift"],
               "VAMP_DEP_pdqsort": pdq.resolve(),
               # The Panda alone (the sdist's default builds five robots: about 5x the compile time).
               "VAMP_ROBOT_MODULES": "panda", "VAMP_ROBOT_STRUCTS": "Panda"}
    cmd = [python, "-m", "pip", "install", "-v", "--no-binary", "vamp-planner"]
    cmd += [f"--config-settings=cmake.define.{k}={v}" for k, v in defines.items()]
    cmd.append(str(tree))
    log(f"building VAMP {VAMP_VERSION} from its sdist (log: {venv / 'build.log'})")
    with open(venv / "build.log", "w") as out:
        r = subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT)
    if r.returncode != 0:
        sys.exit(f"VAMP's build failed: see {venv / 'build.log'}")
    seconds = time.monotonic() - t0
    log(f"VAMP built in {seconds:.0f} s")
    return {"built": True, "seconds": round(seconds, 1), "apt_installed": apt,
            "deps": {k: shown(v) for k, v in found.items()}}


def shown(path: Path) -> str:
    """`path` relative to the repository when inside it (for the report)."""
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


# ---- the VAMP worker (runs under the venv's python) ----

def vamp_worker(set_path: Path, out_path: Path, repeats: int) -> None:
    """Plans the set with VAMP twice: among the set's boxes as they are (VAMP has no floor), and with a
    floor box added whose top is 1 mm below VAMP's lowest sphere at the zero configuration (its fixed
    base: a floor at z = 0 would collide with it), the nearest VAMP comes to deft's floor at z = 0."""
    import numpy as np
    import vamp

    problem_set = json.loads(set_path.read_text())
    module, planner, settings, simp = vamp.configure_robot_and_planner_with_kwargs("panda", "rrtc")
    rng = module.halton()
    boxes = []
    for o in (problem_set.get("scene") or {}).get("objects", []):
        if "box" not in o or (o.get("pose") or {}).get("orientation", [0, 0, 0, 1]) != [0, 0, 0, 1]:
            sys.exit(f"object {o.get('id')}: only axis-aligned boxes are given to VAMP")
        boxes.append((o["pose"]["position"], [s / 2 for s in o["box"]["size"]]))
    floor_top = min(sp.z - sp.r for sp in module.fk([0.0] * 7)) - 0.001
    lo, hi = np.asarray(module.lower_bounds()), np.asarray(module.upper_bounds())
    pairs = [(np.asarray(p["start"], dtype=np.float32), np.asarray(p["goal"], dtype=np.float32))
             for p in problem_set["problems"]]
    out = {"vamp_version": VAMP_VERSION, "robot": "panda", "planner": "rrtc", "sampler": "halton",
           "settings": {k: getattr(settings, k) for k in ("range", "max_iterations", "max_samples", "balance")},
           "resolution": module.resolution(), "n_spheres": module.n_spheres(), "floor_top": floor_top,
           "lower_bounds": lo.tolist(), "upper_bounds": hi.tolist(), "repeats": repeats, "envs": {}}
    paths = {}
    for name, floor in (("as_shipped", False), ("floor", True)):
        env = vamp.Environment()
        for center, half in boxes + ([([0.0, 0.0, floor_top - 0.5], [3.0, 3.0, 0.5])] if floor else []):
            env.add_cuboid(vamp.Cuboid(center, [0.0, 0.0, 0.0], half))
        rows, env_paths = vamp_plan_all(module, planner, settings, simp, rng, env, pairs, repeats, (lo, hi))
        out["envs"][name] = rows
        paths[f"vamp_{name}_plan"], paths[f"vamp_{name}_simplified"] = env_paths
    out_path.write_text(json.dumps(out, indent=1) + "\n")
    out_path.with_suffix(".paths.json").write_text(json.dumps(paths) + "\n")


def vamp_plan_all(module, planner, settings, simp, rng, env, pairs, repeats, bounds):
    """Each pair planned `repeats` times (the Halton sampler reset each time): per problem the medians."""
    import numpy as np

    def plan_once(s, g):
        rng.reset()
        t0 = time.perf_counter_ns()
        r = planner(s, g, env, settings, rng)
        t1 = time.perf_counter_ns()
        simple = module.simplify(r.path, env, simp, rng) if r.solved else None
        return r, t1 - t0, simple

    plan_once(*pairs[0])  # warm-up
    lo, hi = bounds
    rows, raw, simplified = [], [], []
    for s, g in pairs:
        inside = bool(np.all((s >= lo) & (s <= hi)) and np.all((g >= lo) & (g <= hi)))
        valid = bool(module.validate(s, env) and module.validate(g, env))
        plan_ns, wall_ns, total_ns = [], [], []
        for _ in range(repeats):
            r, wall, simple = plan_once(s, g)
            plan_ns.append(r.nanoseconds)
            wall_ns.append(wall)
            total_ns.append(r.nanoseconds + (simple.nanoseconds if simple is not None else 0))
        solved = bool(r.solved)
        rows.append({"inside_limits": inside, "valid": valid, "solved": solved,
                     "direct": solved and len(r.path) == 2, "iterations": int(r.iterations),
                     "plan_ms": statistics.median(plan_ns) / 1e6, "wall_ms": statistics.median(wall_ns) / 1e6,
                     "plan_simplify_ms": statistics.median(total_ns) / 1e6})
        raw.append(r.path.numpy().tolist() if solved else None)
        simplified.append(simple.path.numpy().tolist() if solved else None)
    return rows, (raw, simplified)


# ---- the orchestrator ----

def percentile(values: list[float], p: float) -> float:
    s = sorted(values)
    return s[round((len(s) - 1) * p)]


def summary(name: str, times: list[float], successes: int, n: int) -> dict:
    return {"name": name, "median_ms": percentile(times, 0.5), "p95_ms": percentile(times, 0.95),
            "successes": successes, "problems": n}


VAMP_ENVS = {"as_shipped": "VAMP", "floor": "VAMP + floor box"}


def vamp_rows(v: dict) -> list[dict]:
    rows = []
    for env, label in VAMP_ENVS.items():
        ps = v["envs"][env]
        n, ok = len(ps), sum(p["solved"] for p in ps)
        rows += [summary(f"{label} (plan)", [p["plan_ms"] for p in ps], ok, n),
                 summary(f"{label} (plan + simplify)", [p["plan_simplify_ms"] for p in ps], ok, n)]
    return rows


DEFT_NAMES = {
    "lanes": "deft lanes", "scalar": "deft scalar", "lanes_without_surface": "deft lanes without surface",
    "lanes_vamp_floor": "deft lanes, floor at VAMP's",
}


def deft_rows(d: dict) -> list[dict]:
    rows = []
    for v in d["variants"]:
        base = v["name"].removesuffix("_search_only")
        name = DEFT_NAMES.get(base, base) + (" (search only)" if v["name"].endswith("_search_only") else "")
        rows.append(summary(name, v["times_ms"], v["successes"], v["problems"]))
    return rows


def both_searched(d: dict, ps: list[dict]) -> list[dict]:
    """Medians over the problems neither deft (lanes) nor VAMP + floor box solved by the straight segment."""
    lanes = {x["name"]: x for x in d["variants"]}
    deft_direct = set(lanes["lanes"]["direct_indices"])
    both = [i for i, p in enumerate(ps) if not p["direct"] and i not in deft_direct]
    if not both:
        return []
    pick = [("VAMP + floor box (plan)", [ps[i]["plan_ms"] for i in both]),
            ("VAMP + floor box (plan + simplify)", [ps[i]["plan_simplify_ms"] for i in both]),
            ("deft lanes", [lanes["lanes"]["times_ms"][i] for i in both]),
            ("deft lanes (search only)", [lanes["lanes_search_only"]["times_ms"][i] for i in both])]
    return [summary(name, t, 0, len(both)) for name, t in pick]


def run_set(name: str, deft: Path, out: Path, args: argparse.Namespace, draw: str, scene: dict | None) -> dict:
    set_path = out / f"{name}.set.json"
    cmd = [deft, "bench-rrt", "--draw", draw, "--count", str(args.count), "--seed", str(args.seed),
           "--write", set_path, "--write-only"]
    if scene is not None:
        scene_path = out / f"{name}.scene.json"
        scene_path.write_text(json.dumps(scene, indent=1) + "\n")
        cmd += ["--scene", scene_path]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    log(f"[{name}] deft bench-rrt ({args.count} problems, {args.repeats} repeats)")
    deft_out = out / f"{name}.deft.json"
    subprocess.run([deft, "bench-rrt", "--problems", set_path, "--repeats", str(args.repeats), "--scalar",
                    "--without-surface", "--search-only", "--out", deft_out], check=True, stdout=subprocess.DEVNULL)
    log(f"[{name}] VAMP rrtc")
    vamp_out = out / f"{name}.vamp.json"
    subprocess.run([args.venv / "bin" / "python", __file__, "--vamp-worker", set_path, vamp_out,
                    "--repeats", str(args.repeats)], check=True)
    d, v = json.loads(deft_out.read_text()), json.loads(vamp_out.read_text())
    # deft again with its floor where VAMP's floor box is (lanes only): the same problem as VAMP + floor box.
    log(f"[{name}] deft bench-rrt, floor at z = {v['floor_top']:.3f}")
    low = json.loads(subprocess.run([deft, "bench-rrt", "--problems", set_path, "--repeats", str(args.repeats),
                                     "--search-only", "--throughput", "0", "--floor-z", str(v["floor_top"])],
                                    check=True, capture_output=True, text=True).stdout)
    for x in low["variants"]:
        x["name"] = x["name"].replace("lanes", "lanes_vamp_floor")
    d["variants"] += low["variants"]
    check = [deft, "bench-rrt", "--problems", set_path, "--check-paths", vamp_out.with_suffix(".paths.json")]
    checked = json.loads(subprocess.run(check + ["--without-surface"], check=True, capture_output=True,
                                        text=True).stdout)["path_checks"]
    # The same paths with deft's floor lowered to VAMP's floor box: what the robot models alone make of them.
    at_vamp_floor = json.loads(subprocess.run(check + ["--floor-z", str(v["floor_top"])], check=True,
                                              capture_output=True, text=True).stdout)["path_checks"]
    for c in at_vamp_floor:
        c["label"] += "_deft_floor_at_vamp_floor"
    checked += [c for c in at_vamp_floor if c["label"].startswith("vamp_floor_")]
    envs = v["envs"]
    return {"set": name, "draw": draw, "scene_objects": d["scene_objects"], "rows": vamp_rows(v) + deft_rows(d),
            "both_searched": both_searched(d, envs["floor"]),
            "vamp_paths_by_deft": checked, "vamp_floor_top": v["floor_top"],
            "outside_vamp_limits": sum(not p["inside_limits"] for p in envs["as_shipped"]),
            "invalid_for_vamp": {e: sum(not p["valid"] for p in ps) for e, ps in envs.items()},
            "direct": {"deft": next(x["direct"] for x in d["variants"] if x["name"] == "lanes"),
                       **{f"vamp_{e}": sum(p["direct"] for p in ps) for e, ps in envs.items()}},
            "vamp_wall_ms_median": {e: percentile([p["wall_ms"] for p in ps], 0.5) for e, ps in envs.items()},
            "throughput": d["throughput"]}


def table(results: list[dict]) -> str:
    lines = ["| set | planner | median | p95 | solved | median ÷ VAMP+floor | p95 ÷ VAMP+floor | median ÷ VAMP |",
             "|---|---|---|---|---|---|---|---|"]
    for r in results:
        rows = {x["name"]: x for x in r["rows"]}
        for x in r["rows"]:
            kind = "plan" if "search only" in x["name"] else "plan + simplify"
            floor, bare = rows[f"VAMP + floor box ({kind})"], rows[f"VAMP ({kind})"]
            ratio = " | | " if x["name"].startswith("VAMP") else (
                f"{x['median_ms'] / floor['median_ms']:.1f}× | {x['p95_ms'] / floor['p95_ms']:.1f}× | "
                f"{x['median_ms'] / bare['median_ms']:.1f}×")
            lines.append(f"| {r['set']} | {x['name']} | {x['median_ms']:.3f} ms | {x['p95_ms']:.3f} ms | "
                         f"{x['successes']}/{x['problems']} | {ratio} |")
    return "\n".join(lines)


def notes(r: dict) -> list[str]:
    inv = r["invalid_for_vamp"]
    lines = [f"{r['set']}: {r['scene_objects']} boxes; starts/goals outside VAMP's joint box: "
             f"{r['outside_vamp_limits']}; problems invalid for VAMP: {inv['as_shipped']} (as shipped), "
             f"{inv['floor']} (with the floor box); solved by the straight segment: " +
             ", ".join(f"{k} {n}" for k, n in r["direct"].items()) +
             "; VAMP's wall time around the Python call (median): " +
             ", ".join(f"{k} {ms:.3f} ms" for k, ms in r["vamp_wall_ms_median"].items())]
    if r["both_searched"]:
        n = r["both_searched"][0]["problems"]
        lines.append(f"  the {n} problems that neither deft nor VAMP + floor box solved by the straight segment: " +
                     "; ".join(f"{x['name']} {x['median_ms']:.3f} / {x['p95_ms']:.3f} ms" for x in r["both_searched"])
                     + " (median / p95)")
    for c in r["vamp_paths_by_deft"]:
        if c["label"].endswith("_without_surface"):
            continue  # in summary.json: the same paths on deft's covering spheres
        floor = f"floor at z = {r['vamp_floor_top']:.3f}" if c["label"].endswith("_at_vamp_floor") else "floor at z = 0"
        lines.append(f"  {c['label']} paths checked by deft ({c['checks']}, {floor}, 0.05 rad): {c['colliding']} of "
                     f"{c['paths']} collide (at the first colliding configuration: " +
                     (", ".join(f"{k} {n}" for k, n in c["failing_checks"].items()) or "-") +
                     f"), {c['outside_limits']} leave the nominal limits")
    for t in r["throughput"]:
        lines.append(f"  deft {t['name']}: {t['ns_per_check']:.0f} ns per configuration check amortized "
                     f"({t['checks_per_s'] / 1e6:.2f} M/s, {t['free']}/{t['configurations']} free)")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--deps", type=Path, help="folder with nigh/ and SIMDxorshift/ (VAMP's GitHub-only deps)")
    ap.add_argument("--venv", type=Path, default=ROOT / "target" / "vamp-venv")
    ap.add_argument("--deft", type=Path, default=ROOT / "target" / "release" / "deft")
    ap.add_argument("--out", type=Path, default=ROOT / "target" / "vamp-side-by-side")
    ap.add_argument("--count", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--sets", default="hard,random,boxes", help="comma separated: hard, random, boxes")
    ap.add_argument("--vamp-worker", nargs=2, type=Path, metavar=("SET", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.vamp_worker:
        vamp_worker(*args.vamp_worker, args.repeats)
        return
    if not args.deft.exists():
        sys.exit(f"--deft {args.deft}: missing; build it with `cargo build --release --locked`")
    build = build_vamp(args.venv, args.deps)
    args.out.mkdir(parents=True, exist_ok=True)
    load_before = Path("/proc/loadavg").read_text().split()[:3]
    sampled, stop = [], threading.Event()
    sampler = threading.Thread(target=sample_load, args=(sampled, stop), daemon=True)
    sampler.start()
    sets = {"hard": ("hard", None), "random": ("random", None), "boxes": ("hard", BOXES)}
    t0 = time.monotonic()
    results = [run_set(name, args.deft, args.out, args, *sets[name]) for name in args.sets.split(",")]
    seconds = time.monotonic() - t0
    stop.set()
    sampler.join()
    load_after = Path("/proc/loadavg").read_text().split()[:3]
    load_during = f"{min(sampled):.2f}–{max(sampled):.2f}" if sampled else "n/a"
    report = {"machine": {"cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version(),
                          "load_before": load_before, "load_after": load_after, "load_1min_during": sampled,
                          "run_seconds": round(seconds, 1)},
              "vamp_build": build, "count": args.count, "seed": args.seed, "repeats": args.repeats,
              "sets": results}
    (args.out / "summary.json").write_text(json.dumps(report, indent=1) + "\n")
    text = "\n".join([table(results), "", *[line for r in results for line in notes(r)], "",
                      f"load average (1, 5, 15 min) before {' '.join(load_before)}, after {' '.join(load_after)}; "
                      f"1-min load sampled during the run ({seconds:.0f} s) {load_during}; {os.cpu_count()} cores, "
                      f"{cpu_model()}", CAVEATS])
    (args.out / "table.md").write_text(text + "\n")
    print(text)
    print(f"Files: {shown(args.out.resolve())}")


CAVEATS = (
    "Caveats: VAMP's joint box is compiled in and wider than deft's nominal limits (the problems are drawn inside "
    "the nominal ones); VAMP checks its own spheres (no real surface) at its own edge resolution (1/32), and has no "
    "floor: 'VAMP + floor box' adds a box whose top is just under VAMP's fixed base sphere (about 3 cm below deft's "
    "floor at z = 0). deft's default plan includes its shortcut smoothing (set beside VAMP plan + simplify), its "
    "search alone beside VAMP's plan alone. VAMP's times are its planner's own nanoseconds (C++ only).")


def sample_load(out: list[float], stop: threading.Event) -> None:
    while not stop.wait(5.0):
        out.append(float(Path("/proc/loadavg").read_text().split()[0]))


def cpu_model() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor()


if __name__ == "__main__":
    main()
