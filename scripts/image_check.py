#!/usr/bin/env python3
"""`make test-image`: build the container image (prebuilt mode, scripts/image.py) with buildah and check it
for real, then prove that a broken Dockerfile or image fails these checks.

  1. build   scripts/image.py's prebuilt build (stand-in bases unless the registry can be reached)
  2. static  the Dockerfiles' COPY sources are in the context (Dockerfile.cuda included: no GPU here)
  3. tree    a container of the image, mounted: the runtime stage's files under its WORKDIR and nothing
             else there, the model card + its ONNX file, libonnxruntime, the ENTRYPOINT; no compiler,
             cargo/rustup/pip, cache, wheel, Rust source or /src anywhere
  4. serve   the image's ENTRYPOINT + CMD started as its USER with its Env and WorkingDir (all read from
             `buildah inspect`), in a network namespace of its own (its default ports, no clash with
             this machine's): its HEALTHCHECK command until it passes, then from outside the container
             health, model info (the image's card and ONNX file), Plan + Validate with the Python client,
             /metrics; the process's uid/gid, environment, cwd; its STOPSIGNAL, exit 0 within
             DEFT_DRAIN_SECONDS + margin
  5. layers  the image's size and each layer's
  6. broken  a COPY of a missing file fails the build; a wrong ENTRYPOINT (set on a copy of the image)
             fails the serve check

    scripts/image_check.py [--bases auto|standin|registry] [--cache DIR]
    scripts/image_check.py serve IMAGE          # step 4 alone (exit 1 with the reason when it fails)

Needs root, buildah (and debootstrap for the stand-ins: make ci-tools) and the installed Python client
(make ship-venv). Standard library besides the client.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import image  # noqa: E402 (this folder, put on sys.path just above)
import runtime_tree  # noqa: E402

REPO = image.REPO
START = [0.0, -0.6, 0.0, -2.2, 0.0, 1.6, 0.785]  # the client tests' easy pair (clients/python/tests)
GOAL = [0.8, -0.3, 0.2, -1.8, 0.1, 1.5, 0.6]
STOP_MARGIN_S = 5.0  # on top of DEFT_DRAIN_SECONDS: process exit and buildah's own teardown
BUILDAH_RUN_OVERHEAD_S = 10.0  # a `buildah run` sets up a mount namespace each time: on top of the timeouts


class CheckFailed(Exception):
    pass


def ok(msg: str) -> None:
    print(f"  ok  {msg}", flush=True)


def need(cond: bool, msg: str) -> None:
    if not cond:
        raise CheckFailed(msg)


# ---------------------------------------------------------------------------------------------------
# The image's configuration, as `buildah inspect --type image` gives it
# ---------------------------------------------------------------------------------------------------


@dataclass
class Healthcheck:
    test: list[str]  # argv (CMD-SHELL as /bin/sh -c)
    interval: float
    timeout: float
    start_period: float
    retries: int


@dataclass
class ImageConfig:
    entrypoint: list[str]
    cmd: list[str]
    user: str
    env: dict[str, str]
    workdir: str
    healthcheck: Healthcheck | None
    stopsignal: str | None
    exposed: list[str]
    labels: dict[str, str] = field(default_factory=dict)

    @property
    def uid_gid(self) -> tuple[int, int]:
        uid, _, gid = self.user.partition(":")
        if not uid.isdigit() or (gid and not gid.isdigit()):
            raise CheckFailed(f"USER {self.user!r} is not numeric uid[:gid]")
        return int(uid), int(gid or uid)

    def port(self, var: str) -> int:
        """The port of a listen address in the image's Env (DEFT_LISTEN, DEFT_METRICS_LISTEN)."""
        if var not in self.env:
            raise CheckFailed(f"the image's Env has no {var}")
        port = int(self.env[var].rsplit(":", 1)[1])
        if f"{port}/tcp" not in self.exposed:
            raise CheckFailed(f"{var}={self.env[var]}: port {port} is not EXPOSEd ({self.exposed})")
        return port


