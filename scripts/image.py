#!/usr/bin/env python3
"""Build the container image (Dockerfile) for real: with a container engine where one works, else with
buildah on local stand-in base images.

  scripts/image.py build                     # full build from source (the Dockerfile as it is)
  scripts/image.py build --from prebuilt     # CI: this commit's host release build, not compiled again
  scripts/image.py derive                    # print the prebuilt Dockerfile
  scripts/image.py standins                  # make (or reuse) the stand-in base images
  scripts/image.py clean                     # remove this script's images, containers and cache

Engine (--engine auto): `docker build` or `podman build` when that engine answers `info` and a registry
(registry-1.docker.io) can be reached, else `buildah bud --isolation chroot` (Debian's buildah: `make
ci-tools`). Bases (--bases auto): the Dockerfile's FROM images from the registry when it can be reached,
else stand-ins made here and named as such (localhost/deft-standin/..., label deft.standin; never pushed):

  debian:bookworm-slim          debootstrap --variant=minbase bookworm, slimmed like Debian's slim images
  python:3.11-slim-bookworm     that + Debian's python3, python3-pip, python-is-python3, ca-certificates
  rust:1.95-slim-bookworm       that + gcc, libc6-dev, ca-certificates and a copy of this machine's rustc
                                1.95 toolchain (/usr/local/rustup, cargo on PATH)

The Dockerfile's short names resolve to the stand-ins through a registries.conf of aliases given to this
build only (CONTAINERS_REGISTRIES_CONF), with --pull=never: nothing is looked up elsewhere.

Prebuilt (--from prebuilt): the Dockerfile with only the stages the runtime stage copies from (`build`,
`ort`) replaced by stages that COPY the same files from the host — target/release/deft (checked newer than
every input cargo recorded in target/release/deft.d) and the .venv's libonnxruntime of the Dockerfile's ORT_VERSION
(checked against the version and the sha256 its wheel's RECORD lists) — in a staging context under
target/image/ (.dockerignore keeps target/ out of the real one). The runtime stage is the Dockerfile's,
byte for byte (checked here and by deploy/tests/test_image.py). The host is Debian bookworm, the runtime
base too, so the host's binary runs there.

Standard library only (Python 3.11), like scripts/runtime_tree.py, whose Dockerfile parser this uses.
"""

from __future__ import annotations

import argparse
import base64
import fnmatch
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import runtime_tree  # noqa: E402 (this folder, put on sys.path just above)

REPO = runtime_tree.REPO
DOCKERFILE = REPO / "Dockerfile"
WORK = REPO / "target" / "image"  # staging contexts, derived Dockerfiles, the registries.conf
DEFAULT_CACHE = Path("/var/tmp/deft-image-cache")  # the stand-in rootfs tarball, kept between runs
STANDIN_PREFIX = "localhost/deft-standin"
REGISTRY_PROBE = "https://registry-1.docker.io/v2/"
DEBIAN_MIRROR = os.environ.get("DEBIAN_MIRROR", "http://deb.debian.org/debian")
# Bumped when a stand-in recipe below changes, so that a cached stand-in of the old recipe is not reused.
STANDIN_RECIPE = "3"
# Debian's slim images are minbase with these paths dropped (debuerreotype's slimify list, approximately):
# the same dpkg path-excludes keep later installs (the python and rust stand-ins) slim too.
SLIM_EXCLUDES = ["/usr/share/doc/*", "/usr/share/groff/*", "/usr/share/info/*", "/usr/share/linda/*",
                 "/usr/share/lintian/overrides/*", "/usr/share/locale/*", "/usr/share/man/*"]
SLIM_INCLUDES = ["/usr/share/doc/*/copyright"]


class ImageError(Exception):
    pass


def log(msg: str) -> None:
    print(f"image: {msg}", flush=True)


def run(argv: list[str], *, check: bool = True, capture: bool = False, env: dict | None = None,
        timeout: float | None = None, cwd: Path | None = None) -> subprocess.CompletedProcess:
    r = subprocess.run(argv, env=env, cwd=cwd, text=True, timeout=timeout,
                       stdout=subprocess.PIPE if capture else None, stderr=subprocess.PIPE if capture else None)
    if check and r.returncode != 0:
        tail = (r.stderr or "")[-3000:] if capture else ""
        raise ImageError(f"`{' '.join(argv[:6])}{' ...' if len(argv) > 6 else ''}` exited {r.returncode}\n{tail}")
    return r


# ---------------------------------------------------------------------------------------------------
# The Dockerfile as text: stages, and the prebuilt derivation
# ---------------------------------------------------------------------------------------------------


@dataclass
class StageText:
    name: str | None
    base: str  # as written (variables not substituted)
    text: str  # its header comment lines (those right above FROM), the FROM line, up to the next stage


