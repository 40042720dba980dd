#!/usr/bin/env python3
"""Assemble the container image's file tree into a folder and run the service from it, without Docker.

The runtime stage (the last stage) of the Dockerfile is the one list of what the image holds. This script
interprets that stage's COPY, ENV, USER, WORKDIR, EXPOSE, HEALTHCHECK, ENTRYPOINT and CMD lines against
local sources instead of the other build stages:

  COPY <context path>           the file in this repository
  COPY --from=build /src/...    the same path under the repository (the build stage's WORKDIR is /src);
                                /src/target/... is the local cargo target directory (CARGO_TARGET_DIR)
  COPY --from=ort /ort/...      the same path under the site-packages folder of the local onnxruntime
                                wheel (the ort stage unpacks the same wheel, same version, into /ort)

Every COPY destination lies under one root (/opt/deft, the WORKDIR), which becomes the tree's folder;
the image's environment is kept as is, with that root rewritten to the folder. `run` starts the
ENTRYPOINT + CMD with exactly that environment (like `env -i`), in the WORKDIR, as the image's USER when
started as root (setpriv), so that nothing outside the tree and the base system is used.

  scripts/runtime_tree.py build target/runtime-tree --model tests/fixtures/tiny-denoiser.json
  scripts/runtime_tree.py run target/runtime-tree -e DEFT_LISTEN=127.0.0.1:50051
  scripts/runtime_tree.py run target/runtime-tree -- healthcheck      # the image's HEALTHCHECK
  scripts/runtime_tree.py spec                                        # the parsed runtime stage, JSON

Standard library only. `build` writes <tree>/.image.json (the stage as interpreted), which `run` reads.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SPEC_FILE = ".image.json"


# ---------------------------------------------------------------------------------------------------
# Dockerfile parsing (the subset the project's Dockerfiles use; cross-checked against BuildKit's own
# parser by deploy/tests/test_runtime_tree.py)
# ---------------------------------------------------------------------------------------------------


@dataclass
class Instruction:
    cmd: str  # upper case: FROM, COPY, ...
    flags: list[str]  # leading --name=value tokens
    args: list[str]  # the arguments (JSON form decoded, shell form split on whitespace)
    json_form: bool
    raw: str  # the instruction text after the command word, continuation lines joined
    line: int  # first line, 1-based


def parse_dockerfile(text: str) -> list[Instruction]:
    """Split a Dockerfile into instructions: comments dropped, `\\` continuations joined."""
    out: list[Instruction] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        start = i + 1
        i += 1
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        parts = [line]
        while parts[-1].rstrip().endswith("\\"):
            parts[-1] = parts[-1].rstrip()[:-1]
            while i < len(lines) and (not lines[i].strip() or lines[i].lstrip().startswith("#")):
                i += 1  # comments and blank lines inside a continuation are skipped
            if i >= len(lines):
                break
            parts.append(lines[i])
            i += 1
        joined = " ".join(p.strip() for p in parts)
        word, _, rest = joined.partition(" ")
        rest = rest.strip()
        flags: list[str] = []
        cmd = word.upper()
        if cmd in ("COPY", "ADD", "RUN", "FROM", "HEALTHCHECK"):
            while rest.startswith("--"):
                tok, _, rest = rest.partition(" ")
                flags.append(tok)
                rest = rest.strip()
        json_form = False
        args: list[str]
        body = rest
        if cmd == "HEALTHCHECK" and body.upper().startswith("CMD "):
            body = body[4:].strip()
            prefix = ["CMD"]
        else:
            prefix = []
        if body.startswith("["):
            try:
                decoded = json.loads(body)
            except json.JSONDecodeError:
                decoded = None
            if isinstance(decoded, list) and all(isinstance(a, str) for a in decoded):
                json_form = True
                args = prefix + decoded
            else:
                args = prefix + body.split()
        else:
            args = prefix + body.split()
        out.append(Instruction(cmd, flags, args, json_form, rest, start))
    return out


_VAR = re.compile(r"\$(?:\{(\w+)(?::([-+])([^}]*))?\}|(\w+))")


def substitute(s: str, vars: dict[str, str]) -> str:
    """Docker's variable substitution: $VAR, ${VAR}, ${VAR:-default}, ${VAR:+alternative}."""

    def rep(m: re.Match) -> str:
        name = m.group(1) or m.group(4)
        val = vars.get(name, "")
        if m.group(2) == "-":
            return val if val else m.group(3)
        if m.group(2) == "+":
            return m.group(3) if val else ""
        return val

    return _VAR.sub(rep, s)


