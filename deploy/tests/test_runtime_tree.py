"""The container image without Docker: the Dockerfiles are consistent with the repository, and the runtime
tree that scripts/runtime_tree.py assembles from the Dockerfile's runtime stage is the image's file tree
and runs the service with only the image's environment."""

from __future__ import annotations

import fnmatch
import json
import os
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import dockerfile as buildkit
import pytest

import runtime_tree
from conftest import MODEL, REPO, fresh_tree

DOCKERFILES = [REPO / "Dockerfile", REPO / "Dockerfile.cuda"]
# What debian:bookworm-slim ships (libc6, libgcc-s1, libstdc++6): everything else must be in the tree.
BASE_SONAMES = {"libc.so.6", "libm.so.6", "libdl.so.2", "libpthread.so.0", "librt.so.1", "libgcc_s.so.1",
                "libstdc++.so.6", "ld-linux-x86-64.so.2", "ld-linux-aarch64.so.1"}
BOOKWORM_GLIBC = (2, 36)


# --- the Dockerfiles -------------------------------------------------------------------------------


@pytest.mark.parametrize("path", DOCKERFILES, ids=lambda p: p.name)
def test_the_parser_agrees_with_buildkit(path):
    """scripts/runtime_tree.py's parser reads every instruction as BuildKit's own parser does."""
    ours = runtime_tree.parse_dockerfile(path.read_text())
    theirs = buildkit.parse_file(str(path))
    assert [(i.cmd, i.line) for i in ours] == [(c.cmd, c.start_line) for c in theirs]
    for i, c in zip(ours, theirs, strict=True):
        assert tuple(i.flags) == c.flags, (i.line, i.flags, c.flags)
        if i.cmd == "ENV":
            got = tuple(x for kv in runtime_tree.parse_env(i.raw, None) for x in kv)
            assert got == tuple(v.strip('"') for v in c.value), (i.line, got, c.value)
        elif i.cmd != "RUN":
            assert tuple(i.args) == c.value, (i.line, i.args, c.value)


def _dockerignore_allows(rel: str) -> bool:
    """Docker's .dockerignore: patterns in order, the last match wins, a pattern matching a parent folder
    matches everything below it, `!` re-includes."""
    included = True
    for line in (REPO / ".dockerignore").read_text().splitlines():
        pat = line.strip()
        if not pat or pat.startswith("#"):
            continue
        neg = pat.startswith("!")
        pat = pat.lstrip("!").rstrip("/")
        parts = rel.split("/")
        if any(fnmatch.fnmatchcase("/".join(parts[: n + 1]), pat) for n in range(len(parts))):
            included = neg
    return included


@pytest.mark.parametrize("path", DOCKERFILES, ids=lambda p: p.name)
@pytest.mark.parametrize("model", [None, MODEL], ids=["shipped-model", "tiny-model"])
def test_every_copy_source_is_in_the_build_context(path, model):
    args = {}
    if model is not None:
        args = {"MODEL_SRC": "tests/fixtures", "MODEL_NAME": "tiny-denoiser"}
    for st in runtime_tree.stages(path.read_text(), args):
        for c in st.copies:
            if c.source_stage is not None:
                continue
            for s in c.sources:
                assert _dockerignore_allows(s.rstrip("/")), f"{path.name}:{c.line}: {s} is excluded by .dockerignore"
                if model is None and "deft-panda" in s:
                    continue  # the shipped model is still being trained; it lands in models/ later
                assert (REPO / s).exists(), f"{path.name}:{c.line}: {s} is not in the repository"
    assert not _dockerignore_allows("target/release/deft") and not _dockerignore_allows(".venv/bin/python")
    assert not _dockerignore_allows("models/train/train.py") and _dockerignore_allows("src/main.rs")


@pytest.mark.parametrize("path", DOCKERFILES, ids=lambda p: p.name)
def test_the_build_stage_copies_what_the_crate_embeds(path):
    build = next(s for s in runtime_tree.stages(path.read_text()) if s.name == "build")
    copied = {src.rstrip("/") for c in build.copies for src in c.sources}
    embedded = set()
    for f in [*(REPO / "src").rglob("*.rs"), *(REPO / "crates").rglob("*.rs")]:
        for rel in re.findall(r'include_(?:str|bytes)!\("([^"]+)"\)', f.read_text()):
            embedded.add(str((f.parent / rel).resolve().relative_to(REPO)))
    assert embedded, "no include_str!/include_bytes! found"
    for e in sorted(embedded):
        assert any(e == c or e.startswith(c + "/") for c in copied), \
            f"{e} is embedded but not copied into the build stage"
    for needed in ("Cargo.toml", "Cargo.lock", "crates/service/build.rs", "proto", "src", "crates"):
        assert needed in copied, needed