def split_stages(text: str) -> tuple[str, list[StageText]]:
    """The text before the first stage (syntax line, comments, global ARGs) and each stage's text, so that
    preamble + "".join(stage texts) == text."""
    lines = text.splitlines(keepends=True)
    froms = [i for i in runtime_tree.parse_dockerfile(text) if i.cmd == "FROM"]
    if not froms:
        raise ImageError("the Dockerfile has no FROM")
    starts = []
    floor = 0
    for ins in froms:
        s = ins.line - 1
        while s - 1 >= floor and lines[s - 1].lstrip().startswith("#"):
            s -= 1  # the comment block right above FROM is the stage's header
        starts.append(s)
        floor = ins.line
    out = []
    for k, ins in enumerate(froms):
        end = starts[k + 1] if k + 1 < len(froms) else len(lines)
        name = ins.args[2] if len(ins.args) >= 3 and ins.args[1].upper() == "AS" else None
        out.append(StageText(name, ins.args[0], "".join(lines[starts[k]:end])))
    return "".join(lines[: starts[0]]), out


@dataclass
class Derived:
    text: str  # the prebuilt Dockerfile
    extras: dict[str, Path]  # context path -> host file, for the replaced stages
    replaced: list[str]  # the names of the replaced stages


def derive_prebuilt(text: str, build_args: dict[str, str] | None = None, *, target_dir: str | None = None,
                    ort_site: str | None = None) -> Derived:
    """The Dockerfile with each stage the runtime stage copies from replaced by one that COPYs the same
    paths from the host (their local equivalents, as scripts/runtime_tree.py maps them); every other byte,
    the runtime stage's above all, is the Dockerfile's."""
    parsed = runtime_tree.stages(text, build_args)
    runtime = parsed[-1]
    by_name = {s.name: s for s in parsed if s.name}
    opts = argparse.Namespace(target_dir=target_dir, ort_site=ort_site)
    wanted: dict[str, list[tuple[str, str, Path]]] = {}  # stage -> [(context path, image path, host file)]
    for c in runtime.copies:
        if c.source_stage is None:
            continue
        if c.source_stage not in by_name:
            raise ImageError(f"line {c.line}: COPY --from={c.source_stage} names no stage")
        for src in c.sources:
            host = runtime_tree.resolve_source(c, src, by_name, opts)
            wd = by_name[c.source_stage].workdir.rstrip("/")
            # The context path: the build stage's files where they are in the repository (relative to its
            # WORKDIR, /src), another stage's under that stage's name (ort/onnxruntime/capi/...).
            rel = src[len(wd) + 1:] if wd and src.startswith(wd + "/") else src.lstrip("/")
            if c.source_stage != "build":
                rel = f"{c.source_stage}/{rel}" if not rel.startswith(c.source_stage + "/") else rel
            wanted.setdefault(c.source_stage, []).append((rel, src, host))
    preamble, texts = split_stages(text)
    missing = set(wanted) - {t.name for t in texts[:-1]}
    if missing:
        raise ImageError(f"the runtime stage copies from {sorted(missing)}, which is no earlier stage")
    out = [preamble]
    extras: dict[str, Path] = {}
    for st in texts[:-1]:
        if st.name not in wanted:
            out.append(st.text)
            continue
        lines = [f"# ---- {st.name} (prebuilt by scripts/image.py): the host's files, in place of the Dockerfile's "
                 f"`{st.name}` stage\n", f"FROM scratch AS {st.name}\n"]
        for rel, src, host in wanted[st.name]:
            lines.append(f"COPY {rel} {src}\n")
            extras[rel] = host
        out.append("".join(lines) + "\n")
    out.append(texts[-1].text)
    derived = "".join(out)
    # The derivation's own promise, checked on its output: the same preamble and runtime stage, byte for byte.
    d_pre, d_texts = split_stages(derived)
    if d_pre != preamble or d_texts[-1].text != texts[-1].text:
        raise ImageError("the prebuilt Dockerfile's runtime stage differs from the Dockerfile's")
    return Derived(derived, extras, [t.name for t in texts[:-1] if t.name in wanted])


# ---------------------------------------------------------------------------------------------------
# The build context: .dockerignore, COPY sources
# ---------------------------------------------------------------------------------------------------


def dockerignore_patterns(context: Path) -> list[str]:
    p = context / ".dockerignore"
    if not p.exists():
        return []
    return [ln.strip() for ln in p.read_text().splitlines() if ln.strip() and not ln.strip().startswith("#")]


def dockerignore_allows(rel: str, patterns: list[str]) -> bool:
    """Docker's .dockerignore: patterns in order, the last match wins, a pattern matching a parent folder
    matches everything below it, `!` re-includes."""
    included = True
    parts = rel.strip("/").split("/")
    for pat in patterns:
        neg = pat.startswith("!")
        pat = pat.lstrip("!").rstrip("/")
        if any(fnmatch.fnmatchcase("/".join(parts[: n + 1]), pat) for n in range(len(parts))):
            included = neg
    return included


def copy_source_problems(text: str, context: Path, build_args: dict[str, str] | None = None,
                         name: str = "Dockerfile") -> list[str]:
    """What a build of `text` in `context` would trip over in its COPY lines, for every stage: a context
    source that is missing or excluded by .dockerignore, a --from naming no earlier stage."""
    problems = []
    patterns = dockerignore_patterns(context)
    seen: list[str] = []
    for st in runtime_tree.stages(text, build_args):
        for c in st.copies:
            if c.source_stage is not None:
                if c.source_stage not in seen:
                    problems.append(f"{name}:{c.line}: COPY --from={c.source_stage}: no earlier stage of that name")
                continue
            for s in c.sources:
                rel = s.rstrip("/")
                if not (context / rel).exists():
                    problems.append(f"{name}:{c.line}: COPY source {s} does not exist in {context}")
                elif not dockerignore_allows(rel, patterns):
                    problems.append(f"{name}:{c.line}: COPY source {s} is excluded by {context}/.dockerignore")
        if st.name:
            seen.append(st.name)
    return problems