def read_config(inspect: dict) -> ImageConfig:
    """The run configuration of an image from `buildah inspect --type image` (its Docker config: the OCI
    one has no Healthcheck)."""
    c = (inspect.get("Docker") or {}).get("config")
    if not c:
        raise CheckFailed("no Docker image config in the inspect output (an OCI-format image? build with "
                          "--format docker, which keeps HEALTHCHECK)")
    env = {}
    for kv in c.get("Env") or []:
        k, eq, v = kv.partition("=")
        if not eq or not k:
            raise CheckFailed(f"the image's Env entry {kv!r} is not NAME=value")
        env[k] = v
    hc = None
    h = c.get("Healthcheck")
    if h and h.get("Test") and h["Test"][0] != "NONE":
        kind, rest = h["Test"][0], h["Test"][1:]
        if kind == "CMD":
            test = rest
        elif kind == "CMD-SHELL":
            test = ["/bin/sh", "-c", rest[0]]
        else:
            raise CheckFailed(f"HEALTHCHECK test {h['Test']!r}: expected CMD or CMD-SHELL")
        if not test:
            raise CheckFailed("HEALTHCHECK CMD has no command")
        ns = 1e9  # Docker keeps the durations in nanoseconds; 0 = Docker's defaults
        hc = Healthcheck(test, (h.get("Interval") or 30e9) / ns, (h.get("Timeout") or 30e9) / ns,
                         (h.get("StartPeriod") or 0) / ns, int(h.get("Retries") or 3))
    argv = list(c.get("Entrypoint") or []) + list(c.get("Cmd") or [])
    if not argv:
        raise CheckFailed("the image has neither ENTRYPOINT nor CMD")
    return ImageConfig(list(c.get("Entrypoint") or []), list(c.get("Cmd") or []), c.get("User") or "",
                       env, c.get("WorkingDir") or "/", hc, c.get("StopSignal"),
                       sorted((c.get("ExposedPorts") or {}).keys()), dict(c.get("Labels") or {}))


def layers(inspect: dict) -> list[tuple[int, str]]:
    """(size in bytes, created_by) per layer: the history entries that made a layer, in the manifest's order."""
    hist = [h for h in (inspect.get("Docker") or {}).get("history") or [] if not h.get("empty_layer")]
    manifest = inspect.get("Manifest")
    manifest = json.loads(manifest) if isinstance(manifest, str) else manifest or {}
    sizes = [int(lay["size"]) for lay in manifest.get("layers") or []]
    if len(hist) != len(sizes):
        raise CheckFailed(f"{len(sizes)} layers but {len(hist)} history entries that made one")
    return [(s, h.get("created_by", "")) for s, h in zip(sizes, hist, strict=True)]


def inspect(ref: str) -> dict:
    r = subprocess.run(["buildah", "inspect", "--type", "image", ref], capture_output=True, text=True)
    if r.returncode != 0:
        raise CheckFailed(f"buildah inspect {ref}: {r.stderr.strip()}")
    return json.loads(r.stdout)


# ---------------------------------------------------------------------------------------------------
# The file tree
# ---------------------------------------------------------------------------------------------------

# Compilers, linkers and package tools by file name (x86_64-linux-gnu-gcc-12, pip3.11, ... included).
TOOL = re.compile(r"^(?:[\w.+]+-)*(?:cargo|rustc|rustup|rustdoc|gcc|g\+\+|cc|c\+\+|cpp|cc1|cc1plus|collect2|lto1"
                  r"|clang(?:\+\+)?|ld(?:\.bfd|\.gold|\.lld)?|as|pip\d*(?:\.\d+)?)(?:-\d+(?:\.\d+)*)?$")
FORBIDDEN_DIRS = ["src", "usr/local/cargo", "usr/local/rustup", "root/.cargo", "root/.rustup", "root/.cache",
                  "wheel", "ort", "usr/lib/gcc"]
CACHE_DIRS = {".cache", ".cargo", ".rustup"}  # pip's and cargo's caches and registries, anywhere
SOURCE_FILE = re.compile(r"(\.rs|\.crate|\.whl|^Cargo\.toml|^Cargo\.lock)$")