def parse_env(raw: str, vars: dict[str, str] | None) -> list[tuple[str, str]]:
    """`ENV a=1 b="two words"` or the legacy `ENV a 1`; variables substituted unless `vars` is None."""
    sub = (lambda v: v) if vars is None else (lambda v: substitute(v, vars))
    toks = shlex.split(raw, posix=True)
    if toks and "=" not in toks[0]:
        return [(toks[0], sub(raw.split(None, 1)[1]))]
    pairs = []
    for t in toks:
        k, eq, v = t.partition("=")
        if not eq:
            raise ValueError(f"ENV token {t!r} is not NAME=value")
        pairs.append((k, sub(v)))
    return pairs


@dataclass
class Copy:
    source_stage: str | None  # None: the build context
    sources: list[str]
    dest: str
    line: int


@dataclass
class Stage:
    base: str
    name: str | None
    args: dict[str, str] = field(default_factory=dict)
    env: list[tuple[str, str]] = field(default_factory=list)
    copies: list[Copy] = field(default_factory=list)
    runs: list[str] = field(default_factory=list)
    workdir: str = "/"
    user: str | None = None
    expose: list[str] = field(default_factory=list)
    healthcheck: dict | None = None
    entrypoint: list[str] = field(default_factory=list)
    cmd: list[str] = field(default_factory=list)
    stopsignal: str | None = None


def stages(text: str, build_args: dict[str, str] | None = None) -> list[Stage]:
    """Interpret a Dockerfile into its stages (ARG scoping and substitution as `docker build` does)."""
    build_args = dict(build_args or {})
    global_args: dict[str, str] = {}
    out: list[Stage] = []
    for ins in parse_dockerfile(text):
        st = out[-1] if out else None
        if ins.cmd == "ARG":
            for a in ins.args:
                name, eq, default = a.partition("=")
                scope = st.args if st else global_args
                if name in build_args:
                    scope[name] = build_args[name]
                elif eq:
                    scope[name] = substitute(default, {**global_args, **(st.args if st else {})})
                elif st is not None and name in global_args:
                    scope[name] = global_args[name]
            continue
        if ins.cmd == "FROM":
            args = [substitute(a, global_args) for a in ins.args]
            name = args[2] if len(args) >= 3 and args[1].upper() == "AS" else None
            out.append(Stage(base=args[0], name=name))
            continue
        if st is None:
            raise ValueError(f"line {ins.line}: {ins.cmd} before FROM")
        vars = {**st.args, **dict(st.env)}
        if ins.cmd == "ENV":
            st.env.extend(parse_env(ins.raw, vars))
        elif ins.cmd in ("COPY", "ADD"):
            if ins.cmd == "ADD":
                raise ValueError(f"line {ins.line}: use COPY, not ADD")
            src_stage = None
            for f in ins.flags:
                if f.startswith("--from="):
                    src_stage = f.split("=", 1)[1]
                elif not f.startswith(("--chmod=", "--chown=", "--link")):
                    raise ValueError(f"line {ins.line}: unsupported COPY flag {f}")
            parts = [substitute(a, vars) for a in ins.args]
            st.copies.append(Copy(src_stage, parts[:-1], parts[-1], ins.line))
        elif ins.cmd == "RUN":
            st.runs.append(ins.raw)
        elif ins.cmd == "WORKDIR":
            st.workdir = substitute(ins.args[0], vars)
        elif ins.cmd == "USER":
            st.user = substitute(ins.args[0], vars)
        elif ins.cmd == "EXPOSE":
            st.expose.extend(substitute(a, vars) for a in ins.args)
        elif ins.cmd == "HEALTHCHECK":
            opts = dict(f[2:].split("=", 1) for f in ins.flags)
            st.healthcheck = {"options": opts, "test": ins.args[1:] if ins.args[:1] == ["CMD"] else ins.args}
        elif ins.cmd == "ENTRYPOINT":
            st.entrypoint = ins.args if ins.json_form else ["/bin/sh", "-c", ins.raw]
        elif ins.cmd == "CMD":
            st.cmd = ins.args if ins.json_form else ["/bin/sh", "-c", ins.raw]
        elif ins.cmd == "STOPSIGNAL":
            st.stopsignal = ins.args[0]
        elif ins.cmd in ("LABEL", "SHELL", "ONBUILD", "VOLUME", "MAINTAINER"):
            pass
        else:
            raise ValueError(f"line {ins.line}: unknown instruction {ins.cmd}")
    return out