@pytest.mark.parametrize("path", DOCKERFILES, ids=lambda p: p.name)
def test_the_dependency_layer_has_a_valid_manifest(path, tmp_path):
    """Run the build stage's stand-in step (the RUN before the first cargo build) on the files copied
    before it: cargo must accept the manifest (targets present, Cargo.lock current) offline."""
    build = next(s for s in runtime_tree.stages(path.read_text()) if s.name == "build")
    first_cargo = next(i for i, r in enumerate(build.runs) if "cargo build" in r)
    work = tmp_path / "src"
    work.mkdir()
    text_lines = path.read_text().splitlines()
    first_cargo_line = next(n for n, line in enumerate(text_lines, 1) if "cargo build" in line)
    for c in build.copies:
        if c.line > first_cargo_line:
            break
        for s in c.sources:
            src = REPO / s.rstrip("/")
            into = work / (c.dest if c.dest not in ("./", ".") else "")
            dst = into / (src.name if c.dest.endswith("/") and src.is_file() else "")
            if src.is_dir():
                shutil.copytree(src, work / c.dest.rstrip("/"), dirs_exist_ok=True)
            else:
                dst.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy(src, dst if c.dest.endswith("/") or c.dest in (".", "./") else work / c.dest)

    host = re.search(r"^host: (\S+)$", subprocess.run(["rustc", "-vV"], capture_output=True, text=True).stdout, re.M)[1]

    def fetch():  # parses the manifest and its targets, checks Cargo.lock; builds nothing
        return subprocess.run(["cargo", "fetch", "--offline", "--locked", "--target", host], cwd=work,
                              capture_output=True, text=True)

    before = fetch()
    assert before.returncode != 0, "the manifest was valid without the stand-ins: this test checks nothing"
    for r in build.runs[:first_cargo]:
        subprocess.run(["sh", "-ec", r], cwd=work, check=True)
    after = fetch()
    assert after.returncode == 0, after.stderr


def test_the_cpu_and_cuda_images_have_the_same_layout():
    cpu = runtime_tree.stages((REPO / "Dockerfile").read_text())[-1]
    gpu = runtime_tree.stages((REPO / "Dockerfile.cuda").read_text())[-1]
    for field in ("user", "workdir", "expose", "entrypoint", "cmd", "stopsignal"):
        assert getattr(cpu, field) == getattr(gpu, field), field
    assert cpu.healthcheck["test"] == gpu.healthcheck["test"]
    cpu_env, gpu_env = dict(cpu.env), dict(gpu.env)
    assert {k: v for k, v in gpu_env.items() if k in cpu_env} == cpu_env
    assert gpu_env["DEFT_CUDA"] == "true" and "DEFT_CUDA" not in cpu_env
    dests = lambda st: {(c.dest, Path(s).name) for c in st.copies for s in c.sources}  # noqa: E731
    assert dests(cpu) <= dests(gpu)
    extra = {n for _, n in dests(gpu) - dests(cpu)}
    assert extra == {"libonnxruntime_providers_shared.so", "libonnxruntime_providers_cuda.so"}
    build = next(s for s in runtime_tree.stages((REPO / "Dockerfile.cuda").read_text()) if s.name == "build")
    assert all("--features cuda" in r for r in build.runs if "cargo build" in r)


def test_the_image_configuration_is_by_deft_variables():
    st = runtime_tree.stages((REPO / "Dockerfile").read_text())[-1]
    env = dict(st.env)
    known = set(re.findall(r'env\s*=\s*"(DEFT_[A-Z0-9_]+)"', "\n".join(
        p.read_text() for p in [*(REPO / "src").rglob("*.rs"), *(REPO / "crates").rglob("*.rs")])))
    for k in env:
        if k.startswith("DEFT_"):
            assert k in known, f"{k} is read by no `deft` flag"
    listen_port = env["DEFT_LISTEN"].rsplit(":", 1)[1]
    assert env["DEFT_ADDR"].endswith(":" + listen_port), "the HEALTHCHECK would ask another port"
    assert {f"{listen_port}/tcp", env["DEFT_METRICS_LISTEN"].rsplit(":", 1)[1] + "/tcp"} == set(st.expose)
    assert st.user.split(":")[0] != "0" and st.user.split(":")[0].isdigit()
    assert st.healthcheck["test"][1:2] == ["healthcheck"]
    assert env["ORT_DYLIB_PATH"].startswith(st.workdir + "/lib/libonnxruntime.so.")


# --- the tree --------------------------------------------------------------------------------------


def _files_on_disk(tree: Path) -> set[str]:
    return {str(p.relative_to(tree)) for p in tree.rglob("*") if p.is_file() and p.name != runtime_tree.SPEC_FILE}


def test_the_tree_holds_exactly_the_images_files(tree):
    spec = runtime_tree.load_spec(tree)
    st = runtime_tree.stages((REPO / "Dockerfile").read_text(), spec["build_args"])[-1]
    expected = set()
    for c in st.copies:
        for s in c.sources:
            d = c.dest if not c.dest.endswith("/") else c.dest + Path(s).name
            expected.add(d[len(spec["root"]) + 1:])
    assert _files_on_disk(Path(tree)) == expected == {f["path"] for f in spec["files"]}
    assert {"bin/deft", "models/panda.urdf", "models/panda.robot.json", "models/tiny-denoiser.json",
            "models/tiny-denoiser.onnx"} <= expected
    assert any(re.fullmatch(r"lib/libonnxruntime\.so\.\d+\.\d+\.\d+", p) for p in expected)
    for p in Path(tree).rglob("*"):
        mode = p.stat().st_mode
        assert mode & 0o004, f"{p} is not readable by the image's user"
        if p.is_dir() or p.name == "deft" or ".so" in p.name:
            assert mode & 0o001, f"{p} is not executable/searchable by the image's user"