def _link_or_copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)  # same file system: no copy of the 60 MB binary
    except OSError:
        shutil.copy2(src, dst)


def stage_context(derived: Derived, ctx: Path, build_args: dict[str, str] | None = None) -> list[str]:
    """A context holding exactly the prebuilt Dockerfile's COPY sources: the repository's files it copies
    (each one the real .dockerignore lets into the real context) and the host files of the replaced stages."""
    if ctx.exists():
        shutil.rmtree(ctx)
    ctx.mkdir(parents=True)
    patterns = dockerignore_patterns(REPO)
    staged = []
    for st in runtime_tree.stages(derived.text, build_args):
        for c in st.copies:
            if c.source_stage is not None:
                continue
            for s in c.sources:
                rel = s.rstrip("/")
                if rel in derived.extras:
                    host = derived.extras[rel]
                else:
                    if not dockerignore_allows(rel, patterns):
                        raise ImageError(f"line {c.line}: {s} is excluded by .dockerignore: not staged")
                    host = REPO / rel
                if not host.exists():
                    raise ImageError(f"line {c.line}: COPY source {s} -> {host} does not exist")
                if host.is_dir():
                    for f in sorted(p for p in host.rglob("*") if p.is_file()):
                        _link_or_copy(f, ctx / rel / f.relative_to(host))
                else:
                    _link_or_copy(host, ctx / rel)
                staged.append(rel)
    return staged


# ---------------------------------------------------------------------------------------------------
# The prebuilt inputs, checked
# ---------------------------------------------------------------------------------------------------


def build_inputs(text: str) -> list[Path]:
    """The files the Dockerfile's build stage copies from the context: what its binary is built from."""
    build = next((s for s in runtime_tree.stages(text) if s.name == "build"), None)
    if build is None:
        raise ImageError("the Dockerfile has no `build` stage")
    out = []
    for c in build.copies:
        if c.source_stage is None:
            out.extend(REPO / s.rstrip("/") for s in c.sources)
    return out


def newer_inputs(binary: Path, inputs: list[Path]) -> list[Path]:
    """The input files modified after `binary` was written (a stale build)."""
    t = binary.stat().st_mtime
    newer = []
    for p in inputs:
        if not p.exists():
            raise ImageError(f"{p}, an input of {binary.name}, does not exist: run make release")
        files = [f for f in p.rglob("*") if f.is_file()] if p.is_dir() else [p]
        newer.extend(f for f in files if f.stat().st_mtime > t)
    return sorted(newer)


def dep_info_inputs(dep_file: Path) -> list[Path]:
    """The inputs cargo lists in a binary's dep-info file (target/release/deft.d, Makefile syntax: `out: in
    in ...`, spaces in paths escaped): every source file, included file and build-script input."""
    text = dep_file.read_text().replace("\\\n", " ")
    _, sep, deps = text.partition(": ")
    if not sep:
        raise ImageError(f"{dep_file}: not a dep-info file")
    return [Path(d.replace("\\ ", " ")) for d in re.split(r"(?<!\\)\s+", deps.strip()) if d]


def check_prebuilt_binary(binary: Path, text: str) -> None:
    """The host binary is this tree's build: no input newer than it. The inputs are those cargo recorded for
    it (`deft.d` beside it) when it is there — exact, so a changed test file or README under crates/ does
    not count —, else every file the Dockerfile's build stage copies (a superset)."""
    if not binary.is_file():
        raise ImageError(f"{binary} does not exist: build it first (make release; CI's test-ship stage does)")
    dep = binary.with_name(binary.name + ".d")
    inputs = dep_info_inputs(dep) if dep.is_file() else build_inputs(text)
    newer = newer_inputs(binary, inputs)
    if newer:
        shown = ", ".join(str(p.relative_to(REPO)) if p.is_relative_to(REPO) else str(p) for p in newer[:5])
        raise ImageError(f"{binary} is older than {len(newer)} of its inputs ({shown}"
                         f"{', ...' if len(newer) > 5 else ''}; from {dep.name if dep.is_file() else 'the build stage'}"
                         "): it is not this tree's build; run make release")


def wheel_record_sha256(site: Path, dist: str, rel: str) -> tuple[str, str]:
    """(version, urlsafe-base64 sha256) of `rel` as the installed wheel `dist`'s RECORD lists it."""
    infos = sorted(site.glob(f"{dist}-*.dist-info"))
    if len(infos) != 1:
        raise ImageError(f"{site}: expected one {dist}-*.dist-info, found {[p.name for p in infos]}")
    version = infos[0].name[len(dist) + 1: -len(".dist-info")]
    for line in (infos[0] / "RECORD").read_text().splitlines():
        path, _, rest = line.partition(",")
        if path == rel:
            algo, _, digest = rest.split(",")[0].partition("=")
            if algo != "sha256":
                raise ImageError(f"{infos[0]}/RECORD: {rel} has no sha256")
            return version, digest
    raise ImageError(f"{infos[0]}/RECORD does not list {rel}")