# ---------------------------------------------------------------------------------------------------
# The tree
# ---------------------------------------------------------------------------------------------------


class TreeError(Exception):
    pass


def image_root(st: Stage) -> str:
    """The one folder every COPY destination is under (the WORKDIR)."""
    root = st.workdir.rstrip("/")
    if not root or root == "/":
        raise TreeError("the runtime stage needs a WORKDIR below / that holds every file")
    for c in st.copies:
        if not (c.dest + "/").startswith(root + "/"):
            raise TreeError(f"line {c.line}: COPY destination {c.dest} is outside {root}")
    return root


def local_ort_site(explicit: str | None) -> Path:
    """The site-packages folder that holds the local onnxruntime wheel's files."""
    if explicit:
        return Path(explicit)
    lib = os.environ.get("ORT_DYLIB_PATH")
    if lib and Path(lib).exists():
        return Path(lib).resolve().parent.parent.parent  # <site>/onnxruntime/capi/libonnxruntime.so.X
    try:
        import onnxruntime  # noqa: PLC0415

        return Path(onnxruntime.__file__).resolve().parent.parent
    except ImportError:
        pass
    for cand in sorted(REPO.glob(".venv/lib/python3*/site-packages")):
        if (cand / "onnxruntime").is_dir():
            return cand
    raise TreeError(
        "no local onnxruntime wheel: install it (pip install onnxruntime==<ORT_VERSION>, as `make venv` "
        "does into .venv) or pass --ort-site <site-packages>"
    )


def resolve_source(c: Copy, src: str, stage_by_name: dict[str, Stage], opts) -> Path:
    if c.source_stage is None:
        p = Path(src)
        return p if p.is_absolute() else REPO / p
    stage = stage_by_name.get(c.source_stage)
    if c.source_stage == "build":
        wd = stage.workdir.rstrip("/") if stage else "/src"
        if not src.startswith(wd + "/"):
            raise TreeError(f"line {c.line}: {src} is not under the build stage's WORKDIR {wd}")
        rel = src[len(wd) + 1 :]
        if rel.startswith("target/"):
            target = Path(opts.target_dir or os.environ.get("CARGO_TARGET_DIR") or REPO / "target")
            if not target.is_absolute():
                target = REPO / target
            return target / rel[len("target/") :]
        return REPO / rel
    if c.source_stage == "ort":
        if not src.startswith("/ort/"):
            raise TreeError(f"line {c.line}: {src} is not under /ort/ (the unpacked wheel)")
        return local_ort_site(opts.ort_site) / src[len("/ort/") :]
    raise TreeError(f"line {c.line}: no local equivalent for COPY --from={c.source_stage}")


