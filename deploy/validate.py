#!/usr/bin/env python3
"""Validate the Kubernetes manifests without a cluster.

For the base and every overlay under deploy/k8s/overlays/:
1. render it (deploy/kustomize.py; `kubectl kustomize` gives the same, see deploy/tests);
2. check every resource against the Kubernetes OpenAPI schemas of the oldest and newest versions we
   support (kubernetes-validate, strict: unknown fields are errors);
3. check what the schemas cannot: that the pieces agree with each other and with the service —
   probes are native gRPC on the gRPC port, DEFT_LISTEN / DEFT_METRICS_LISTEN match the container
   ports and the scrape annotations, every DEFT_* variable is a real `deft serve` flag
   (crates/service/src/config.rs), the termination grace covers preStop + DEFT_DRAIN_SECONDS, the liveness
   probe outlasts the drain, selectors match the pod labels, the HPA targets the Deployment and the PDB
   leaves a pod up, the pod runs as the image's non-root user (Dockerfile USER), resources are set,
   and the GPU overlay asks for a GPU and turns DEFT_CUDA on (the CPU one does neither); the shared
   scene store overlays (`redis`, `redis-external`) run `--scene-store redis` with the URL from a Secret
   or literal without credentials, the password a file of a mounted Secret, and the Redis StatefulSet,
   when rendered, keeps acknowledged writes (append-only, fsync always), takes its password from the
   same Secret, runs one pod (one primary: the compare-and-set of a write is that primary's) on a
   volume, behind a Service.

  python deploy/validate.py            # every overlay; exit 1 with the problems listed
  python deploy/validate.py --print    # also print the rendered manifests
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import kubernetes_validate
import yaml

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))
import kustomize  # noqa: E402

K8S_VERSIONS = ["1.29.0", "1.37.0"]  # oldest supported (native gRPC probes GA since 1.27) and newest
PLANNER_SERVICE = "deft.v1.Planner"


def targets() -> dict[str, Path]:
    out = {"base": HERE / "k8s" / "base"}
    for d in sorted((HERE / "k8s" / "overlays").iterdir()):
        if (d / "kustomization.yaml").exists():
            out[d.name] = d
    return out


SERVE_CONFIG = [REPO / "crates" / "service" / "src" / "config.rs",
                REPO / "crates" / "service" / "src" / "scenes" / "config.rs"]
# The variables a pod may take from a Secret (everything else is a literal or the ConfigMap's).
SECRET_ENV = {"DEFT_SCENE_STORE_URL"}
STORE_SECRET_MOUNT_HINT = "a Secret volume mounted read-only"


def serve_env_vars() -> set[str]:
    """The DEFT_* variables `deft serve` reads (clap `env = "..."` in its configuration)."""
    src = "".join(p.read_text() for p in SERVE_CONFIG)
    names = set(re.findall(r'env\s*=\s*"(DEFT_[A-Z0-9_]+)"', src))
    if not names:
        raise RuntimeError(f"no DEFT_* variables found in {', '.join(map(str, SERVE_CONFIG))}")
    return names


def image_user() -> tuple[int, int]:
    m = re.search(r"^USER\s+(\d+):(\d+)\s*$", (REPO / "Dockerfile").read_text(), re.M)
    if not m:
        raise RuntimeError("Dockerfile: no numeric USER uid:gid")
    return int(m.group(1)), int(m.group(2))


def schema_errors(resources: list[dict]) -> list[str]:
    errs = []
    for r in resources:
        for v in K8S_VERSIONS:
            try:
                kubernetes_validate.validate(r, v, strict=True)
            except kubernetes_validate.ValidationError as e:
                where = "/".join(str(p) for p in e.path)
                errs.append(f"{r['kind']}/{r['metadata']['name']} (k8s {v}): {e.message} at {where}")
            except (kubernetes_validate.SchemaNotFoundError, kubernetes_validate.InvalidSchemaError) as e:
                errs.append(f"{r['kind']}/{r['metadata']['name']} (k8s {v}): no schema: {e}")
    return errs


def _port(addr: str) -> int | None:
    m = re.fullmatch(r".*:(\d+)", addr or "")
    return int(m.group(1)) if m else None


def _quantity(q) -> float:
    """CPU in cores or memory in bytes from a Kubernetes quantity."""
    s = str(q)
    units = {"m": 1e-3, "Ki": 2**10, "Mi": 2**20, "Gi": 2**30, "Ti": 2**40, "k": 1e3, "M": 1e6, "G": 1e9}
    for u, f in sorted(units.items(), key=lambda kv: -len(kv[0])):
        if s.endswith(u):
            return float(s[: -len(u)]) * f
    return float(s)


def policy_errors(name: str, resources: list[dict]) -> list[str]:
    errs: list[str] = []

    def need(cond, msg):
        if not cond:
            errs.append(msg)

    by_kind: dict[str, list[dict]] = {}
    for r in resources:
        by_kind.setdefault(r["kind"], []).append(r)
    deps = by_kind.get("Deployment", [])
    need(len(deps) == 1, f"one Deployment expected, found {len(deps)}")
    if not deps:
        return errs
    dep = deps[0]
    pod = dep["spec"]["template"]
    spec = pod["spec"]
    labels = pod["metadata"].get("labels", {})
    selects = lambda sel: bool(sel) and all(labels.get(k) == v for k, v in sel.items())  # noqa: E731
    need(selects(dep["spec"]["selector"].get("matchLabels")), "Deployment selector does not match its pod labels")
    need("replicas" not in dep["spec"], "Deployment sets replicas: the HPA owns the count")
    cs = [c for c in spec["containers"] if c["name"] == "deft"]
    need(len(cs) == 1, "no container named deft")
    if not cs:
        return errs
    c = cs[0]
    configmaps = {r["metadata"]["name"]: r.get("data", {}) for r in by_kind.get("ConfigMap", [])}
    env: dict[str, str] = {}
    for ef in c.get("envFrom", []):
        ref = ef.get("configMapRef", {}).get("name")
        need(ref in configmaps, f"envFrom names ConfigMap {ref}, which is not rendered")
        env.update(configmaps.get(ref, {}))
    secret_env: dict[str, dict] = {}
    for e in c.get("env", []):
        ref = e.get("valueFrom", {}).get("secretKeyRef")
        if e["name"] in SECRET_ENV and ref:
            secret_env[e["name"]] = ref
            env[e["name"]] = ""
            continue
        need("value" in e, f"env {e['name']}: only literal values are expected")
        env[e["name"]] = e.get("value", "")
    known = serve_env_vars()
    for k in env:
        if k.startswith("DEFT_"):
            need(k in known, f"{k} is not a `deft serve` variable (known: {', '.join(sorted(known))})")
    ports = {p["name"]: p["containerPort"] for p in c.get("ports", [])}
    need(set(ports) >= {"grpc", "metrics"}, f"container ports grpc and metrics expected, have {sorted(ports)}")
    grpc_port = ports.get("grpc")
    need(_port(env.get("DEFT_LISTEN", "")) == grpc_port,
         f"DEFT_LISTEN={env.get('DEFT_LISTEN')} is not the grpc port {grpc_port}")
    need(_port(env.get("DEFT_METRICS_LISTEN", "")) == ports.get("metrics"),
         f"DEFT_METRICS_LISTEN={env.get('DEFT_METRICS_LISTEN')} is not the metrics port {ports.get('metrics')}")
    ann = pod["metadata"].get("annotations", {})
    need(ann.get("prometheus.io/scrape") == "true", "pod annotation prometheus.io/scrape is not \"true\"")
    need(ann.get("prometheus.io/port") == str(ports.get("metrics")), "prometheus.io/port is not the metrics port")
    for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
        p = c.get(probe)
        need(p is not None, f"{probe} missing")
        if p is None:
            continue
        need("grpc" in p, f"{probe} is not a native gRPC probe")
        need(p.get("grpc", {}).get("port") == grpc_port, f"{probe} port is not the grpc port {grpc_port}")
        if probe != "livenessProbe":
            need(p.get("grpc", {}).get("service") == PLANNER_SERVICE, f"{probe} should ask for {PLANNER_SERVICE}")
    drain = float(env.get("DEFT_DRAIN_SECONDS", "20"))  # the flag's default
    pre = c.get("lifecycle", {}).get("preStop", {})
    pre_sleep = 0.0
    if "exec" in pre and pre["exec"].get("command", [])[:1] == ["sleep"]:
        pre_sleep = float(pre["exec"]["command"][1])
    elif "sleep" in pre:
        pre_sleep = float(pre["sleep"]["seconds"])
    grace = spec.get("terminationGracePeriodSeconds", 30)
    need(grace >= pre_sleep + drain + 1,
         f"terminationGracePeriodSeconds {grace} < preStop {pre_sleep:g} s + DEFT_DRAIN_SECONDS {drain:g} s + 1")
    live = c.get("livenessProbe", {})
    need(live.get("periodSeconds", 10) * live.get("failureThreshold", 3) >= drain,
         "the liveness probe would restart a pod before its drain ends (NOT_SERVING while draining)")
    start = c.get("startupProbe", {})
    need(start.get("periodSeconds", 10) * start.get("failureThreshold", 3) >= 60,
         "the startup probe allows less than 60 s for loading and warming up the model")
    uid, gid = image_user()
    psc, csc = spec.get("securityContext", {}), c.get("securityContext", {})
    need(psc.get("runAsNonRoot") is True, "pod securityContext.runAsNonRoot is not true")
    need(psc.get("runAsUser") == uid and psc.get("runAsGroup") == gid,
         f"pod runs as {psc.get('runAsUser')}:{psc.get('runAsGroup')}, the image's USER is {uid}:{gid}")
    need(csc.get("allowPrivilegeEscalation") is False, "allowPrivilegeEscalation is not false")
    need(csc.get("readOnlyRootFilesystem") is True, "readOnlyRootFilesystem is not true")
    need("ALL" in csc.get("capabilities", {}).get("drop", []), "capabilities are not all dropped")
    res = c.get("resources", {})
    for kind in ("requests", "limits"):
        for what in ("cpu", "memory"):
            need(what in res.get(kind, {}), f"resources.{kind}.{what} missing")
    if "cpu" in res.get("limits", {}):
        cpu = _quantity(res["limits"]["cpu"])
        need(cpu == int(cpu), f"CPU limit {res['limits']['cpu']}: use whole CPUs (the engine uses one thread per CPU)")
        threads = int(env.get("DEFT_INTRA_THREADS", "0"))
        need(threads <= cpu, f"DEFT_INTRA_THREADS={threads} exceeds the CPU limit {cpu:g}")
    if "memory" in res.get("requests", {}) and "memory" in res.get("limits", {}):
        need(_quantity(res["limits"]["memory"]) >= _quantity(res["requests"]["memory"]),
             "memory limit below its request")
        need(_quantity(res["requests"]["memory"]) >= 128 * 2**20,
             "memory request below 128Mi (measured RSS is ~50 MiB)")
    gpus = int(res.get("limits", {}).get("nvidia.com/gpu", 0))
    cuda = env.get("DEFT_CUDA", "false").lower() in ("true", "1", "yes", "on")
    if name == "gpu":
        need(gpus >= 1, "the GPU overlay asks for no nvidia.com/gpu")
        need(cuda, "the GPU overlay does not set DEFT_CUDA=true")
        need(c.get("image", "").endswith("-cuda"), f"the GPU overlay's image {c.get('image')} is not a -cuda tag")
        need(any(t.get("key") == "nvidia.com/gpu" for t in spec.get("tolerations", [])),
             "no toleration for nvidia.com/gpu taints")
        need(bool(spec.get("nodeSelector") or spec.get("affinity")), "no node selection for GPU nodes")
    else:
        need(gpus == 0 and not cuda, f"{name}: GPU settings outside the gpu overlay")
    if name != "base":
        need("/" in c.get("image", "") and ":" in c.get("image", "").rsplit("/", 1)[-1],
             f"image {c.get('image')!r} is not a registry reference with a tag")
    errs += scene_store_errors(name, by_kind, spec, c, env, secret_env)
    store_labels = [s["spec"]["template"]["metadata"].get("labels", {}) for s in by_kind.get("StatefulSet", [])]
    for svc in by_kind.get("Service", []):
        sel = svc["spec"].get("selector")
        if sel and any(all(lb.get(k) == v for k, v in sel.items()) for lb in store_labels):
            continue  # the scene store's Service (scene_store_errors checks it)
        need(selects(sel), f"Service {svc['metadata']['name']} does not select the pods")
        for sp in svc["spec"]["ports"]:
            t = sp.get("targetPort")
            need(t in ports or t in ports.values(),
                 f"Service {svc['metadata']['name']} targets port {t}, not a container port")
    headless = [s for s in by_kind.get("Service", []) if s["spec"].get("clusterIP") == "None"]
    need(len(headless) == 1, "one headless Service (clusterIP: None) expected for client-side balancing")
    for s in headless:
        need(not s["spec"].get("publishNotReadyAddresses"), "the headless Service publishes pods that are not ready")
    hpas = by_kind.get("HorizontalPodAutoscaler", [])
    need(len(hpas) == 1, "one HorizontalPodAutoscaler expected")
    for h in hpas:
        ref = h["spec"]["scaleTargetRef"]
        need(ref["kind"] == "Deployment" and ref["name"] == dep["metadata"]["name"],
             "the HPA does not scale the Deployment")
        need(any(m.get("resource", {}).get("name") == "cpu" for m in h["spec"].get("metrics", [])),
             "the HPA does not scale on CPU")
        need(h["spec"].get("minReplicas", 1) >= 2, "HPA minReplicas below 2: one pod's restart is an outage")
        need(h["spec"]["maxReplicas"] >= h["spec"].get("minReplicas", 1), "HPA maxReplicas below minReplicas")
    pdbs = by_kind.get("PodDisruptionBudget", [])
    need(len(pdbs) == 1, "one PodDisruptionBudget expected")
    for p in pdbs:
        need(selects(p["spec"]["selector"].get("matchLabels")), "the PDB does not select the pods")
        if hpas and "maxUnavailable" in p["spec"]:
            need(int(p["spec"]["maxUnavailable"]) < hpas[0]["spec"].get("minReplicas", 1), "the PDB lets every pod go")
    for r in resources:
        ns = r["metadata"].get("namespace")
        need(name == "base" or ns, f"{r['kind']}/{r['metadata']['name']} has no namespace")
    return errs


def _flag(args: list[str], flag: str) -> str | None:
    """The value after `flag` in a container's args (None: not given)."""
    for i, a in enumerate(args[:-1]):
        if a == flag:
            return str(args[i + 1])
    return None