def file_sha256_b64(p: Path) -> str:
    h = hashlib.sha256()
    with p.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return base64.urlsafe_b64encode(h.digest()).rstrip(b"=").decode()


def check_prebuilt_ort(derived: Derived, ort_version: str) -> None:
    """Each host file standing in for the ort stage is the onnxruntime==ORT_VERSION wheel's, unmodified."""
    for rel, host in derived.extras.items():
        if not rel.startswith("ort/"):
            continue
        site = host.resolve().parents[2]  # <site>/onnxruntime/capi/<lib>
        version, digest = wheel_record_sha256(site, "onnxruntime", str(host.resolve().relative_to(site)))
        if version != ort_version:
            raise ImageError(f"{site}: onnxruntime {version} installed, the Dockerfile pins ORT_VERSION={ort_version}")
        if file_sha256_b64(host) != digest:
            raise ImageError(f"{host}: sha256 differs from its wheel's RECORD (modified after install)")


def global_arg(text: str, name: str) -> str:
    for ins in runtime_tree.parse_dockerfile(text):
        if ins.cmd == "FROM":
            break
        if ins.cmd == "ARG":
            for a in ins.args:
                k, eq, v = a.partition("=")
                if k == name and eq:
                    return v
    raise ImageError(f"the Dockerfile has no global ARG {name}=<default>")


# ---------------------------------------------------------------------------------------------------
# Engines and registry
# ---------------------------------------------------------------------------------------------------


def registry_reachable(url: str = REGISTRY_PROBE, timeout: float = 5.0) -> tuple[bool, str]:
    try:
        urllib.request.urlopen(url, timeout=timeout)
        return True, "answered"
    except urllib.error.HTTPError as e:  # 401 is the registry's normal answer without a token
        return True, f"answered {e.code}"
    except (urllib.error.URLError, OSError) as e:
        return False, str(getattr(e, "reason", e))


def engine_works(name: str) -> bool:
    if not shutil.which(name):
        return False
    try:
        return subprocess.run([name, "info"], capture_output=True, timeout=30).returncode == 0
    except subprocess.TimeoutExpired:
        return False


def choose(engine: str, bases: str) -> tuple[str, str, str]:
    """(engine, bases, why): docker/podman only with registry access (they get no stand-ins here)."""
    reach, why = registry_reachable() if bases != "standin" else (False, "stand-ins asked for")
    if bases == "registry" and not reach:
        raise ImageError(f"--bases registry: {REGISTRY_PROBE} cannot be reached ({why})")
    use_registry = reach and bases != "standin"
    if engine == "auto":
        for e in ("docker", "podman"):
            if use_registry and engine_works(e):
                return e, "registry", f"{e} answers info, registry {why}"
        if not shutil.which("buildah"):
            raise ImageError("no working docker/podman with registry access, and no buildah: make ci-tools")
        return "buildah", "registry" if use_registry else "standin", f"buildah; registry: {why}"
    if engine in ("docker", "podman"):
        if not engine_works(engine):
            raise ImageError(f"--engine {engine}: `{engine} info` fails")
        if not use_registry:
            raise ImageError(f"--engine {engine} needs the registry ({why}); stand-ins are for buildah")
        return engine, "registry", f"{engine} asked for"
    if not shutil.which("buildah"):
        raise ImageError("--engine buildah: buildah is not installed (make ci-tools)")
    return "buildah", "registry" if use_registry else "standin", f"buildah asked for; registry: {why}"


# ---------------------------------------------------------------------------------------------------
# Stand-in base images
# ---------------------------------------------------------------------------------------------------


def image_labels(ref: str) -> dict[str, str] | None:
    r = subprocess.run(["buildah", "inspect", "--type", "image", ref], capture_output=True, text=True)
    if r.returncode != 0:
        return None
    return json.loads(r.stdout).get("Docker", {}).get("config", {}).get("Labels") or {}


def _key(*parts: str) -> str:
    return hashlib.sha256("\0".join((STANDIN_RECIPE, *parts)).encode()).hexdigest()[:16]


def slim_rootfs(root: Path) -> None:
    """Drop what Debian's slim images drop, the apt caches and what debootstrap took from this host."""
    def excluded(p: str) -> bool:
        return (any(fnmatch.fnmatchcase(p, e) for e in SLIM_EXCLUDES)
                and not any(fnmatch.fnmatchcase(p, i) for i in SLIM_INCLUDES))
    for dirpath, dirnames, filenames in os.walk(root / "usr" / "share"):
        links = [d for d in dirnames if (Path(dirpath) / d).is_symlink()]  # os.walk lists, never enters them
        for f in filenames + links:
            full = Path(dirpath) / f
            if excluded("/" + str(full.relative_to(root))):
                full.unlink()
    for sub in ("usr/share/doc", "usr/share/man", "usr/share/locale", "usr/share/info", "usr/share/groff"):
        for dirpath, _dirs, _files in sorted(os.walk(root / sub), reverse=True):
            if dirpath != str(root / sub) and not os.listdir(dirpath):
                os.rmdir(dirpath)
    cfg = root / "etc" / "dpkg" / "dpkg.cfg.d" / "deft-standin-slim"
    cfg.write_text("".join(f"path-exclude {e}\n" for e in SLIM_EXCLUDES)
                   + "".join(f"path-include {i}\n" for i in SLIM_INCLUDES))
    for d in ("var/cache/apt/archives", "var/lib/apt/lists", "dev"):
        for p in (root / d).glob("*"):
            if p.is_file() or p.is_symlink() or p.is_char_device() or p.is_block_device() or p.is_fifo():
                p.unlink()
            elif p.is_dir() and p.name != "partial":
                shutil.rmtree(p)
    for f in ("etc/resolv.conf", "etc/hostname"):  # this host's, copied by debootstrap
        (root / f).unlink(missing_ok=True)