def _copy(src: Path, dst: Path, files: list[dict], rel_root: Path) -> None:
    if src.is_dir():
        for child in sorted(src.iterdir()):
            _copy(child, dst / child.name, files, rel_root)
        return
    dst.parent.mkdir(parents=True, exist_ok=True)
    for d in [dst.parent, *dst.parent.parents]:
        if d == rel_root.parent:
            break
        d.chmod(0o755)
    shutil.copyfile(src, dst)
    shutil.copymode(src, dst)
    files.append({"path": str(dst.relative_to(rel_root)), "source": str(src)})


def rewrite(value: str, root: str, tree: Path) -> str:
    """Replace the image root in a value (paths, PATH lists) by the tree's folder."""
    return re.sub(re.escape(root) + r"(?=/|:|$)", str(tree), value)


def build(opts) -> dict:
    dockerfile = Path(opts.dockerfile)
    build_args = dict(a.split("=", 1) for a in opts.build_arg)
    if opts.model:
        card = Path(opts.model)
        card_abs = card if card.is_absolute() else (Path.cwd() / card)
        try:
            src = str(card_abs.resolve().parent.relative_to(REPO))
        except ValueError:
            src = str(card_abs.resolve().parent)
        build_args.setdefault("MODEL_SRC", src)
        build_args.setdefault("MODEL_NAME", card.stem)
    all_stages = stages(dockerfile.read_text(), build_args)
    st = all_stages[-1]
    root = image_root(st)
    tree = Path(opts.tree).resolve()
    if tree.exists():
        if not (tree / SPEC_FILE).exists() and any(tree.iterdir()):
            raise TreeError(f"{tree} exists and is not a runtime tree: refusing to overwrite it")
        shutil.rmtree(tree)
    tree.mkdir(parents=True)
    tree.chmod(0o755)
    by_name = {s.name: s for s in all_stages if s.name}
    files: list[dict] = []
    for c in st.copies:
        for s in c.sources:
            src = resolve_source(c, s, by_name, opts)
            if not src.exists():
                hint = ""
                if c.source_stage == "build":
                    hint = " (build it first: cargo build --release --locked)"
                elif c.source_stage == "ort":
                    hint = " (the local onnxruntime wheel is not the version the Dockerfile names)"
                raise TreeError(f"line {c.line}: {s} -> {src} does not exist{hint}")
            dest = c.dest
            if dest.endswith("/") or len(c.sources) > 1 or src.is_dir():
                dest = dest.rstrip("/") + "/" + (src.name if not src.is_dir() else "")
            _copy(src, tree / dest[len(root) + 1 :].rstrip("/"), files, tree)
    # A model card names its ONNX file: it must be in the tree beside it.
    env = {k: v for k, v in st.env}
    card_path = env.get("DEFT_MODEL")
    if card_path:
        local_card = Path(rewrite(card_path, root, tree))
        if not local_card.exists():
            raise TreeError(f"DEFT_MODEL={card_path}: the card is not in the tree")
        onnx = json.loads(local_card.read_text()).get("onnx", {}).get("file")
        if not onnx or not (local_card.parent / onnx).exists():
            raise TreeError(f"{card_path} names onnx.file={onnx!r}, which is not beside it in the tree")
    spec = {
        "dockerfile": str(dockerfile.resolve()),
        "base": st.base,
        "build_args": build_args,
        "root": root,
        "tree": str(tree),
        "env": dict(st.env),
        "user": st.user,
        "workdir": st.workdir,
        "expose": st.expose,
        "healthcheck": st.healthcheck,
        "entrypoint": st.entrypoint,
        "cmd": st.cmd,
        "stopsignal": st.stopsignal,
        "files": files,
    }
    (tree / SPEC_FILE).write_text(json.dumps(spec, indent=1) + "\n")
    return spec


def load_spec(tree: str | Path) -> dict:
    p = Path(tree) / SPEC_FILE
    if not p.exists():
        raise TreeError(f"{tree} is not a runtime tree (no {SPEC_FILE}): run `build` first")
    return json.loads(p.read_text())