def forbidden(root: Path) -> list[str]:
    """What a runtime image must not hold, as paths under `root`."""
    found = [f"/{d} exists" for d in FORBIDDEN_DIRS if (root / d).exists() or (root / d).is_symlink()]
    for dirpath, dirnames, filenames in os.walk(root):
        rel = "/" + os.path.relpath(dirpath, root).lstrip(".")
        for d in dirnames:
            if d in CACHE_DIRS:
                found.append(f"{rel.rstrip('/')}/{d}: a cache folder")
        for f in filenames:
            p = Path(dirpath) / f
            where = f"{rel.rstrip('/')}/{f}"
            if SOURCE_FILE.search(f):
                found.append(f"{where}: a Rust source, crate or wheel")
            elif TOOL.match(f) and (p.is_symlink() or p.stat().st_mode & 0o111):
                found.append(f"{where}: a compiler or package tool")
    return sorted(set(found))


def expected_files(text: str, build_args: dict[str, str] | None = None) -> set[str]:
    """The files the runtime stage's COPY lines put in the image (absolute paths)."""
    st = runtime_tree.stages(text, build_args)[-1]
    out = set()
    for c in st.copies:
        for s in c.sources:
            if c.source_stage is None and (REPO / s).is_dir():
                raise CheckFailed(f"line {c.line}: COPY of the folder {s}: list its files")
            dest = c.dest
            out.add(dest + Path(s).name if dest.endswith("/") or len(c.sources) > 1 else dest)
    return out


def tree_problems(root: Path, cfg: ImageConfig, expected: set[str]) -> list[str]:
    """What is wrong with the image's files: `root` is a mounted container of it."""
    problems = []
    wd = cfg.workdir.rstrip("/")
    present = {"/" + str(p.relative_to(root)) for p in (root / wd.lstrip("/")).rglob("*")
               if p.is_file() or p.is_symlink()}
    if present != expected:
        problems += [f"{p}: in the image but no COPY line of the runtime stage puts it there"
                     for p in sorted(present - expected)]
        problems += [f"{p}: a COPY line puts it there but the image lacks it" for p in sorted(expected - present)]

    def readable(p: str, what: str, exe: bool = False) -> Path | None:
        f = root / p.lstrip("/")
        if not f.is_file():
            problems.append(f"{what} {p} is not a file in the image")
            return None
        mode = f.stat().st_mode
        if not mode & 0o004 or (exe and not mode & 0o001):
            problems.append(f"{what} {p} is not {'executable' if exe else 'readable'} by the image's user")
        return f

    if cfg.entrypoint:
        readable(cfg.entrypoint[0], "ENTRYPOINT", exe=True)
    readable(cfg.env.get("ORT_DYLIB_PATH", "(no ORT_DYLIB_PATH)"), "ORT_DYLIB_PATH")
    card = readable(cfg.env.get("DEFT_MODEL", "(no DEFT_MODEL)"), "the model card DEFT_MODEL")
    if card is not None:
        onnx = (json.loads(card.read_text()).get("onnx") or {}).get("file")
        if not onnx:
            problems.append(f"{cfg.env['DEFT_MODEL']} names no onnx.file")
        else:
            readable(str(Path(cfg.env["DEFT_MODEL"]).parent / onnx), "the card's ONNX file")
    uid = cfg.user.partition(":")[0]
    passwd = (root / "etc" / "passwd").read_text() if (root / "etc" / "passwd").exists() else ""
    if not any(line.split(":")[2:3] == [uid] for line in passwd.splitlines()):
        problems.append(f"USER {cfg.user}: no /etc/passwd entry for uid {uid}")
    return problems + forbidden(root)


# ---------------------------------------------------------------------------------------------------
# Serving: the image's process, started from its configuration
# ---------------------------------------------------------------------------------------------------


def _children() -> dict[int, list[int]]:
    kids: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            kids.setdefault(ppid, []).append(int(d.name))
    return kids


def find_process(parent: int, exe_in_image: str) -> int | None:
    """The descendant of `parent` (the `buildah run`) whose executable is the image's `exe_in_image`."""
    kids, todo = _children(), [parent]
    while todo:
        pid = todo.pop()
        try:
            exe, root = os.readlink(f"/proc/{pid}/exe"), os.readlink(f"/proc/{pid}/root")
        except OSError:
            exe = root = None
        if exe and root != "/" and exe == root.rstrip("/") + exe_in_image:
            return pid
        todo.extend(kids.get(pid, []))
    return None