def scratch_dir(cache: Path) -> Path:
    """Where debootstrap writes its throwaway tree: memory (/dev/shm) when it has room, else the cache.
    dpkg's ~200 MB of writes and the deletions of the slimming then wait for no disk (on a machine busy
    compiling, ~20 s of the stand-in's time)."""
    shm = Path("/dev/shm")
    try:
        st = os.statvfs(shm)
        if st.f_bavail * st.f_frsize > 2 << 30 and os.access(shm, os.W_OK):
            return shm
    except OSError:
        pass
    return cache


def debian_rootfs_tar(suite: str, cache: Path, timings: dict) -> Path:
    key = _key("debian", suite, DEBIAN_MIRROR, *SLIM_EXCLUDES, *SLIM_INCLUDES)
    tar = cache / f"debian-{suite}-minbase-slim-{key}.tar"
    if tar.exists():
        log(f"stand-in debian:{suite}: rootfs from the cache {tar}")
        return tar
    if not shutil.which("debootstrap"):
        raise ImageError("debootstrap is not installed (make ci-tools)")
    cache.mkdir(parents=True, exist_ok=True)
    root = Path(tempfile.mkdtemp(prefix=f"deft-rootfs-{suite}.", dir=scratch_dir(cache)))
    t0 = time.monotonic()
    log(f"stand-in debian:{suite}: debootstrap --variant=minbase {suite} {DEBIAN_MIRROR}")
    # DPKG_FORCE=unsafe-io: dpkg without an fsync per unpacked file (a throwaway tree; ~25 s less here).
    env = {**os.environ, "DPKG_FORCE": "unsafe-io"}
    try:
        r = subprocess.run(["debootstrap", "--variant=minbase", suite, str(root), DEBIAN_MIRROR], env=env,
                           capture_output=True, text=True)
        if r.returncode != 0:
            raise ImageError(f"debootstrap into {root} failed ({r.returncode}):\n{(r.stdout + r.stderr)[-3000:]}")
        timings["debootstrap"] = time.monotonic() - t0
        t0 = time.monotonic()
        slim_rootfs(root)
        tmp = tar.with_suffix(".partial")
        run(["tar", "--numeric-owner", "--xattrs", "-C", str(root), "-cf", str(tmp), "."])
        tmp.rename(tar)
        timings["slim+tar"] = time.monotonic() - t0
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return tar


def standin_debian(suite: str, cache: Path, timings: dict) -> str:
    name = f"{STANDIN_PREFIX}/debian:{suite}-slim"
    key = _key("debian-image", suite, DEBIAN_MIRROR, *SLIM_EXCLUDES, *SLIM_INCLUDES)
    labels = image_labels(name)
    if labels and labels.get("deft.standin.key") == key:
        log(f"stand-in {name}: cached image (key {key})")
        return name
    tar = debian_rootfs_tar(suite, cache, timings)
    t0 = time.monotonic()
    ctr = run(["buildah", "from", "scratch"], capture=True).stdout.strip()
    try:
        mnt = run(["buildah", "mount", ctr], capture=True).stdout.strip()
        run(["tar", "--numeric-owner", "--xattrs", "-C", mnt, "-xpf", str(tar)])
        run(["buildah", "umount", ctr])
        run(["buildah", "config", "--env", "PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
             "--cmd", '["bash"]', "--created-by", f"debootstrap --variant=minbase {suite} (deft stand-in)",
             "--label", f"deft.standin=debootstrap --variant=minbase {suite} {DEBIAN_MIRROR}, slimmed "
             "(scripts/image.py): a stand-in for debian:" + f"{suite}-slim, not Debian's image",
             "--label", f"deft.standin.key={key}", ctr])
        run(["buildah", "commit", "--quiet", "--format", "docker", ctr, name], capture=True)
    finally:
        subprocess.run(["buildah", "rm", ctr], capture_output=True)
    timings["import"] = time.monotonic() - t0
    log(f"stand-in {name}: made from {tar.name}")
    return name


def _standin_from_containerfile(name: str, key: str, containerfile: str, context: Path, label: str,
                                ignore: list[str] | None = None) -> str:
    labels = image_labels(name)
    if labels and labels.get("deft.standin.key") == key:
        log(f"stand-in {name}: cached image (key {key})")
        return name
    WORK.mkdir(parents=True, exist_ok=True)
    cf = WORK / f"Containerfile.standin-{name.rsplit('/', 1)[1].split(':')[0]}"
    cf.write_text(containerfile)
    argv = ["buildah", "bud", "--isolation", "chroot", "--pull=never", "--layers", "--force-rm", "--format", "docker",
            "--label", f"deft.standin={label}", "--label", f"deft.standin.key={key}", "-f", str(cf), "-t", name]
    if ignore is not None:
        ig = WORK / f"{cf.name}.ignore"
        ig.write_text("".join(f"{p}\n" for p in ignore))
        argv += ["--ignorefile", str(ig)]
    run(argv + [str(context)])
    return name