def _mounted_secret(spec: dict, c: dict, path: str) -> str | None:
    """The Secret whose read-only volume mount holds `path`, or None."""
    secrets = {v["name"]: v["secret"].get("secretName") for v in spec.get("volumes", []) if "secret" in v}
    for m in c.get("volumeMounts", []):
        if m["name"] in secrets and m.get("readOnly") and path.startswith(m["mountPath"].rstrip("/") + "/"):
            return secrets[m["name"]]
    return None


def scene_store_errors(name: str, by_kind: dict, spec: dict, c: dict, env: dict, secret_env: dict) -> list[str]:
    """The shared scene store's wiring (`--scene-store redis`) and, when rendered, its StatefulSet."""
    errs: list[str] = []

    def need(cond, msg):
        if not cond:
            errs.append(msg)

    shared = env.get("DEFT_SCENE_STORE") == "redis"
    stores = by_kind.get("StatefulSet", [])
    if "redis" in name:
        need(shared, f"{name}: DEFT_SCENE_STORE is not redis")
    if not shared:
        need(not stores, f"{name}: a scene store StatefulSet but DEFT_SCENE_STORE is not redis")
        for k in ("DEFT_SCENE_STORE_URL", "DEFT_SCENE_STORE_PASSWORD_FILE", "DEFT_SCENE_STORE_CA"):
            need(k not in env, f"{k} is set but DEFT_SCENE_STORE is not redis")
        return errs
    need("DEFT_SCENE_DIR" not in env, "DEFT_SCENE_DIR does not go with the shared store")
    url = env.get("DEFT_SCENE_STORE_URL")
    need(url is not None, "DEFT_SCENE_STORE=redis without DEFT_SCENE_STORE_URL")
    ref = secret_env.get("DEFT_SCENE_STORE_URL")
    if url:
        need(re.match(r"rediss?://[^@/]+(/\d+)?$", url) is not None,
             f"DEFT_SCENE_STORE_URL={url}: not redis[s]://host:port[/db] without credentials")
    pw = env.get("DEFT_SCENE_STORE_PASSWORD_FILE")
    need(pw is not None, "the scene store has no password (DEFT_SCENE_STORE_PASSWORD_FILE)")
    secret = _mounted_secret(spec, c, pw) if pw else None
    if pw:
        need(secret is not None, f"DEFT_SCENE_STORE_PASSWORD_FILE={pw} is not in {STORE_SECRET_MOUNT_HINT}")
    if ref and secret:
        need(ref.get("name") == secret,
             f"the store's URL comes from Secret {ref.get('name')}, its password from {secret}")
    ca = env.get("DEFT_SCENE_STORE_CA")
    if ca:
        need(_mounted_secret(spec, c, ca) is not None, f"DEFT_SCENE_STORE_CA={ca} is not in {STORE_SECRET_MOUNT_HINT}")
    need(len(stores) <= 1, f"{len(stores)} scene store StatefulSets, one expected")
    for st in stores:
        sname = st["metadata"]["name"]
        need(st["spec"].get("replicas", 1) == 1,
             f"StatefulSet {sname}: {st['spec'].get('replicas')} replicas (one primary holds the versions)")
        pod = st["spec"]["template"]
        rc = pod["spec"]["containers"][0]
        args = [str(a) for a in rc.get("args", [])]
        need(_flag(args, "--appendonly") == "yes" and _flag(args, "--appendfsync") == "always",
             f"StatefulSet {sname}: not --appendonly yes --appendfsync always (an acknowledged PutScene could be lost)")
        pw_var = re.fullmatch(r"\$\((\w+)\)", _flag(args, "--requirepass") or "")
        src = next((e.get("valueFrom", {}).get("secretKeyRef", {}) for e in rc.get("env", [])
                    if pw_var and e["name"] == pw_var.group(1)), {})
        need(bool(pw_var) and src.get("name") == secret,
             f"StatefulSet {sname}: --requirepass is not taken from the Secret the pods mount ({secret})")
        claims = {t["metadata"]["name"] for t in st["spec"].get("volumeClaimTemplates", [])}
        data = _flag(args, "--dir")
        need(any(m["name"] in claims and m["mountPath"] == data for m in rc.get("volumeMounts", [])),
             f"StatefulSet {sname}: --dir {data} is not a persistent volume claim")
        need(pod["spec"].get("securityContext", {}).get("runAsNonRoot") is True,
             f"StatefulSet {sname}: runAsNonRoot is not true")
        for kind in ("requests", "limits"):
            for what in ("cpu", "memory"):
                need(what in rc.get("resources", {}).get(kind, {}),
                     f"StatefulSet {sname}: resources.{kind}.{what} missing")
        labels = pod["metadata"].get("labels", {})
        svcs = [s for s in by_kind.get("Service", [])
                if s["spec"].get("selector") and all(labels.get(k) == v for k, v in s["spec"]["selector"].items())]
        need(any(p.get("port") == 6379 for s in svcs for p in s["spec"]["ports"]),
             f"StatefulSet {sname}: no Service on port 6379 selects it")
        need(st["spec"].get("serviceName") in {s["metadata"]["name"] for s in svcs},
             f"StatefulSet {sname}: serviceName is not its Service")
    return errs


def validate(name: str, path: Path) -> tuple[list[dict], list[str]]:
    resources = kustomize.build(path)
    return resources, schema_errors(resources) + policy_errors(name, resources)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--print", action="store_true", help="print the rendered manifests")
    a = ap.parse_args(argv)
    failed = 0
    for name, path in targets().items():
        try:
            resources, errs = validate(name, path)
        except (kustomize.KustomizeError, OSError, yaml.YAMLError, KeyError) as e:
            resources, errs = [], [f"cannot render: {e!r}"]
        kinds = ", ".join(f"{r['kind']}/{r['metadata']['name']}" for r in resources)
        print(f"{name}: {len(resources)} resources ({kinds}) against Kubernetes {', '.join(K8S_VERSIONS)}: "
              f"{'ok' if not errs else f'{len(errs)} problem(s)'}")
        for e in errs:
            print(f"  - {e}")
        if a.print:
            print(yaml.safe_dump_all(resources, sort_keys=True))
        failed += bool(errs)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
