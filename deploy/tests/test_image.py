"""The pure logic of `make image` / `make test-image` (scripts/image.py, scripts/image_check.py), without
buildah: the prebuilt Dockerfile's derivation, the COPY-source check (Dockerfile.cuda included), reading the
image configuration, the forbidden-file scan, the prebuilt inputs' checks. The real build and run are
`make test-image` (CI stage `image`)."""

from __future__ import annotations

import base64
import hashlib
import json
import os
import re
import time
from pathlib import Path

import pytest

import image
import image_check
import runtime_tree
from conftest import REPO

DOCKERFILES = [REPO / "Dockerfile", REPO / "Dockerfile.cuda"]


def _derive(text: str, tmp_path: Path) -> image.Derived:
    # Fake host folders: the derivation only maps paths, the build checks that the files exist.
    return image.derive_prebuilt(text, target_dir=str(tmp_path / "tgt"), ort_site=str(tmp_path / "site"))


# --- stages as text and the prebuilt derivation ------------------------------------------------------


@pytest.mark.parametrize("path", DOCKERFILES, ids=lambda p: p.name)
def test_the_stages_split_the_text_exactly(path):
    text = path.read_text()
    preamble, stages = image.split_stages(text)
    assert preamble + "".join(s.text for s in stages) == text
    parsed = runtime_tree.stages(text)
    assert [s.name for s in stages] == [s.name for s in parsed] == ["build", "ort", "runtime"]
    assert all(s.text.lstrip("#").strip() for s in stages)
    for s in stages:  # each stage's text holds its one FROM, after its header comments only
        body = [ln for ln in s.text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
        assert body[0].startswith("FROM ") and sum(ln.startswith("FROM ") for ln in body) == 1


def test_the_prebuilt_dockerfile_keeps_the_runtime_stage_byte_for_byte(tmp_path):
    text = (REPO / "Dockerfile").read_text()
    d = _derive(text, tmp_path)
    pre, stages = image.split_stages(text)
    d_pre, d_stages = image.split_stages(d.text)
    assert d_pre == pre
    assert d_stages[-1].text == stages[-1].text
    assert d.text.endswith(stages[-1].text)
    # Parsed, the same stage (its COPY lines sit at other line numbers: the derived stages are shorter).
    unlined = lambda st: {**st.__dict__, "copies": [(c.source_stage, c.sources, c.dest) for c in st.copies]}  # noqa: E731
    assert unlined(runtime_tree.stages(d.text)[-1]) == unlined(runtime_tree.stages(text)[-1])
    assert d.replaced == ["build", "ort"]


def test_the_prebuilt_stages_copy_the_same_paths_from_the_host(tmp_path):
    text = (REPO / "Dockerfile").read_text()
    d = _derive(text, tmp_path)
    runtime = runtime_tree.stages(text)[-1]
    wanted = {(c.source_stage, s) for c in runtime.copies if c.source_stage for s in c.sources}
    derived = {s.name: s for s in runtime_tree.stages(d.text)}
    for name in ("build", "ort"):
        st = derived[name]
        assert st.base == "scratch" and not st.runs, f"{name}: the prebuilt stage builds nothing"
        assert {(name, c.dest) for c in st.copies} == {w for w in wanted if w[0] == name}
    ort_version = image.global_arg(text, "ORT_VERSION")
    assert d.extras == {
        "target/release/deft": tmp_path / "tgt" / "release" / "deft",
        f"ort/onnxruntime/capi/libonnxruntime.so.{ort_version}":
            tmp_path / "site" / "onnxruntime" / "capi" / f"libonnxruntime.so.{ort_version}",
    }
    # No compiler, no pip: nothing of the replaced stages' RUN lines is left.
    assert "cargo" not in "".join(s.text for s in image.split_stages(d.text)[1][:-1])
    assert "pip download" not in d.text


def test_a_runtime_stage_copying_from_an_unknown_stage_is_refused(tmp_path):
    text = (REPO / "Dockerfile").read_text().replace("COPY --from=ort", "COPY --from=elsewhere")
    with pytest.raises(image.ImageError, match="elsewhere"):
        _derive(text, tmp_path)


# --- COPY sources in the context ---------------------------------------------------------------------


@pytest.mark.parametrize("path", DOCKERFILES, ids=lambda p: p.name)
@pytest.mark.parametrize("args", [{}, {"MODEL_SRC": "tests/fixtures", "MODEL_NAME": "tiny-denoiser"}],
                         ids=["shipped-model", "tiny-model"])
def test_every_stages_copy_sources_are_in_the_context(path, args):
    assert image.copy_source_problems(path.read_text(), REPO, args, path.name) == []


def _context(tmp_path: Path, ignore: str) -> Path:
    ctx = tmp_path / "ctx"
    for rel in ("a.txt", "sub/b.txt", "secret.txt"):
        (ctx / rel).parent.mkdir(parents=True, exist_ok=True)
        (ctx / rel).write_text(rel)
    (ctx / ".dockerignore").write_text(ignore)
    return ctx


def test_the_copy_check_names_a_missing_an_excluded_and_a_wrong_stage(tmp_path):
    ctx = _context(tmp_path, "secret.txt\n")
    text = ("FROM scratch AS one\nCOPY a.txt sub/ /x/\nCOPY missing.txt /x/\nCOPY secret.txt /x/\n"
            "FROM scratch\nCOPY --from=one /x /x\nCOPY --from=two /y /y\n")
    problems = image.copy_source_problems(text, ctx, name="T")
    assert problems == [f"T:3: COPY source missing.txt does not exist in {ctx}",
                        f"T:4: COPY source secret.txt is excluded by {ctx}/.dockerignore",
                        "T:7: COPY --from=two: no earlier stage of that name"]


def test_the_cuda_dockerfile_with_a_missing_file_fails_the_check(tmp_path):
    text = (REPO / "Dockerfile.cuda").read_text().replace("COPY proto/ proto/", "COPY protos/ proto/")
    problems = image.copy_source_problems(text, REPO, name="Dockerfile.cuda")
    assert len(problems) == 1 and "protos/ does not exist" in problems[0]


def test_a_missing_copy_inserted_in_the_runtime_stage_is_named(tmp_path):
    text = (REPO / "Dockerfile").read_text()
    broken = image_check.with_missing_copy(text, "models/nope.json")
    assert broken.count("\n") == text.count("\n") + 1
    _, stages = image.split_stages(broken)
    assert "COPY models/nope.json" in stages[-1].text
    problems = image.copy_source_problems(broken, REPO)
    assert len(problems) == 1 and "models/nope.json does not exist" in problems[0]


@pytest.mark.parametrize("rel,allowed", [("src/main.rs", True), ("target/release/deft", False),
                                         (".venv/bin/python", False), ("models/deft-panda.onnx", True),
                                         ("models/train/train.py", False)])
def test_dockerignore_semantics(rel, allowed):
    assert image.dockerignore_allows(rel, image.dockerignore_patterns(REPO)) is allowed


def test_the_staged_context_holds_the_copy_sources_and_the_host_files(tmp_path):
    host = tmp_path / "host"
    (host / "release").mkdir(parents=True)
    (host / "release" / "deft").write_bytes(b"\x7fELF")
    d = image.Derived("FROM scratch AS build\nCOPY target/release/deft /src/deft\nFROM scratch\n"
                      "COPY --from=build /src/deft /opt/x/deft\nCOPY models/panda.urdf /opt/x/\n",
                      {"target/release/deft": host / "release" / "deft"}, ["build"])
    ctx = tmp_path / "ctx"
    assert image.stage_context(d, ctx) == ["target/release/deft", "models/panda.urdf"]
    files = sorted(str(p.relative_to(ctx)) for p in ctx.rglob("*") if p.is_file())
    assert files == ["models/panda.urdf", "target/release/deft"]
    assert (ctx / "models/panda.urdf").read_bytes() == (REPO / "models/panda.urdf").read_bytes()
    excluded = image.Derived("FROM scratch\nCOPY models/train/train.py /opt/x/\n", {}, [])
    with pytest.raises(image.ImageError, match="excluded by .dockerignore"):
        image.stage_context(excluded, tmp_path / "ctx2")


# --- the prebuilt inputs -----------------------------------------------------------------------------


def test_a_binary_older_than_a_build_input_is_stale(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    (src / "a.rs").write_text("")
    binary = tmp_path / "deft"
    binary.write_text("")
    old = time.time() - 100
    os.utime(src / "a.rs", (old, old))
    assert image.newer_inputs(binary, [src]) == []
    os.utime(src / "a.rs", (old + 200, old + 200))
    assert image.newer_inputs(binary, [src]) == [src / "a.rs"]


def test_cargos_dep_info_names_the_binarys_inputs(tmp_path):
    (tmp_path / "a b").mkdir()
    dep = tmp_path / "deft.d"
    dep.write_text(f"{tmp_path}/deft: {tmp_path}/src/main.rs {tmp_path}/a\\ b/x.rs \\\n {tmp_path}/m.json\n")
    assert image.dep_info_inputs(dep) == [tmp_path / "src/main.rs", tmp_path / "a b/x.rs", tmp_path / "m.json"]
    (tmp_path / "junk.d").write_text("no rule here")
    with pytest.raises(image.ImageError, match="not a dep-info file"):
        image.dep_info_inputs(tmp_path / "junk.d")


def test_the_prebuilt_binary_must_be_newer_than_the_inputs_cargo_recorded(tmp_path):
    text = (REPO / "Dockerfile").read_text()
    binary = tmp_path / "deft"
    with pytest.raises(image.ImageError, match="does not exist: build it first"):
        image.check_prebuilt_binary(binary, text)
    src, unrelated = tmp_path / "main.rs", tmp_path / "tests.rs"
    for f in (src, unrelated, binary):
        f.write_text("")
    old = time.time() - 100
    os.utime(src, (old, old))
    (tmp_path / "deft.d").write_text(f"{binary}: {src}\n")
    image.check_prebuilt_binary(binary, text)  # tests.rs is newer, but no input of the binary
    os.utime(src, (old + 200, old + 200))
    with pytest.raises(image.ImageError, match="older than 1 of its inputs .*main.rs; from deft.d"):
        image.check_prebuilt_binary(binary, text)
    src.unlink()
    with pytest.raises(image.ImageError, match="main.rs, an input of deft, does not exist"):
        image.check_prebuilt_binary(binary, text)


def test_the_build_inputs_are_the_build_stages_context_copies():
    inputs = {str(p.relative_to(REPO)) for p in image.build_inputs((REPO / "Dockerfile").read_text())}
    assert {"Cargo.toml", "Cargo.lock", "src", "crates", "proto", "crates/service/build.rs"} <= inputs
    assert not any(i.startswith("target") for i in inputs)


def _site(tmp_path: Path, version: str, content: bytes, recorded: bytes) -> Path:
    site = tmp_path / "site"
    lib = site / "onnxruntime" / "capi" / f"libonnxruntime.so.{version}"
    lib.parent.mkdir(parents=True)
    lib.write_bytes(content)
    info = site / f"onnxruntime-{version}.dist-info"
    info.mkdir()
    digest = base64.urlsafe_b64encode(hashlib.sha256(recorded).digest()).rstrip(b"=").decode()
    (info / "RECORD").write_text(f"onnxruntime/capi/libonnxruntime.so.{version},sha256={digest},{len(recorded)}\n")
    return lib


def test_the_ort_library_must_be_the_pinned_wheels_unmodified(tmp_path):
    lib = _site(tmp_path, "1.2.3", b"lib", b"lib")
    d = image.Derived("", {"ort/onnxruntime/capi/libonnxruntime.so.1.2.3": lib}, ["ort"])
    image.check_prebuilt_ort(d, "1.2.3")
    with pytest.raises(image.ImageError, match="onnxruntime 1.2.3 installed, the Dockerfile pins ORT_VERSION=1.2.4"):
        image.check_prebuilt_ort(d, "1.2.4")
    lib.write_bytes(b"patched")
    with pytest.raises(image.ImageError, match="differs from its wheel's RECORD"):
        image.check_prebuilt_ort(d, "1.2.3")


def test_the_venvs_ort_library_is_the_dockerfiles_version():
    """The library the prebuilt image gets (a fresh clone's `make venv` installs the pinned wheel)."""
    text = (REPO / "Dockerfile").read_text()
    d = image.derive_prebuilt(text)
    image.check_prebuilt_ort(d, image.global_arg(text, "ORT_VERSION"))


# --- base images -------------------------------------------------------------------------------------


def test_the_base_images_and_their_aliases():
    text = (REPO / "Dockerfile").read_text()
    refs = image.base_images(text)
    assert refs == ["rust:1.95-slim-bookworm", "python:3.11-slim-bookworm", "debian:bookworm-slim"]
    assert image.base_images(image.derive_prebuilt(text).text) == ["debian:bookworm-slim"]
    for ref in refs:
        repo, _, tag = ref.partition(":")
        assert image.STANDIN_REFS[repo].match(tag), ref
    made = {r: f"{image.STANDIN_PREFIX}/{r}" for r in refs}
    conf = image.registries_conf(image.standin_aliases(made))
    assert '"debian" = "localhost/deft-standin/debian"' in conf and "unqualified-search-registries = []" in conf
    assert image.docker_hub_aliases(["debian:x", "nvidia/cuda:13", "quay.io/a/b:1"]) == {
        "debian": "docker.io/library/debian", "nvidia/cuda": "docker.io/nvidia/cuda"}
    cuda = image.base_images((REPO / "Dockerfile.cuda").read_text())
    no_standin = [r for r in cuda if r.partition(":")[0] not in image.STANDIN_REFS]
    assert no_standin == ["nvidia/cuda:13.0.0-cudnn-runtime-ubuntu24.04"]  # CUDA: only where a registry answers


def test_the_slimmed_rootfs_keeps_copyrights_and_drops_docs(tmp_path):
    root = tmp_path
    for rel in ("usr/share/doc/bash/copyright", "usr/share/doc/bash/README", "usr/share/man/man1/ls.1.gz",
                "usr/share/locale/de/LC_MESSAGES/x.mo", "usr/share/zoneinfo/UTC", "var/lib/apt/lists/x_Packages",
                "var/cache/apt/archives/x.deb", "etc/resolv.conf", "etc/hostname", "etc/dpkg/dpkg.cfg.d/.keep"):
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text("x")
    image.slim_rootfs(root)
    left = sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
    assert left == ["etc/dpkg/dpkg.cfg.d/.keep", "etc/dpkg/dpkg.cfg.d/deft-standin-slim",
                    "usr/share/doc/bash/copyright", "usr/share/zoneinfo/UTC"]
    cfg = (root / "etc/dpkg/dpkg.cfg.d/deft-standin-slim").read_text()
    assert "path-exclude /usr/share/doc/*\n" in cfg and "path-include /usr/share/doc/*/copyright\n" in cfg


# --- the image's configuration ------------------------------------------------------------------------


def _inspect(**over) -> dict:
    cfg = {"User": "10001:10001", "Env": ["PATH=/opt/deft/bin:/usr/bin", "DEFT_LISTEN=0.0.0.0:50051",
                                           "DEFT_METRICS_LISTEN=0.0.0.0:9090", "DEFT_DRAIN_SECONDS=20"],
           "Entrypoint": ["/opt/deft/bin/deft"], "Cmd": ["serve"], "WorkingDir": "/opt/deft",
           "ExposedPorts": {"50051/tcp": {}, "9090/tcp": {}}, "StopSignal": "SIGTERM", "Labels": {"a": "b"},
           "Healthcheck": {"Test": ["CMD", "/opt/deft/bin/deft", "healthcheck"], "Interval": 10_000_000_000,
                           "Timeout": 5_000_000_000, "StartPeriod": 60_000_000_000, "Retries": 3}}
    cfg.update(over)
    return {"Docker": {"config": {k: v for k, v in cfg.items() if v is not None},
                       "history": [{"created_by": "base"}, {"created_by": "ENV", "empty_layer": True},
                                   {"created_by": "COPY x"}]},
            "Manifest": json.dumps({"layers": [{"size": 100, "digest": "sha256:a"},
                                               {"size": 7, "digest": "sha256:b"}]})}


def test_the_configuration_is_read_from_the_inspect_output():
    c = image_check.read_config(_inspect())
    assert (c.entrypoint, c.cmd, c.user, c.workdir, c.stopsignal) == (["/opt/deft/bin/deft"], ["serve"],
                                                                      "10001:10001", "/opt/deft", "SIGTERM")
    assert c.env == {"PATH": "/opt/deft/bin:/usr/bin", "DEFT_LISTEN": "0.0.0.0:50051",
                     "DEFT_METRICS_LISTEN": "0.0.0.0:9090", "DEFT_DRAIN_SECONDS": "20"}
    assert c.healthcheck == image_check.Healthcheck(["/opt/deft/bin/deft", "healthcheck"], 10.0, 5.0, 60.0, 3)
    assert c.uid_gid == (10001, 10001) and c.port("DEFT_LISTEN") == 50051 and c.port("DEFT_METRICS_LISTEN") == 9090
    assert image_check.layers(_inspect()) == [(100, "base"), (7, "COPY x")]


def test_the_configuration_reader_refuses_what_the_run_cannot_use():
    with pytest.raises(image_check.CheckFailed, match="OCI-format"):
        image_check.read_config({"OCIv1": {"config": {}}})
    with pytest.raises(image_check.CheckFailed, match="neither ENTRYPOINT nor CMD"):
        image_check.read_config(_inspect(Entrypoint=None, Cmd=None))
    with pytest.raises(image_check.CheckFailed, match="not NAME=value"):
        image_check.read_config(_inspect(Env=["JUSTANAME"]))
    with pytest.raises(image_check.CheckFailed, match="port 50051 is not EXPOSEd"):
        image_check.read_config(_inspect(ExposedPorts={"9090/tcp": {}})).port("DEFT_LISTEN")
    with pytest.raises(image_check.CheckFailed, match="not numeric"):
        _ = image_check.read_config(_inspect(User="deft")).uid_gid
    assert image_check.read_config(_inspect(Healthcheck={"Test": ["NONE"]})).healthcheck is None
    shell = image_check.read_config(_inspect(Healthcheck={"Test": ["CMD-SHELL", "deft healthcheck"]})).healthcheck
    assert shell.test == ["/bin/sh", "-c", "deft healthcheck"] and (shell.interval, shell.retries) == (30.0, 3)
    broken = _inspect()
    broken["Manifest"] = json.dumps({"layers": [{"size": 1, "digest": "sha256:a"}]})
    with pytest.raises(image_check.CheckFailed, match="1 layers but 2 history entries"):
        image_check.layers(broken)


def test_the_dockerfiles_runtime_stage_makes_one_layer_per_run_and_copy():
    text = (REPO / "Dockerfile").read_text()
    st = runtime_tree.stages(text)[-1]
    lines = image_check.runtime_layer_lines(text)
    assert len(lines) == len(st.runs) + len(st.copies)
    assert lines[0].startswith("RUN groupadd") and lines[1].startswith("COPY --from=build ")


def test_metric_values_are_read_by_name_and_labels():
    text = ('# TYPE deft_requests_total counter\ndeft_requests_total{method="Plan",code="OK"} 3\n'
            'deft_requests_total{code="OK",method="Validate"} 2\ndeft_ready 1\n')
    assert image_check.metric_value(text, "deft_requests_total", method="Validate", code="OK") == 2.0
    assert image_check.metric_value(text, "deft_requests_total", method="Plan") == 3.0
    assert image_check.metric_value(text, "deft_ready") == 1.0
    assert image_check.metric_value(text, "deft_requests_total", method="Health") is None


# --- the runtime image's files ------------------------------------------------------------------------


def _touch(root: Path, rel: str, mode: int = 0o644, data: str = "") -> None:
    p = root / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(data)
    p.chmod(mode)


def test_the_scan_finds_compilers_caches_and_sources(tmp_path):
    clean = ["usr/bin/bash", "usr/bin/dash", "usr/sbin/ldconfig", "usr/bin/ldd", "usr/bin/update-alternatives",
             "usr/bin/gzip", "opt/deft/bin/deft"]
    for rel in clean:
        _touch(tmp_path, rel, 0o755)
    _touch(tmp_path, "usr/share/doc/gcc-12-base/copyright")  # a name, not a compiler
    assert image_check.forbidden(tmp_path) == []
    bad = {"usr/bin/gcc": "compiler", "usr/bin/x86_64-linux-gnu-gcc-12": "compiler", "usr/local/bin/pip3.11": "tool",
           "usr/bin/cc": "compiler", "usr/local/cargo/bin/cargo": "cargo", "usr/lib/gcc/x86_64-linux-gnu/12/cc1": "cc1"}
    for rel in bad:
        _touch(tmp_path, rel, 0o755)
    _touch(tmp_path, "root/.cache/pip/http/x")
    _touch(tmp_path, "src/main.rs")
    _touch(tmp_path, "opt/deft/lib.rs")
    _touch(tmp_path, "wheel/onnxruntime-1.whl")
    found = "\n".join(image_check.forbidden(tmp_path))
    for rel in [*bad, "root/.cache", "opt/deft/lib.rs", "src", "wheel", "usr/local/cargo", "usr/lib/gcc"]:
        assert f"/{rel}" in found, rel
    assert "/usr/bin/gzip" not in found and "ldconfig" not in found


def _image_tree(root: Path) -> tuple[image_check.ImageConfig, set[str]]:
    text = (REPO / "Dockerfile").read_text()
    expected = image_check.expected_files(text)
    st = runtime_tree.stages(text)[-1]
    for p in expected:
        _touch(root, p.lstrip("/"), 0o755)
    env = dict(st.env)
    card = json.loads((REPO / "models" / "deft-panda.json").read_text())
    _touch(root, env["DEFT_MODEL"].lstrip("/"), 0o644, json.dumps(card))
    _touch(root, "etc/passwd", 0o644,
           "root:x:0:0::/root:/bin/bash\ndeft:x:10001:10001::/nonexistent:/usr/sbin/nologin\n")
    cfg = image_check.read_config(_inspect(Env=[f"{k}={v}" for k, v in st.env], WorkingDir=st.workdir,
                                           Entrypoint=st.entrypoint, User=st.user))
    return cfg, expected


def test_the_tree_check_passes_the_runtime_stages_files_and_names_what_is_wrong(tmp_path):
    cfg, expected = _image_tree(tmp_path)
    assert {"/opt/deft/bin/deft", "/opt/deft/models/deft-panda.json", "/opt/deft/models/deft-panda.onnx"} <= expected
    assert any(re.fullmatch(r"/opt/deft/lib/libonnxruntime\.so\.\d+\.\d+\.\d+", p) for p in expected)
    assert image_check.tree_problems(tmp_path, cfg, expected) == []
    (tmp_path / "opt/deft/models/deft-panda.onnx").unlink()
    _touch(tmp_path, "opt/deft/extra.txt")
    (tmp_path / "opt/deft/bin/deft").chmod(0o700)
    (tmp_path / "etc/passwd").write_text("root:x:0:0::/root:/bin/bash\n")
    problems = "\n".join(image_check.tree_problems(tmp_path, cfg, expected))
    assert "/opt/deft/extra.txt: in the image but no COPY line" in problems
    assert "/opt/deft/models/deft-panda.onnx: a COPY line puts it there but the image lacks it" in problems
    assert "the card's ONNX file /opt/deft/models/deft-panda.onnx is not a file" in problems
    assert "ENTRYPOINT /opt/deft/bin/deft is not executable by the image's user" in problems
    assert "no /etc/passwd entry for uid 10001" in problems


# --- the wiring ---------------------------------------------------------------------------------------


def test_ci_runs_the_image_stage_after_test_ship_and_installs_its_tools():
    ci = (REPO / ".ci" / "run").read_text()
    stages = re.findall(r"^stage (\S+|\"[^\"]+\") (.*?)(?:  #.*)?$", ci, re.M)
    names = [n for n, _ in stages]
    assert ("image", "make test-image") in stages
    assert names.index("image") == names.index("test-ship") + 1
    tools = (REPO / "deploy" / "ship.mk").read_text().split("ci-tools:")[1]
    assert "command -v buildah" in tools and "command -v debootstrap" in tools
    assert "include deploy/image.mk" in (REPO / "Makefile").read_text()