APT = ("apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends {} "
       "&& rm -rf /var/lib/apt/lists/*")


def standin_python(version: str, suite: str, cache: Path, timings: dict) -> str:
    base = standin_debian(suite, cache, timings)
    pkgs = "python3 python3-pip python-is-python3 ca-certificates"
    cf = (f"FROM {base}\n"
          f"RUN {APT.format(pkgs)} \\\n"
          f" && python -c 'import sys; v = \"%d.%d\" % sys.version_info[:2]; "
          f"assert v == \"{version}\", \"Debian {suite} has Python \" + v + \", not {version}\"'\n")
    key = _key("python", version, suite, cf, image_labels(base).get("deft.standin.key", ""))
    return _standin_from_containerfile(f"{STANDIN_PREFIX}/python:{version}-slim-{suite}", key, cf, WORK,
                                       f"Debian {suite}'s {pkgs} on the debian stand-in: not python's image",
                                       ignore=["*"])


def standin_rust(version: str, suite: str, cache: Path, timings: dict) -> str:
    base = standin_debian(suite, cache, timings)
    vv = run(["rustc", "-vV"], capture=True).stdout
    release = re.search(r"^release: (\S+)$", vv, re.M)[1]
    host = re.search(r"^host: (\S+)$", vv, re.M)[1]
    if not (release == version or release.startswith(version + ".")):
        raise ImageError(f"rust:{version} stand-in: this machine's rustc is {release}")
    sysroot = Path(run(["rustc", "--print", "sysroot"], capture=True).stdout.strip()).resolve()
    tc = f"/usr/local/rustup/toolchains/{release}-{host}"
    parts = [p for p in ("bin", "lib", "libexec", "etc") if (sysroot / p).is_dir()]  # not share/ (docs)
    cf = (f"FROM {base}\n"
          f"RUN {APT.format('ca-certificates gcc libc6-dev')}\n"
          + "".join(f"COPY {p}/ {tc}/{p}/\n" for p in parts)
          + "ENV RUSTUP_HOME=/usr/local/rustup CARGO_HOME=/usr/local/cargo "
            "PATH=/usr/local/cargo/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin "
            f"RUST_VERSION={release}\n"
          + f"RUN mkdir -p /usr/local/cargo/bin && for b in {tc}/bin/*; do ln -s \"$b\" /usr/local/cargo/bin/; done"
            " && cargo --version && rustc --version \\\n"
            # A program compiled and run: the toolchain finds its sysroot through the links, and gcc links.
            " && echo 'fn main() {}' > /tmp/t.rs && rustc -o /tmp/t /tmp/t.rs && /tmp/t && rm /tmp/t /tmp/t.rs\n")
    key = _key("rust", version, suite, cf, vv, image_labels(base).get("deft.standin.key", ""))
    return _standin_from_containerfile(f"{STANDIN_PREFIX}/rust:{version}-slim-{suite}", key, cf, sysroot,
                                       f"this machine's rustc {release} toolchain and Debian {suite}'s gcc, "
                                       "libc6-dev on the debian stand-in: not rust's image",
                                       ignore=["share"])


STANDIN_REFS = {
    "debian": re.compile(r"^(?P<suite>[a-z]+)-slim$"),
    "python": re.compile(r"^(?P<version>\d+\.\d+)-slim-(?P<suite>[a-z]+)$"),
    "rust": re.compile(r"^(?P<version>\d+\.\d+(?:\.\d+)?)-slim-(?P<suite>[a-z]+)$"),
}


def base_images(text: str, build_args: dict[str, str] | None = None) -> list[str]:
    """The images the Dockerfile's stages start FROM (not `scratch`, not an earlier stage)."""
    out, names = [], set()
    for st in runtime_tree.stages(text, build_args):
        if st.base != "scratch" and st.base not in names and st.base not in out:
            out.append(st.base)
        if st.name:
            names.add(st.name)
    return out


def standins(refs: list[str], cache: Path, timings: dict) -> dict[str, str]:
    """Short name -> stand-in for each base image ref (`debian:bookworm-slim`, ...)."""
    made = {}
    for ref in refs:
        repo, _, tag = ref.partition(":")
        m = STANDIN_REFS.get(repo) and STANDIN_REFS[repo].match(tag)
        if not m:
            raise ImageError(f"no stand-in for the base image {ref} (only {sorted(STANDIN_REFS)} in bookworm "
                             "form): build it where the registry can be reached")
        if repo == "debian":
            made[ref] = standin_debian(m["suite"], cache, timings)
        elif repo == "python":
            made[ref] = standin_python(m["version"], m["suite"], cache, timings)
        else:
            made[ref] = standin_rust(m["version"], m["suite"], cache, timings)
    return made


def registries_conf(aliases: dict[str, str]) -> str:
    """Short name -> repository aliases and no search registries: each FROM short name means exactly one
    image (the stand-in, or Docker Hub's as `docker build` reads it), whatever this machine's
    /etc/containers/registries.conf says."""
    return ("# scripts/image.py: where the Dockerfile's short names resolve, for this build only\n"
            "unqualified-search-registries = []\nshort-name-mode = \"enforcing\"\n\n[aliases]\n"
            + "".join(f'"{k}" = "{v}"\n' for k, v in sorted(aliases.items())))