def proc_environ(pid: int) -> dict[str, str]:
    raw = Path(f"/proc/{pid}/environ").read_bytes().decode()
    return dict(kv.split("=", 1) for kv in raw.split("\0") if kv)


def metric_value(text: str, name: str, **labels: str) -> float | None:
    """The sample of `name` with (at least) these labels in Prometheus text, or None."""
    for line in text.splitlines():
        m = re.match(rf"^{re.escape(name)}(?:\{{(.*)\}})? (\S+)$", line)
        if m:
            got = dict(re.findall(r'(\w+)="((?:[^"\\]|\\.)*)"', m.group(1) or ""))
            if all(got.get(k) == v for k, v in labels.items()):
                return float(m.group(2))
    return None


class Container:
    """A working container of the image; `run_argv` runs a command in it as `docker run`/`exec` would:
    the image's USER, WorkingDir and Env."""

    def __init__(self, ref: str, cfg: ImageConfig):
        self.cfg = cfg
        self.name = f"deft-check-{os.getpid()}"
        r = subprocess.run(["buildah", "from", "--pull=never", "--name", self.name, ref], capture_output=True,
                           text=True)
        if r.returncode != 0:
            raise CheckFailed(f"buildah from {ref}: {r.stderr.strip()}")
        self.root = Path(subprocess.run(["buildah", "mount", self.name], capture_output=True, text=True,
                                        check=True).stdout.strip())

    def run_argv(self, argv: list[str]) -> list[str]:
        out = ["buildah", "run", "--isolation", "chroot", "--workingdir", self.cfg.workdir]
        if self.cfg.user:
            out += ["--user", self.cfg.user]
        for k, v in self.cfg.env.items():
            out += ["--env", f"{k}={v}"]
        return out + [self.name, "--", *argv]

    def remove(self) -> None:
        subprocess.run(["buildah", "rm", self.name], capture_output=True)


def wait_healthy(ctr: Container, proc: subprocess.Popen, log_path: Path) -> float:
    hc = ctr.cfg.healthcheck
    need(hc is not None, "the image has no HEALTHCHECK")
    t0 = time.monotonic()
    # Docker's budget: the start period, then `retries` failing probes `interval` apart.
    deadline = t0 + hc.start_period + hc.interval * hc.retries
    argv = ctr.run_argv(hc.test)
    while True:
        if proc.poll() is not None:
            raise CheckFailed(f"the image's ENTRYPOINT + CMD {ctr.cfg.entrypoint + ctr.cfg.cmd} exited "
                              f"{proc.returncode} before its HEALTHCHECK passed:\n{log_tail(log_path)}")
        try:
            r = subprocess.run(argv, capture_output=True, text=True, timeout=hc.timeout + BUILDAH_RUN_OVERHEAD_S)
            if r.returncode == 0:
                return time.monotonic() - t0
            last = f"exit {r.returncode}: {(r.stdout + r.stderr).strip()[-300:]}"
        except subprocess.TimeoutExpired:
            last = f"no answer within {hc.timeout} s"
        if time.monotonic() > deadline:
            raise CheckFailed(f"HEALTHCHECK {hc.test} never passed within {deadline - t0:.0f} s ({last})\n"
                              f"{log_tail(log_path)}")
        time.sleep(0.5)


def log_tail(p: Path, n: int = 3000) -> str:
    return p.read_text(errors="replace")[-n:] if p.exists() else ""


