"""The Kubernetes manifests: rendered (deploy/kustomize.py, compared with `kubectl kustomize`), valid
against the Kubernetes schemas, and consistent with the service (deploy/validate.py) — and each check
of the validator fails on a manifest broken the way it guards against."""

from __future__ import annotations

import copy
import shutil
import subprocess

import pytest
import yaml

import kustomize
import validate

TARGETS = validate.targets()


def test_there_are_cpu_and_gpu_overlays():
    assert {"base", "cpu", "gpu", "redis", "redis-external"} <= set(TARGETS)


def test_every_target_validates(capsys):
    assert validate.main([]) == 0, capsys.readouterr().out


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_the_renderer_matches_kubectl_kustomize(name):
    kubectl = shutil.which("kubectl")
    if not kubectl:
        pytest.skip("kubectl (with kustomize) is not installed")
    out = subprocess.run([kubectl, "kustomize", str(TARGETS[name])], capture_output=True, text=True, check=True)
    theirs = [d for d in yaml.safe_load_all(out.stdout) if d]
    assert kustomize.build(TARGETS[name]) == theirs


def test_configmap_hash_is_kustomizes():
    # `kubectl kustomize` (kustomize v5.5.0) names a generator {name: x, literals: [A=1]} x-89g4tffbfk.
    assert kustomize._configmap_hash({"A": "1"}) == "89g4tffbfk"


def test_strategic_merge_of_lists():
    base = {"containers": [{"name": "a", "image": "x", "env": [{"name": "A", "value": "1"}],
                            "ports": [{"containerPort": 1, "name": "p"}]}, {"name": "b"}],
            "tolerations": [{"key": "k1"}]}
    patch = {"containers": [{"name": "a", "env": [{"name": "B", "value": "2"}, {"name": "A", "value": "3"}],
                             "ports": [{"containerPort": 2}]}],
             "tolerations": [{"key": "k2"}]}
    got = kustomize.merge_patch(base, patch)
    a = got["containers"][0]
    # kubectl's order: the patch's items (merged), then the base's the patch does not name.
    assert a["image"] == "x" and a["env"] == [{"name": "B", "value": "2"}, {"name": "A", "value": "3"}]
    assert [p["containerPort"] for p in a["ports"]] == [2, 1]
    assert got["containers"][1] == {"name": "b"}
    assert got["tolerations"] == [{"key": "k2"}], "lists without a merge key are replaced"


def test_the_renderer_refuses_what_it_does_not_implement(tmp_path):
    (tmp_path / "kustomization.yaml").write_text("resources: []\ncommonLabels: {a: b}\n")
    with pytest.raises(kustomize.KustomizeError, match="commonLabels"):
        kustomize.build(tmp_path)


def _kind(rs, kind):
    return next(r for r in rs if r["kind"] == kind)


def _deployment(rs):
    return _kind(rs, "Deployment")


def _pod_spec(rs):
    return _deployment(rs)["spec"]["template"]["spec"]


def _container(rs):
    return _pod_spec(rs)["containers"][0]


def _config(rs):
    return _kind(rs, "ConfigMap")["data"]


BREAKAGES = {
    "an unknown field": (lambda rs: _container(rs).update(probe={"grpc": {"port": 50051}}), "Additional properties"),
    "a port that is not a number": (lambda rs: _container(rs)["readinessProbe"]["grpc"].update(port="grpc"),
                                    "not of type 'integer'"),
    "an HTTP readiness probe": (
        lambda rs: _container(rs).update(readinessProbe={"httpGet": {"port": 9090, "path": "/metrics"}}),
        "readinessProbe is not a native gRPC probe"),
    "a probe on the metrics port": (lambda rs: _container(rs)["livenessProbe"]["grpc"].update(port=9090),
                                    "livenessProbe port"),
    "no startup probe": (lambda rs: _container(rs).pop("startupProbe"), "startupProbe missing"),
    "a grace shorter than the drain": (lambda rs: _pod_spec(rs).update(terminationGracePeriodSeconds=15),
                                       "terminationGracePeriodSeconds 15"),
    "a longer drain": (lambda rs: _config(rs).update(DEFT_DRAIN_SECONDS="60"), "DEFT_DRAIN_SECONDS 60"),
    "a misspelt variable": (lambda rs: _config(rs).update(DEFT_MAX_BATCHES="8"),
                            "DEFT_MAX_BATCHES is not a `deft serve` variable"),
    "a listener on another port": (lambda rs: _container(rs)["env"][0].update(value="0.0.0.0:50052"),
                                   "DEFT_LISTEN=0.0.0.0:50052"),
    "root": (lambda rs: _pod_spec(rs)["securityContext"].update(runAsUser=0), "the image's USER is 10001"),
    "a writable root filesystem": (lambda rs: _container(rs)["securityContext"].update(readOnlyRootFilesystem=False),
                                   "readOnlyRootFilesystem"),
    "no memory limit": (lambda rs: _container(rs)["resources"]["limits"].pop("memory"),
                        "resources.limits.memory missing"),
    "half a CPU": (lambda rs: _container(rs)["resources"]["limits"].update(cpu="1500m"), "use whole CPUs"),
    "more threads than CPUs": (lambda rs: _config(rs).update(DEFT_INTRA_THREADS="8"), "DEFT_INTRA_THREADS=8 exceeds"),
    "a replicas field": (lambda rs: _deployment(rs)["spec"].update(replicas=3), "the HPA owns the count"),
    "a Service selecting nothing": (lambda rs: _kind(rs, "Service")["spec"].update(selector={"app": "other"}),
                                    "does not select the pods"),
    "a PDB letting every pod go": (lambda rs: _kind(rs, "PodDisruptionBudget")["spec"].update(maxUnavailable=2),
                                   "lets every pod go"),
    "a GPU on the CPU overlay": (lambda rs: _container(rs)["resources"]["limits"].update({"nvidia.com/gpu": "1"}),
                                 "GPU settings outside the gpu overlay"),
    "no scrape annotation": (lambda rs: _deployment(rs)["spec"]["template"]["metadata"]["annotations"]
                             .pop("prometheus.io/scrape"), "prometheus.io/scrape"),
}