def standin_aliases(made: dict[str, str]) -> dict[str, str]:
    return {ref.partition(":")[0]: name.rpartition(":")[0] for ref, name in made.items()}


def docker_hub_aliases(refs: list[str]) -> dict[str, str]:
    """Docker's reading of a short name: docker.io/library/<name>, docker.io/<org>/<name>."""
    out = {}
    for ref in refs:
        repo = ref.partition(":")[0]
        first = repo.split("/")[0]
        if "." in first or ":" in first or first == "localhost":
            continue  # already names its registry
        out[repo] = f"docker.io/{repo if '/' in repo else 'library/' + repo}"
    return out


# ---------------------------------------------------------------------------------------------------
# Build
# ---------------------------------------------------------------------------------------------------


@dataclass
class Build:
    tag: str
    engine: str
    bases: str
    mode: str
    dockerfile: Path
    context: Path
    timings: dict = field(default_factory=dict)


def git_revision() -> str:
    r = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True)
    rev = r.stdout.strip() or "unknown"
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO,
                           capture_output=True, text=True).stdout.strip()
    return rev + ("-dirty" if dirty else "")


def default_tag(mode: str, bases: str) -> str:
    repo = f"{STANDIN_PREFIX}/deft" if bases == "standin" else "localhost/deft"
    return f"{repo}:cpu" + ("-prebuilt" if mode == "prebuilt" else "")


def prepare(mode: str, build_args: dict[str, str], target_dir: str | None, ort_site: str | None,
            dockerfile: Path = DOCKERFILE) -> tuple[Path, Path]:
    """(Dockerfile, context) for the mode: the repository's, or the prebuilt derivation's staged."""
    text = dockerfile.read_text()
    if mode == "full":
        return dockerfile, REPO
    derived = derive_prebuilt(text, build_args, target_dir=target_dir, ort_site=ort_site)
    binary = next((h for r, h in derived.extras.items() if not r.startswith("ort/")), None)
    if binary is not None:
        check_prebuilt_binary(binary, text)
    check_prebuilt_ort(derived, build_args.get("ORT_VERSION") or global_arg(text, "ORT_VERSION"))
    WORK.mkdir(parents=True, exist_ok=True)
    df = WORK / "Dockerfile.prebuilt"
    df.write_text(derived.text)
    ctx = WORK / "context-prebuilt"
    stage_context(derived, ctx, build_args)
    log(f"prebuilt: stages {derived.replaced} replaced by the host's "
        + ", ".join(f"{r} <- {h}" for r, h in derived.extras.items()))
    return df, ctx


def host_certs() -> list[str]:
    """This machine's CA certificates for the RUN steps (pip download, cargo's crates.io): where a
    TLS-inspecting proxy stands between the build and PyPI (as here), only the host trusts its CA. A
    volume, so in no layer of any image."""
    certs = Path("/etc/ssl/certs")
    return ["--volume", f"{certs}:{certs}:ro"] if certs.is_dir() else []


def build(mode: str = "full", engine: str = "auto", bases: str = "auto", tag: str | None = None,
          build_args: dict[str, str] | None = None, cache: Path = DEFAULT_CACHE, target: str | None = None,
          target_dir: str | None = None, ort_site: str | None = None, labels: dict[str, str] | None = None,
          dockerfile: Path | None = None, context: Path | None = None, quiet: bool = False) -> Build:
    build_args = dict(build_args or {})
    engine, bases, why = choose(engine, bases)
    log(f"engine {engine}, bases {bases} ({why}), from {mode}")
    timings: dict = {}
    if dockerfile is None:
        dockerfile, context = prepare(mode, build_args, target_dir, ort_site)
    tag = tag or default_tag(mode, bases)
    text = dockerfile.read_text()
    env = dict(os.environ)
    argv_labels = {"org.opencontainers.image.revision": git_revision(), "deft.image.from": mode,
                   "deft.image.bases": bases, **(labels or {})}
    if engine == "buildah":
        # chroot isolation: no OCI runtime needed (crun cannot set rlimits in some sandboxes, CI's included);
        # docker format: OCI image configs have no HEALTHCHECK, buildah would drop it.
        # --force-rm: a failed build leaves no working container behind.
        argv = ["buildah", "bud", "--isolation", "chroot", "--layers", "--force-rm", "--format", "docker",
                *host_certs()]
        refs = base_images(text, build_args)
        if bases == "standin":
            t0 = time.monotonic()
            aliases = standin_aliases(standins(refs, cache, timings))
            timings["standins"] = time.monotonic() - t0
            argv.append("--pull=never")
        else:
            aliases = docker_hub_aliases(refs)
        WORK.mkdir(parents=True, exist_ok=True)
        conf = WORK / "registries.conf"
        conf.write_text(registries_conf(aliases))
        env["CONTAINERS_REGISTRIES_CONF"] = str(conf)
    else:
        argv = [engine, "build"] + (["--format", "docker"] if engine == "podman" else [])
    for k, v in build_args.items():
        argv += ["--build-arg", f"{k}={v}"]
    for k, v in argv_labels.items():
        argv += ["--label", f"{k}={v}"]
    if target:
        argv += ["--target", target]
    argv += ["-f", str(dockerfile), "-t", tag, str(context)]
    t0 = time.monotonic()
    r = subprocess.run(argv, env=env, text=True, stdout=subprocess.PIPE if quiet else None,
                       stderr=subprocess.STDOUT if quiet else None)
    timings["build"] = time.monotonic() - t0
    if r.returncode != 0:
        raise ImageError(f"{engine} build of {dockerfile} failed (exit {r.returncode})"
                         + (f":\n{r.stdout[-4000:]}" if quiet else ""))
    log(f"built {tag} in {timings['build']:.1f} s")
    return Build(tag, engine, bases, mode, dockerfile, context, timings)