def _elf(path: Path, flag: str) -> str:
    assert shutil.which("readelf"), "readelf (binutils) is needed"
    return subprocess.run(["readelf", flag, "-W", str(path)], capture_output=True, text=True, check=True).stdout


def test_the_trees_binaries_need_only_the_base_images_libraries(tree):
    for f in [Path(tree) / "bin" / "deft", *sorted((Path(tree) / "lib").glob("*.so*"))]:
        needed = set(re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", _elf(f, "-d")))
        assert needed and needed <= BASE_SONAMES, f"{f.name} needs {sorted(needed - BASE_SONAMES)}"
        versions = {tuple(map(int, v.split("."))) for v in re.findall(r"GLIBC_(\d+\.\d+(?:\.\d+)?)", _elf(f, "-V"))}
        assert max(versions) <= BOOKWORM_GLIBC + (99,), f"{f.name} needs glibc {max(versions)}, bookworm has 2.36"


def test_the_tree_refuses_a_card_whose_onnx_file_is_missing(request, tmp_path):
    card = json.loads(MODEL.read_text())
    card["onnx"]["file"] = "elsewhere.onnx"
    bad = REPO / "target" / "runtime-trees" / "bad-card"
    bad.mkdir(parents=True, exist_ok=True)
    request.addfinalizer(lambda: shutil.rmtree(bad, ignore_errors=True))
    (bad / "broken.json").write_text(json.dumps(card))
    (bad / "broken.onnx").write_bytes(b"")
    with pytest.raises(runtime_tree.TreeError, match="elsewhere.onnx"):
        opts = type("O", (), dict(dockerfile=str(REPO / "Dockerfile"), build_arg=[], model=str(bad / "broken.json"),
                                  tree=str(tmp_path / "t"), target_dir=None, ort_site=None))
        runtime_tree.build(opts)


def test_the_service_runs_from_the_tree_with_only_the_images_environment(server, tree):
    spec = runtime_tree.load_spec(tree)
    pid = server.proc.pid
    # The process: the tree's binary, the image's user, exactly the image's environment.
    assert os.readlink(f"/proc/{pid}/exe") == str(Path(tree) / "bin" / "deft")
    if os.geteuid() == 0:
        uid = int(spec["user"].split(":")[0])
        assert os.stat(f"/proc/{pid}").st_uid == uid
    environ = dict(kv.split("=", 1) for kv in Path(f"/proc/{pid}/environ").read_bytes().decode().split("\0") if kv)
    assert environ == server.env
    assert set(environ) - set(spec["env"]) <= {"HOME", "HOSTNAME"}
    assert environ["ORT_DYLIB_PATH"].startswith(str(tree) + "/")
    # ONNX Runtime came from the tree and nowhere else.
    maps = Path(f"/proc/{pid}/maps").read_text()
    libs = {line.split()[-1] for line in maps.splitlines() if "libonnxruntime" in line}
    assert libs == {environ["ORT_DYLIB_PATH"]}, libs
    # The image's HEALTHCHECK, from the tree.
    r = server.healthcheck()
    assert (r.returncode, r.stdout.strip()) == (0, "SERVING"), r
    # DEFT_LOG_JSON=true from the image: the logs are JSON lines.
    first = server.log().splitlines()[0]
    assert json.loads(first)["level"] in ("INFO", "WARN", "DEBUG")


def test_the_healthcheck_fails_when_nothing_serves(tree):
    spec = runtime_tree.load_spec(tree)
    argv, env, cwd = runtime_tree.healthcheck_command(spec, {"DEFT_ADDR": "127.0.0.1:9"})
    r = subprocess.run(argv, env=env, cwd=cwd, capture_output=True, text=True, timeout=20)
    assert r.returncode == 1 and r.stdout.startswith("UNREACHABLE"), r


def test_without_the_trees_onnx_runtime_the_service_does_not_start(request):
    t = fresh_tree(request)
    for lib in (t / "lib").glob("libonnxruntime.so*"):
        lib.unlink()
    s = runtime_tree.Server(t)
    argv, env, cwd = s.argv, s.env, s.cwd
    r = subprocess.run(argv, env=env, cwd=cwd, capture_output=True, text=True, timeout=60)
    assert r.returncode != 0
    assert "does not exist" in r.stderr and "onnxruntime" in r.stderr, r.stderr[-2000:]


def test_sigterm_drains_and_exits_zero(tree):
    with runtime_tree.Server(tree) as s:
        s.wait_healthy()
        t0 = time.monotonic()
        s.proc.send_signal(signal.SIGTERM)
        rc = s.proc.wait(30)
        assert rc == 0 and time.monotonic() - t0 < 10
        assert "draining" in s.log()