def check_process(pid: int, ctr: Container, argv: list[str]) -> None:
    cfg = ctr.cfg
    status = Path(f"/proc/{pid}/status").read_text()
    uids = [int(x) for x in re.search(r"^Uid:\s+(.*)$", status, re.M)[1].split()]
    gids = [int(x) for x in re.search(r"^Gid:\s+(.*)$", status, re.M)[1].split()]
    uid, gid = cfg.uid_gid
    need(uid != 0, f"the image's USER {cfg.user!r} is root")
    need(set(uids) == {uid} and set(gids) == {gid}, f"the process runs as uids {uids} gids {gids}, the image's "
         f"USER is {cfg.user}")
    ok(f"process {pid} runs as uid {uid} gid {gid} (real, effective, saved, fs), not root")
    cmdline = [a for a in Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0") if a]
    need(cmdline == argv, f"the process's command line is {cmdline}, the image's ENTRYPOINT + CMD {argv}")
    env = proc_environ(pid)
    wrong = {k: (env.get(k), v) for k, v in cfg.env.items() if env.get(k) != v}
    need(not wrong, f"the process's environment differs from the image's Env: {wrong}")
    extra = set(env) - set(cfg.env)
    need(extra <= {"HOSTNAME", "HOME"}, f"the process has variables the image does not set: {sorted(extra)}")
    ok(f"its environment is the image's Env ({len(cfg.env)} variables) + {sorted(extra)} (as docker run adds)")
    cwd = os.readlink(f"/proc/{pid}/cwd")
    root = os.readlink(f"/proc/{pid}/root").rstrip("/")
    need(cwd == root + cfg.workdir.rstrip("/"), f"its cwd is {cwd}, not the WorkingDir {cfg.workdir}")
    ok(f"its cwd is the WorkingDir {cfg.workdir}")


def check_grpc_and_metrics(ctr: Container) -> None:
    from deft_client import PlannerClient, pb, problem  # noqa: PLC0415 (the installed client; serve only)

    cfg = ctr.cfg
    target = f"127.0.0.1:{cfg.port('DEFT_LISTEN')}"
    card_path = ctr.root / cfg.env["DEFT_MODEL"].lstrip("/")
    card = json.loads(card_path.read_text())
    onnx_sha = hashlib.sha256((card_path.parent / card["onnx"]["file"]).read_bytes()).hexdigest()
    with PlannerClient(target, timeout=60) as c:
        need(c.health() == "SERVING", "health is not SERVING")
        info = c.model_info()
        need(info.name == card["name"] and info.onnx_sha256 == onnx_sha,
             f"GetModelInfo: {info.name} {info.onnx_sha256}, the image's card {cfg.env['DEFT_MODEL']}: "
             f"{card['name']} {onnx_sha}")
        ok(f"{target}: SERVING; model {info.name}, ONNX sha256 {onnx_sha[:12]}… = the image's DEFT_MODEL")
        p = problem(START, GOAL, max_duration=10.0)
        r = c.plan(p, samples=4, seed=11, strategy="deft_first")
        need(r.status == pb.PLAN_STATUS_FOUND and r.report.passed, f"Plan: status {r.status}, {r.message}")
        need(r.samples_tried >= 1, "Plan: no DEFT sample was drawn (strategy deft_first)")
        end = list(r.trajectory.points[-1].positions)
        need(all(abs(a - b) < 1e-3 for a, b in zip(end, GOAL, strict=True)), f"Plan ends at {end}, not {GOAL}")
        ok(f"Plan: found by {r.planner} ({r.samples_tried} DEFT samples drawn, {r.valid_samples} valid), "
           f"{len(r.trajectory.points)} points, ends at the goal, report passed")
        v = c.validate(p, r.trajectory).report
        need(v.passed, f"Validate of the planned trajectory failed: {[ch.name for ch in v.checks if not ch.passed]}")
        other = problem(START, [g + 0.1 for g in GOAL], max_duration=10.0)
        bad = c.validate(other, r.trajectory).report
        failed = [ch.name for ch in bad.checks if not ch.passed]
        need(not bad.passed and failed[:1] == ["endpoints"], f"Validate against another goal: failed {failed}")
        ok("Validate: the plan passes; against another goal it fails `endpoints`")
    url = f"http://127.0.0.1:{cfg.port('DEFT_METRICS_LISTEN')}/metrics"
    with urllib.request.urlopen(url, timeout=10) as resp:
        ctype, text = resp.headers.get("Content-Type", ""), resp.read().decode()
    need(ctype.startswith("text/plain"), f"{url}: Content-Type {ctype!r}")
    families = set(re.findall(r"^# TYPE (deft_\w+) ", text, re.M))
    plans = metric_value(text, "deft_requests_total", method="Plan", code="OK")
    runs = metric_value(text, "deft_denoiser_run_seconds_count")
    need(plans is not None and plans >= 1, f"{url}: deft_requests_total{{method=Plan,code=OK}} is {plans}")
    need(runs is not None and runs >= 1, f"{url}: deft_denoiser_run_seconds_count is {runs}: ONNX never ran")
    ok(f"{url}: Prometheus text, {len(families)} deft_ families, Plan OK {plans:.0f}, denoiser runs {runs:.0f}")


def serve(ref: str) -> None:
    """Start the image's process from its config and check it (raises CheckFailed)."""
    cfg = read_config(inspect(ref))
    argv = cfg.entrypoint + cfg.cmd
    ctr = Container(ref, cfg)
    fd, log_name = tempfile.mkstemp(prefix="deft-image-serve.", suffix=".log")
    log_path = Path(log_name)
    proc = None
    pid = None
    try:
        with os.fdopen(fd, "w") as logf:
            proc = subprocess.Popen(ctr.run_argv(argv), stdin=subprocess.DEVNULL, stdout=logf,
                                    stderr=subprocess.STDOUT)
        print(f"  ..  started {argv} as {cfg.user} in {cfg.workdir} ({ctr.name})", flush=True)
        took = wait_healthy(ctr, proc, log_path)
        ok(f"HEALTHCHECK {cfg.healthcheck.test} passed {took:.1f} s after the start")
        pid = find_process(proc.pid, argv[0])
        need(pid is not None, f"no process of {argv[0]} under the buildah run")
        check_process(pid, ctr, argv)
        check_grpc_and_metrics(ctr)
        sig = signal.Signals[cfg.stopsignal or "SIGTERM"]  # Docker's default stop signal: SIGTERM
        need("DEFT_DRAIN_SECONDS" in cfg.env, "the image's Env has no DEFT_DRAIN_SECONDS")
        limit = float(cfg.env["DEFT_DRAIN_SECONDS"]) + STOP_MARGIN_S
        t0 = time.monotonic()
        os.kill(pid, sig)
        try:
            rc = proc.wait(limit)
        except subprocess.TimeoutExpired:
            raise CheckFailed(f"{sig.name}: still running after {limit:.0f} s (drain + margin)") from None
        took = time.monotonic() - t0
        need(rc == 0, f"{sig.name}: exit {rc}, not 0\n{log_tail(log_path)}")
        need("draining" in log_path.read_text(), f"{sig.name}: exit 0 but no `draining` in the log")
        ok(f"{sig.name}: drained and exited 0 in {took:.2f} s (limit DEFT_DRAIN_SECONDS + {STOP_MARGIN_S:.0f} = "
           f"{limit:.0f} s)")
    finally:
        if proc is not None and proc.poll() is None:
            if pid is not None:
                os.kill(pid, signal.SIGKILL)
            proc.kill()
            proc.wait()
        ctr.remove()
        log_path.unlink(missing_ok=True)


def serve_command(ref: str) -> list[str]:
    """This script's `serve` in a network namespace of its own when this machine allows one (root): the
    image's default ports (0.0.0.0:50051, :9090) then clash with nothing else here."""
    me = [sys.executable, str(Path(__file__).resolve()), "serve", ref]
    if (shutil.which("unshare") and shutil.which("ip")
            and subprocess.run(["unshare", "--net", "true"], capture_output=True).returncode == 0):
        return ["unshare", "--net", "--", *me, "--lo-up"]
    print("  !!  no network namespace (unshare --net or ip missing or refused): serving on this machine's "
          "network, on the image's ports", flush=True)
    return me


# ---------------------------------------------------------------------------------------------------
# The whole check
# ---------------------------------------------------------------------------------------------------


def with_missing_copy(text: str, missing: str) -> str:
    """The Dockerfile with a COPY of `missing` before the runtime stage's last COPY line."""
    last = runtime_tree.stages(text)[-1].copies[-1].line
    lines = text.splitlines(keepends=True)
    return "".join(lines[: last - 1] + [f"COPY {missing} /opt/deft/models/\n"] + lines[last - 1:])


def check_all(bases: str, cache: Path) -> dict[str, float]:
    t: dict[str, float] = {}
    print("== build (prebuilt: this commit's target/release/deft and .venv's onnxruntime)", flush=True)
    bld = image.build("prebuilt", "buildah", bases, cache=cache)
    t.update(bld.timings)
    t0 = time.monotonic()
    print("== static: COPY sources in the build context", flush=True)
    for df in (REPO / "Dockerfile", REPO / "Dockerfile.cuda"):
        for args in ({}, {"MODEL_SRC": "tests/fixtures", "MODEL_NAME": "tiny-denoiser"}):
            problems = image.copy_source_problems(df.read_text(), REPO, args, df.name)
            need(not problems, "\n".join(problems))
        n = sum(len(c.sources) for st in runtime_tree.stages(df.read_text()) for c in st.copies)
        ok(f"{df.name}: every stage's {n} COPY sources exist and pass .dockerignore (shipped and tiny model)")
    derived = bld.dockerfile.read_text()
    need(image.split_stages(derived)[1][-1].text == image.split_stages((REPO / "Dockerfile").read_text())[1][-1].text,
         f"{bld.dockerfile}: the runtime stage is not the Dockerfile's")
    ok(f"{bld.dockerfile.relative_to(REPO)}: the runtime stage is the Dockerfile's, byte for byte")

    print(f"== tree: {bld.tag}", flush=True)
    insp = inspect(bld.tag)
    cfg = read_config(insp)
    if bld.bases == "standin":
        need("deft.standin" in cfg.labels, "built on stand-ins but the image has no deft.standin label")
        ok(f"labelled as built on a stand-in base: {cfg.labels['deft.standin'][:60]}…")
    ctr = Container(bld.tag, cfg)
    try:
        expected = expected_files(derived)
        problems = tree_problems(ctr.root, cfg, expected)
        need(not problems, "the image's files:\n  " + "\n  ".join(problems))
        ok(f"{cfg.workdir} holds exactly the runtime stage's {len(expected)} files; ENTRYPOINT, ORT_DYLIB_PATH, "
           f"DEFT_MODEL + ONNX present; uid {cfg.user.partition(':')[0]} in /etc/passwd")
        ok("no compiler, cargo/rustup/pip, cache folder, wheel, Rust source or /src anywhere in the image")
    finally:
        ctr.remove()
    t["tree"] = time.monotonic() - t0

    print("== serve: the image's ENTRYPOINT + CMD from its config", flush=True)
    t0 = time.monotonic()
    r = subprocess.run(serve_command(bld.tag))
    need(r.returncode == 0, "the serve check failed (above)")
    t["serve"] = time.monotonic() - t0

    print("== layers", flush=True)
    lays = layers(insp)
    base = cfg_base(insp)
    need(base is not None, "the image's history names no base image")
    base_lays = layers(inspect(base))
    own = runtime_layer_lines(derived)
    need(len(lays) == len(base_lays) + len(own), f"{len(lays)} layers: expected the base's {len(base_lays)} + one "
         f"per RUN/COPY line of the runtime stage ({len(own)})")
    need(manifest_digests(insp)[: len(base_lays)] == manifest_digests(inspect(base)),
         f"the image's first {len(base_lays)} layers are not its base's ({base})")
    total = sum(s for s, _ in lays)
    for (s, _), line in zip(lays, [f"{base} ({by})" for _, by in base_lays] + own, strict=True):
        print(f"  {human(s):>9}  {line[:110]}")
    print(f"  {human(total):>9}  total, {len(lays)} layers")
    ok(f"{len(base_lays)} base layer(s) ({base}), then one per RUN/COPY line of the runtime stage")

    print("== broken: a COPY of a missing file, a wrong ENTRYPOINT", flush=True)
    t0 = time.monotonic()
    missing = "models/does-not-exist.json"
    broken = image.WORK / "Dockerfile.broken-copy"
    broken.write_text(with_missing_copy(derived, missing))
    problems = image.copy_source_problems(broken.read_text(), bld.context, name=broken.name)
    need(any(missing in p for p in problems), f"the static check missed the COPY of {missing}: {problems}")
    try:
        image.build("prebuilt", "buildah", bld.bases, tag=f"{image.STANDIN_PREFIX}/deft:broken-copy", cache=cache,
                    dockerfile=broken, context=bld.context, quiet=True)
        raise CheckFailed(f"{broken.name} (COPY {missing}) built: a missing file does not fail the build")
    except image.ImageError as e:
        need("does-not-exist.json" in str(e), f"the build failed, but its output does not name {missing}:\n{e}")
    ok(f"COPY {missing}: the static check names it and the build fails naming it")
    bad_tag = f"{image.STANDIN_PREFIX}/deft:broken-entrypoint"
    wrong = [cfg.entrypoint[0] + "-missing"]
    bad = subprocess.run(["buildah", "from", "--pull=never", bld.tag], capture_output=True, text=True, check=True)
    name = bad.stdout.strip()
    try:
        subprocess.run(["buildah", "config", "--entrypoint", json.dumps(wrong), name], check=True,
                       capture_output=True)
        subprocess.run(["buildah", "commit", "--quiet", "--format", "docker", name, bad_tag], check=True,
                       capture_output=True)
    finally:
        subprocess.run(["buildah", "rm", name], capture_output=True)
    try:
        r = subprocess.run(serve_command(bad_tag), capture_output=True, text=True, timeout=120)
        out = r.stdout + r.stderr
        need(r.returncode != 0, f"the serve check passed an image whose ENTRYPOINT is {wrong}:\n{out[-2000:]}")
        need("ENTRYPOINT" in out and wrong[0] in out,
             f"the serve check failed but not on the ENTRYPOINT:\n{out[-2000:]}")
        reason = next((ln for ln in out.splitlines() if "ENTRYPOINT" in ln), "").strip()
        ok(f"ENTRYPOINT {wrong}: the serve check fails ({reason[:110]})")
    finally:
        subprocess.run(["buildah", "rmi", bad_tag], capture_output=True)
    t["broken"] = time.monotonic() - t0
    return t


def human(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 1e6 else f"{n / 1e3:.1f} kB"


def runtime_layer_lines(text: str) -> list[str]:
    """The runtime stage's RUN and COPY lines (each makes one layer), as written."""
    lines = text.splitlines()
    _, stages = image.split_stages(text)
    first = len(lines) - len(stages[-1].text.splitlines())  # the runtime stage's first line, 0-based
    out = []
    for ins in runtime_tree.parse_dockerfile(text):
        if ins.line - 1 >= first and ins.cmd in ("RUN", "COPY", "ADD"):
            out.append(re.sub(r"\s+", " ", " ".join([ins.cmd, *ins.flags, ins.raw])))
    return out


def manifest_digests(insp: dict) -> list[str]:
    manifest = insp.get("Manifest")
    manifest = json.loads(manifest) if isinstance(manifest, str) else manifest or {}
    return [lay["digest"] for lay in manifest.get("layers") or []]


def cfg_base(insp: dict) -> str | None:
    """The image this one was built FROM (buildah records it in the last history entry's comment)."""
    hist = (insp.get("Docker") or {}).get("history") or []
    for h in reversed(hist):
        m = re.match(r"^FROM (\S+)$", h.get("comment", "") or "")
        if m and not re.fullmatch(r"[0-9a-f]{12,64}", m.group(1)):
            return m.group(1)
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bases", choices=["auto", "registry", "standin"], default="auto")
    ap.add_argument("--cache", type=Path, default=image.DEFAULT_CACHE)
    sub = ap.add_subparsers(dest="what")
    s = sub.add_parser("serve", help="start the image's process from its config and check it")
    s.add_argument("image")
    s.add_argument("--lo-up", action="store_true", help="bring up loopback first (a fresh network namespace)")
    o = ap.parse_args(argv)
    try:
        if o.what == "serve":
            if o.lo_up:
                subprocess.run(["ip", "link", "set", "lo", "up"], check=True)
            serve(o.image)
            return 0
        t0 = time.monotonic()
        t = check_all(o.bases, o.cache)
        t["total"] = time.monotonic() - t0
        print("== test-image passed: " + ", ".join(f"{k} {v:.1f} s" for k, v in t.items()), flush=True)
        return 0
    except (CheckFailed, image.ImageError, runtime_tree.TreeError) as e:
        print(f"test-image: FAILED: {e}", file=sys.stderr, flush=True)
        return 1


if __name__ == "__main__":
    sys.exit(main())