def tree_env(spec: dict, overrides: dict[str, str] | None = None) -> dict[str, str]:
    """The image's environment with its root rewritten to the tree, plus `docker run -e` overrides."""
    tree = Path(spec["tree"])
    env = {k: rewrite(v, spec["root"], tree) for k, v in spec["env"].items()}
    env.setdefault("PATH", "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin")
    env["HOME"] = "/nonexistent" if spec.get("user") else "/root"
    env["HOSTNAME"] = "runtime-tree"
    env.update(overrides or {})
    return env


def command(spec: dict, args: list[str] | None = None, overrides=None, as_user: bool | None = None):
    """argv, env and cwd to start the image's process (or `args` instead of CMD) from the tree."""
    tree = Path(spec["tree"])
    argv = [rewrite(a, spec["root"], tree) for a in spec["entrypoint"]]
    argv += args if args else [rewrite(a, spec["root"], tree) for a in spec["cmd"]]
    env = tree_env(spec, overrides)
    cwd = rewrite(spec["workdir"], spec["root"], tree)
    if as_user is None:
        as_user = os.geteuid() == 0
    if as_user and spec.get("user") and os.geteuid() == 0:
        uid, _, gid = spec["user"].partition(":")
        if not (uid.isdigit() and (not gid or gid.isdigit())):
            raise TreeError(f"USER {spec['user']}: use numeric uid:gid (Kubernetes runAsNonRoot needs it)")
        for d in [tree, *tree.parents]:
            if not d.stat().st_mode & 0o001:
                raise TreeError(
                    f"{d} is not searchable by others, so the image's user ({spec['user']}) cannot reach "
                    f"the tree: build it under a folder with o+x, or run with --no-user"
                )
        setpriv = shutil.which("setpriv") or "/usr/bin/setpriv"
        argv = [setpriv, f"--reuid={uid}", f"--regid={gid or uid}", "--clear-groups", "--", *argv]
    return argv, env, cwd


def healthcheck_command(spec: dict, overrides=None, as_user=None):
    hc = spec.get("healthcheck") or {}
    test = hc.get("test") or []
    if not test:
        raise TreeError("the runtime stage has no HEALTHCHECK CMD")
    tree = Path(spec["tree"])
    argv = [rewrite(a, spec["root"], tree) for a in test]
    spec2 = dict(spec, entrypoint=[], cmd=argv)
    return command(spec2, None, overrides, as_user)