@pytest.mark.parametrize("what", sorted(BREAKAGES))
def test_the_validator_catches(what):
    breaks, message = BREAKAGES[what]
    rs = kustomize.build(TARGETS["cpu"])
    assert not validate.schema_errors(rs) and not validate.policy_errors("cpu", rs)
    broken = copy.deepcopy(rs)
    breaks(broken)
    errs = validate.schema_errors(broken) + validate.policy_errors("cpu", broken)
    assert any(message in e for e in errs), errs


def test_the_gpu_overlay_needs_a_gpu_and_cuda():
    rs = kustomize.build(TARGETS["gpu"])
    assert not validate.policy_errors("gpu", rs)
    c = _container(rs)
    assert c["resources"]["limits"]["nvidia.com/gpu"] == "1" and _config(rs)["DEFT_CUDA"] == "true"
    no_gpu = copy.deepcopy(rs)
    _container(no_gpu)["resources"]["limits"].pop("nvidia.com/gpu")
    _config(no_gpu).pop("DEFT_CUDA")
    errs = validate.policy_errors("gpu", no_gpu)
    assert any("no nvidia.com/gpu" in e for e in errs) and any("DEFT_CUDA" in e for e in errs)


def test_overlays_change_only_what_they_say():
    cpu, gpu = (kustomize.build(TARGETS[n]) for n in ("cpu", "gpu"))
    assert _container(cpu)["image"] == "registry.example.com/robotics/deft:0.1.0"
    assert _container(gpu)["image"] == "registry.example.com/robotics/deft:0.1.0-cuda"
    # Both reference their own generated ConfigMap (the hash changes with the data).
    for rs in (cpu, gpu):
        cm = next(r for r in rs if r["kind"] == "ConfigMap")["metadata"]["name"]
        assert _container(rs)["envFrom"][0]["configMapRef"]["name"] == cm and cm.startswith("deft-config-")
    assert _config(gpu)["DEFT_MAX_BATCH"] == "256" and _config(cpu)["DEFT_MAX_BATCH"] == "64"
    assert next(r for r in gpu if r["kind"] == "HorizontalPodAutoscaler")["spec"]["maxReplicas"] == 4


def _store(rs):
    return next(r for r in rs if r["kind"] == "StatefulSet")


def _store_args(rs):
    return _store(rs)["spec"]["template"]["spec"]["containers"][0]["args"]


def _env(rs, name):
    return next(e for e in _container(rs)["env"] if e["name"] == name)


def _literal_url(rs, url):
    e = _env(rs, "DEFT_SCENE_STORE_URL")
    e.pop("valueFrom")
    e["value"] = url


def _drop_arg(args, flag):
    i = args.index(flag)
    del args[i:i + 2]


STORE_BREAKAGES = {
    "no fsync per write": (lambda rs: _drop_arg(_store_args(rs), "--appendfsync"), "appendfsync always"),
    "two Redis primaries": (lambda rs: _store(rs)["spec"].update(replicas=2), "one primary"),
    "a password in the URL": (lambda rs: _literal_url(rs, "redis://:hunter2@deft-redis:6379"), "without credentials"),
    "the password file not mounted": (lambda rs: _container(rs)["volumeMounts"].clear(),
                                      "DEFT_SCENE_STORE_PASSWORD_FILE"),
    "no password for Redis": (lambda rs: _drop_arg(_store_args(rs), "--requirepass"), "--requirepass"),
    "the store forgotten": (lambda rs: _container(rs)["env"].remove(_env(rs, "DEFT_SCENE_STORE")),
                            "DEFT_SCENE_STORE is not redis"),
    "no data volume": (lambda rs: _store(rs)["spec"].pop("volumeClaimTemplates"), "persistent volume claim"),
}


@pytest.mark.parametrize("what", sorted(STORE_BREAKAGES))
def test_the_validator_catches_a_broken_scene_store(what):
    breaks, message = STORE_BREAKAGES[what]
    rs = kustomize.build(TARGETS["redis"])
    assert not validate.schema_errors(rs) and not validate.policy_errors("redis", rs)
    broken = copy.deepcopy(rs)
    breaks(broken)
    errs = validate.policy_errors("redis", broken)
    assert any(message in e for e in errs), errs


def test_the_store_overlays_share_one_secret_and_the_external_one_runs_no_redis():
    inside, outside = (kustomize.build(TARGETS[n]) for n in ("redis", "redis-external"))
    assert not any(r["kind"] == "StatefulSet" for r in outside)
    assert not validate.policy_errors("redis-external", outside)
    for rs in (inside, outside):
        assert _env(rs, "DEFT_SCENE_STORE")["value"] == "redis"
        assert _env(rs, "DEFT_SCENE_STORE_URL")["valueFrom"]["secretKeyRef"]["name"] == "deft-scene-store"
    # The CPU overlay keeps the default (memory) store and nothing of the shared one.
    cpu = kustomize.build(TARGETS["cpu"])
    assert not any(e["name"].startswith("DEFT_SCENE_STORE") for e in _container(cpu)["env"])