def clean(cache: Path) -> None:
    """This script's containers and images (names under localhost/deft-standin/, localhost/deft:), their
    layer cache and the stand-in cache; nobody else's."""
    mine = (STANDIN_PREFIX + "/", "localhost/deft:")
    if shutil.which("buildah"):
        imgs = json.loads(run(["buildah", "images", "--all", "--json"], capture=True).stdout or "null") or []
        named = [n for im in imgs for n in im.get("names") or [] if n.startswith(mine)]
        # The layer cache of their builds: unnamed images with this script's labels (every stage of a build
        # gets the --label flags; what is built on a stand-in inherits its deft.standin).
        cached = [im["id"] for im in imgs if not im.get("names")
                  and {"deft.standin", "deft.image.from"} & set(image_labels(im["id"]) or {})]
        ids = {im["id"] for im in imgs if any(n.startswith(mine) for n in im.get("names") or [])} | set(cached)
        ctrs = json.loads(run(["buildah", "containers", "--all", "--json"], capture=True).stdout or "null") or []
        for c in ctrs:
            if c.get("imagename", "").startswith(mine) or any(c.get("imageid", "").startswith(i) for i in ids):
                subprocess.run(["buildah", "rm", c["id"]], capture_output=True)
        if named:
            subprocess.run(["buildah", "rmi", "-f", *named], capture_output=True)
        def exists(i: str) -> bool:
            return subprocess.run(["buildah", "inspect", "--type", "image", i], capture_output=True).returncode == 0

        left = [i for i in cached if exists(i)]  # `rmi` of a child also removes its unnamed parents
        for _ in range(len(left) + 1):  # each the parent of the next: children first, one pass at a time
            for i in left:
                subprocess.run(["buildah", "rmi", i], capture_output=True)
            left = [i for i in left if exists(i)]
            if not left:
                break
        log(f"removed {len(named)} images, {len(cached) - len(left)} cached layers"
            + (f" ({len(left)} still in use)" if left else ""))
    shutil.rmtree(cache, ignore_errors=True)
    shutil.rmtree(WORK, ignore_errors=True)
    log(f"removed {cache} and {WORK}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="what", required=True)
    b = sub.add_parser("build", help="build the image")
    b.add_argument("--from", dest="mode", choices=["full", "prebuilt"], default="full")
    b.add_argument("--engine", choices=["auto", "docker", "podman", "buildah"], default="auto")
    b.add_argument("--bases", choices=["auto", "registry", "standin"], default="auto")
    b.add_argument("--tag")
    b.add_argument("--target", help="build only up to this stage (e.g. ort)")
    for p in (b, sub.add_parser("derive", help="print the prebuilt Dockerfile")):
        p.add_argument("--build-arg", action="append", default=[], metavar="NAME=VALUE")
        p.add_argument("--target-dir", help="cargo target directory (default: CARGO_TARGET_DIR or target)")
        p.add_argument("--ort-site", help="site-packages folder holding the onnxruntime wheel's files")
    st = sub.add_parser("standins", help="make or reuse the stand-in bases")
    st.add_argument("--runtime-only", action="store_true",
                    help="only the runtime stage's base (all a prebuilt image needs): CI makes it in the background")
    for p in (b, st, sub.add_parser("clean", help="remove this script's images, containers and cache")):
        p.add_argument("--cache", type=Path, default=DEFAULT_CACHE)
    o = ap.parse_args(argv)
    try:
        if o.what == "derive":
            args = dict(a.split("=", 1) for a in o.build_arg)
            print(derive_prebuilt(DOCKERFILE.read_text(), args, target_dir=o.target_dir, ort_site=o.ort_site).text,
                  end="")
        elif o.what == "standins":
            timings: dict = {}
            refs = base_images(DOCKERFILE.read_text())
            if o.runtime_only:
                refs = [runtime_tree.stages(DOCKERFILE.read_text())[-1].base]
            made = standins(refs, o.cache, timings)
            for ref, name in made.items():
                print(f"{ref} -> {name}")
        elif o.what == "clean":
            clean(o.cache)
        else:
            bld = build(o.mode, o.engine, o.bases, o.tag, dict(a.split("=", 1) for a in o.build_arg), o.cache,
                        o.target, o.target_dir, o.ort_site)
            print(f"{bld.tag}  ({bld.engine}, bases {bld.bases}, from {bld.mode}; "
                  + ", ".join(f"{k} {v:.1f} s" for k, v in bld.timings.items()) + ")")
    except (ImageError, runtime_tree.TreeError) as e:
        print(f"image: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