class Server:
    """`deft serve` started from a tree with the image's environment, on loopback ephemeral ports
    (for tests): `with Server(tree, extra_args=[...]) as s: s.grpc_addr, s.metrics_addr`."""

    LISTENING = re.compile(r"deft serve: listening grpc=(\S+) metrics=(\S+)")

    def __init__(self, tree: str | Path, *, env: dict[str, str] | None = None, args: list[str] | None = None,
                 start_timeout: float = 60.0, as_user: bool | None = None):
        self.spec = load_spec(tree)
        overrides = {"DEFT_LISTEN": "127.0.0.1:0", "DEFT_METRICS_LISTEN": "127.0.0.1:0", **(env or {})}
        cmd = None
        if args is not None:
            cmd = [rewrite(a, self.spec["root"], Path(self.spec["tree"])) for a in self.spec["cmd"]] + args
        self.argv, self.env, self.cwd = command(self.spec, cmd, overrides, as_user)
        self.start_timeout = start_timeout
        self.proc: subprocess.Popen | None = None
        self.grpc_addr = self.metrics_addr = None
        self.stderr_path = None

    def start(self) -> Server:
        import tempfile  # noqa: PLC0415

        fd, self.stderr_path = tempfile.mkstemp(prefix="deft-serve.", suffix=".log")
        self._stderr = os.fdopen(fd, "w+")
        self.proc = subprocess.Popen(self.argv, env=self.env, cwd=self.cwd, stdin=subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=self._stderr, text=True)
        line = self.proc.stdout.readline()  # the one stable stdout line, once both listeners are bound
        m = self.LISTENING.search(line or "")
        if not m:
            self.proc.kill()
            self.proc.wait()
            raise TreeError(f"deft serve did not start (exit {self.proc.returncode}): {line!r}\n{self.log()}")
        self.grpc_addr, self.metrics_addr = m.group(1), m.group(2)
        return self

    def log(self) -> str:
        if not self.stderr_path:
            return ""
        return Path(self.stderr_path).read_text(errors="replace")

    def healthcheck(self, timeout: float = 10.0) -> subprocess.CompletedProcess:
        """The image's HEALTHCHECK command, from the tree, against this server."""
        argv, env, cwd = healthcheck_command(self.spec, {"DEFT_ADDR": self.grpc_addr})
        return subprocess.run(argv, env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout)

    def wait_healthy(self, timeout: float | None = None) -> None:
        end = time.monotonic() + (timeout or self.start_timeout)
        while True:
            r = self.healthcheck()
            if r.returncode == 0:
                return
            if self.proc.poll() is not None or time.monotonic() > end:
                raise TreeError(f"never healthy: {r.stdout.strip()} (exit {self.proc.poll()})\n{self.log()}")
            time.sleep(0.1)

    def metrics(self) -> str:
        import urllib.request  # noqa: PLC0415

        with urllib.request.urlopen(f"http://{self.metrics_addr}/metrics", timeout=5) as r:
            return r.read().decode()

    def stop(self, timeout: float = 30.0) -> int:
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc.stdout.close()
        self._stderr.close()
        return self.proc.returncode

    def __enter__(self) -> Server:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
        if self.stderr_path:
            os.unlink(self.stderr_path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="what", required=True)
    b = sub.add_parser("build", help="assemble the tree")
    b.add_argument("tree")
    b.add_argument("--dockerfile", default=str(REPO / "Dockerfile"))
    b.add_argument("--build-arg", action="append", default=[], metavar="NAME=VALUE")
    b.add_argument("--model", help="model card (sets MODEL_SRC and MODEL_NAME)")
    b.add_argument("--target-dir", help="cargo target directory (default: CARGO_TARGET_DIR or target)")
    b.add_argument("--ort-site", help="site-packages folder holding the onnxruntime wheel's files")
    r = sub.add_parser("run", help="start the image's process from the tree (exec)")
    r.add_argument("tree")
    r.add_argument("-e", "--env", action="append", default=[], metavar="NAME=VALUE")
    r.add_argument("--healthcheck", action="store_true", help="run the HEALTHCHECK command instead")
    r.add_argument("--no-user", action="store_true", help="do not switch to the image's USER")
    r.add_argument("args", nargs="*", help="instead of CMD (after --)")
    e = sub.add_parser("env", help="print the environment the process gets")
    e.add_argument("tree")
    s = sub.add_parser("spec", help="print the parsed runtime stage as JSON")
    s.add_argument("--dockerfile", default=str(REPO / "Dockerfile"))
    s.add_argument("--build-arg", action="append", default=[], metavar="NAME=VALUE")
    o = ap.parse_args(argv)
    try:
        if o.what == "build":
            spec = build(o)
            print(f"runtime tree {spec['tree']}: {len(spec['files'])} files from {spec['dockerfile']}")
            for f in spec["files"]:
                print(f"  {f['path']}  <- {f['source']}")
            return 0
        if o.what == "spec":
            st = stages(Path(o.dockerfile).read_text(), dict(a.split("=", 1) for a in o.build_arg))[-1]
            print(json.dumps(st.__dict__, default=lambda x: x.__dict__, indent=1))
            return 0
        spec = load_spec(o.tree)
        if o.what == "env":
            for k, v in sorted(tree_env(spec).items()):
                print(f"{k}={v}")
            return 0
        overrides = dict(a.split("=", 1) for a in o.env)
        as_user = False if o.no_user else None
        if o.healthcheck:
            cmd, env, cwd = healthcheck_command(spec, overrides, as_user)
        else:
            cmd, env, cwd = command(spec, o.args or None, overrides, as_user)
        os.chdir(cwd)
        os.execve(cmd[0], cmd, env)
    except (TreeError, ValueError, OSError) as e:
        print(f"runtime-tree: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
