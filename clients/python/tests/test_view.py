"""A generated view opened in headless Chromium (Debian's package; skipped without it).

One trajectory sweeps the arm through a box (`board2`): `deft validate --view` (through
`deft_client.view.write_view`) writes the page, Chromium loads it with every host unresolvable and the
URL hash `#check=scene_collision` (the slider driven to the failing state). The page must report
`view-ok` (no script error, no console error, no blocked request: its CSP forbids all), show the failing
waypoint with the link and `board2` highlighted, and the screenshot must have drawn pixels inside the
arm's and the box's projected boxes."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import struct
import subprocess
import zlib
from pathlib import Path

import pytest

import runtime_tree
from deft_client.view import write_view

READY = [0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4]
W, H = 900, 640
BG = (0xF4, 0xF5, 0xF7)


def chromium() -> str | None:
    for c in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(c):
            return shutil.which(c)
    return None


def browser(url: str, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    argv = [chromium(), "--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--hide-scrollbars",
            "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-first-run",
            "--host-resolver-rules=MAP * ~NOTFOUND", f"--window-size={W},{H}",
            "--virtual-time-budget=4000", *args, url]
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout)


def read_png(path: Path) -> tuple[int, int, list[bytes]]:
    """Width, height and RGB rows of an 8-bit, non-interlaced RGB or RGBA PNG (Chromium's)."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, w = 8, b"", 0
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            w, h, depth, color, _, _, interlace = struct.unpack(">IIBBBBB", body)
            assert depth == 8 and color in (2, 6) and interlace == 0, (depth, color, interlace)
            bpp = 3 if color == 2 else 4
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    raw = zlib.decompress(idat)
    stride = w * bpp
    rows, prev = [], bytearray(stride)
    for y in range(h):
        f, line = raw[y * (stride + 1)], bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for i in range(stride):
            a = line[i - bpp] if i >= bpp else 0
            b, c = prev[i], prev[i - bpp] if i >= bpp else 0
            if f == 1:
                line[i] = (line[i] + a) & 255
            elif f == 2:
                line[i] = (line[i] + b) & 255
            elif f == 3:
                line[i] = (line[i] + (a + b) // 2) & 255
            elif f == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[i] = (line[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        prev = line
        rows.append(bytes(line[i] for i in range(stride) if i % bpp < 3))
    return w, h, rows


def drawn(rows: list[bytes], box: list[int], scale: float) -> int:
    """Pixels inside `box` (CSS px, scaled to the image) that are not the background."""
    x0, y0, x1, y1 = (int(round(v * scale)) for v in box)
    n = 0
    for y in range(max(0, y0), min(len(rows), y1 + 1)):
        r = rows[y]
        for x in range(max(0, x0), min(len(r) // 3, x1 + 1)):
            if max(abs(r[3 * x + k] - BG[k]) for k in range(3)) > 24:
                n += 1
    return n


@pytest.fixture(scope="module")
def deft_bin(tree) -> tuple[str, dict]:
    spec = runtime_tree.load_spec(tree)
    argv, env, _ = runtime_tree.command(spec, ["--version"], as_user=False)
    return argv[0], env


@pytest.fixture(scope="module")
def page(tmp_path_factory, deft_bin) -> tuple[Path, dict]:
    """The view of a sweep of joint 1 through `board2` (placed at the TCP halfway), and its report."""
    if chromium() is None:
        pytest.skip("no chromium: the headless-browser view checks need Debian's chromium (make ci-tools)")
    deft, env = deft_bin
    tmp = tmp_path_factory.mktemp("view")
    goal = list(READY)
    goal[0] += 0.8
    mid = [a + 0.5 * (b - a) for a, b in zip(READY, goal, strict=True)]
    fk = subprocess.run([deft, "fk", ",".join(map(str, mid))], capture_output=True, text=True, env=env, check=True)
    c = json.loads(fk.stdout)["tcp"]["position"]
    n, dur = 64, 3.0
    points = []
    for i in range(n):
        s = i / (n - 1)
        s = s * s * s * (10 - 15 * s + 6 * s * s)  # minimum jerk
        points.append({"positions": [a + s * (b - a) for a, b in zip(READY, goal, strict=True)],
                       "time_from_start": dur * i / (n - 1)})
    scene = {"objects": [
        {"id": "board2", "pose": {"position": c, "orientation": [0, 0, 0, 1]}, "box": {"size": [0.08, 0.08, 0.08]}},
        {"id": "post", "pose": {"position": [-0.4, -0.4, 0.3], "orientation": [0, 0, 0, 1]},
         "cylinder": {"radius": 0.03, "height": 0.6}},
    ]}
    out = tmp / "view.html"
    report = write_view(out, {"points": points}, {"start": READY, "goal": goal}, scene=scene, deft=deft, env=env)
    return out, report


def test_the_failing_scene_check_is_shown_at_its_waypoint_and_drawn(page):
    out, report = page
    check = next(c for c in report["checks"] if c["name"] == "scene_collision")
    assert not check["passed"] and check["at"]["object"] == "board2", check
    html = out.read_text()
    assert len(html) < 3_000_000
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*https?:""", html), "no fetched URL"
    url = out.as_uri() + "#check=scene_collision&floor=off"
    png = out.parent / "view.png"
    dom, shot = browser(url, "--dump-dom"), browser(url, f"--screenshot={png}")
    for r in (dom, shot):
        assert r.returncode == 0, r.stderr[-2000:]
        assert "Uncaught" not in r.stderr, r.stderr[-2000:]
    body = re.search(r"<body([^>]*)>", dom.stdout)
    assert body, dom.stdout[:2000]
    attrs = {k: v.replace("&quot;", '"') for k, v in re.findall(r'data-([a-z-]+)="([^"]*)"', body.group(1))}
    assert attrs.get("status") == "view-ok", attrs.get("status")
    # The slider went to the failing waypoint, the link and the object in contact are highlighted.
    at = check["at"]
    wp = at.get("waypoint")
    if wp is None:
        wp = at["segment"] + (1 if at.get("fraction", 0) >= 0.5 else 0)
    assert int(attrs["waypoint"]) == wp
    assert attrs["check"] == "scene_collision"
    assert set(attrs["highlight"].split(",")) == {at["link"], "board2"}
    # Opened (navigation start to the first frame drawn) in under 2 s, not counting the WebGL context's
    # creation, which takes about a second in the software rasteriser of headless CI (ms on a GPU).
    open_ms, webgl_ms = int(attrs["open-ms"]), int(attrs["webgl-ms"])
    assert open_ms - webgl_ms < 2000, (open_ms, webgl_ms)
    # The arm and board2 are drawn where they project.
    boxes = json.loads(attrs["boxes"])
    w, h, rows = read_png(png)
    scale = w / W
    for name in ("arm", "board2", "post"):
        box = boxes["arm"] if name == "arm" else boxes["objects"][name]
        area = max(1, (box[2] - box[0]) * (box[3] - box[1]) * scale * scale)
        n = drawn(rows, box, scale)
        assert n > 0.1 * area, f"{name}: {n} drawn pixels in {box} ({area:.0f} px²)"
    # Far from everything (the left edge, below the legend) the background shows.
    assert drawn(rows, [0, 120, 40, 400], scale) < 50
    os.environ.get("DEFT_VIEW_PNG") and shutil.copy(png, os.environ["DEFT_VIEW_PNG"])


def test_write_view_takes_the_client_messages(tmp_path, deft_bin):
    """A `deft.v1.Problem` (per-joint failures, an inline scene) and a `deft.v1.JointTrajectory`, as
    the client has them, go to `deft validate --view` as its files (no browser needed)."""
    import deft_client as dc

    deft, env = deft_bin
    goal = list(READY)
    goal[0] += 0.4
    n = 16
    traj = dc.trajectory_from_json({"points": [
        {"positions": [a + (i / (n - 1)) * (b - a) for a, b in zip(READY, goal, strict=True)],
         "time_from_start": 0.2 * i}
        for i in range(n)]})
    cell = dc.scene([dc.collision_object("ball", [0.6, 0.4, 0.6], sphere=0.05)])
    problem = dc.problem(READY, goal, failures=[{"type": "velocity_scale", "joint": 6, "factor": 0.5},
                                                {"type": "position_range", "joint": 0, "min": -1.0, "max": 1.0}],
                         scene=cell, max_duration=5.0)
    out = tmp_path / "v.html"
    report = write_view(out, traj, problem, deft=deft, env=env)
    assert any(c["name"] == "scene_collision" for c in report["checks"])
    html = out.read_text()
    assert '"id":"ball"' in html and len(html) < 3_000_000
    with pytest.raises(ValueError):
        write_view(out, traj, dc.problem(READY, pose_goal=dc.pose_goal([0.4, 0, 0.4])), deft=deft)
