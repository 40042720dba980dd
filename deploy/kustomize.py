#!/usr/bin/env python3
"""Render a kustomization without the kustomize binary: the subset deploy/k8s uses, deterministically.

Supported (refused otherwise, so that nothing is silently ignored):
  resources         files and folders with a kustomization.yaml (built recursively)
  namespace         set on every namespaced resource
  images            name -> newName / newTag / digest, in pod templates' containers and initContainers
  configMapGenerator  literals (and envs files); `behavior: create | merge | replace`; the name gets
                    kustomize's content hash suffix, and references to it (envFrom, env valueFrom,
                    volumes) are renamed
  patches           `path:` strategic-merge patches, their target named by the patch's kind and name;
                    lists merged by their Kubernetes merge key (containers/env/volumes by name, ports by
                    containerPort or port, volumeMounts by mountPath), other lists replaced
Output order: kustomize's legacy order (by kind, then name). `deploy/tests/test_manifests.py` checks that
this renders exactly what `kubectl kustomize` (kustomize v5) renders, wherever kubectl is installed.

  python deploy/kustomize.py deploy/k8s/overlays/cpu > cpu.yaml
"""

from __future__ import annotations

import copy
import hashlib
import json
import sys
from pathlib import Path

import yaml

KNOWN_FIELDS = {"apiVersion", "kind", "resources", "namespace", "images", "configMapGenerator", "patches",
                "generatorOptions"}

# kustomize's legacy sort order (api/resid, kustomize v5), then everything else by kind.
ORDER_FIRST = ["Namespace", "ResourceQuota", "StorageClass", "CustomResourceDefinition", "ServiceAccount",
               "PodSecurityPolicy", "Role", "ClusterRole", "RoleBinding", "ClusterRoleBinding", "ConfigMap",
               "Secret", "Endpoints", "Service", "LimitRange", "PriorityClass", "PersistentVolume",
               "PersistentVolumeClaim", "Deployment", "StatefulSet", "CronJob", "PodDisruptionBudget"]
ORDER_LAST = ["MutatingWebhookConfiguration", "ValidatingWebhookConfiguration"]
CLUSTER_SCOPED = {"Namespace", "ClusterRole", "ClusterRoleBinding", "CustomResourceDefinition",
                  "StorageClass", "PersistentVolume", "PriorityClass", "PodSecurityPolicy",
                  "MutatingWebhookConfiguration", "ValidatingWebhookConfiguration"}

# Strategic-merge keys of the lists the manifests patch (k8s.io/api patchMergeKey tags).
MERGE_KEYS = {"containers": "name", "initContainers": "name", "env": "name", "volumes": "name",
              "volumeMounts": "mountPath", "imagePullSecrets": "name", "envFrom": None,
              "tolerations": None, "args": None, "command": None}

GENERATED = "__kustomize_generated"  # bookkeeping key on generated ConfigMaps until the final build


class KustomizeError(Exception):
    pass


def _load_docs(path: Path) -> list[dict]:
    docs = [d for d in yaml.safe_load_all(path.read_text()) if d]
    for d in docs:
        if not isinstance(d, dict) or "kind" not in d or "apiVersion" not in d:
            raise KustomizeError(f"{path}: every document needs apiVersion and kind")
    return docs


def _key(r: dict) -> tuple[str, str]:
    return r["kind"], r["metadata"]["name"]


def merge_patch(base, patch, key: str | None = None):
    """Strategic merge of `patch` into `base` (returns a new value)."""
    if isinstance(base, dict) and isinstance(patch, dict):
        out = copy.deepcopy(base)
        for k, v in patch.items():
            if v is None:
                out.pop(k, None)
            elif k in out:
                out[k] = merge_patch(out[k], v, k)
            else:
                out[k] = copy.deepcopy(v)
        return out
    if isinstance(base, list) and isinstance(patch, list):
        mk = MERGE_KEYS.get(key, "__unknown__")
        if key == "ports":
            items = base + patch
            mk = "containerPort" if all("containerPort" in i for i in items) else "port"
        if mk in (None, "__unknown__") or not all(isinstance(i, dict) and mk in i for i in base + patch):
            return copy.deepcopy(patch)  # no merge key: the patch's list replaces the base's
        # As `kubectl kustomize` orders them: the patch's items (merged into the base's of the same key)
        # in the patch's order, then the base's items the patch does not name.
        by_key = {i[mk]: i for i in base}
        named = {i[mk] for i in patch}
        out = [merge_patch(by_key[i[mk]], i) if i[mk] in by_key else copy.deepcopy(i) for i in patch]
        return out + [copy.deepcopy(i) for i in base if i[mk] not in named]
    return copy.deepcopy(patch)


def _configmap_hash(data: dict[str, str]) -> str:
    """kustomize's name suffix: sha256 of the Go JSON encoding of {kind, name, data}, its first 10 hex
    digits with 0, 1, 3, a, e replaced by g, h, k, m, t (api/hasher). kustomize v5 looks the name up as
    one field called "metadata/name", which no resource has, so the name it hashes is always ""."""
    enc = json.dumps({"data": data, "kind": "ConfigMap", "name": ""}, sort_keys=True,
                     separators=(",", ":"), ensure_ascii=False)
    enc = enc.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")
    h = hashlib.sha256(enc.encode()).hexdigest()[:10]
    return h.translate(str.maketrans("013ae", "ghkmt"))


def _generator_data(gen: dict, root: Path) -> dict[str, str]:
    data: dict[str, str] = {}
    for lit in gen.get("literals", []):
        k, eq, v = lit.partition("=")
        if not eq:
            raise KustomizeError(f"configMapGenerator {gen.get('name')}: literal {lit!r} is not KEY=VALUE")
        if len(v) >= 2 and v[0] == v[-1] and v[0] in "\"'":
            v = v[1:-1]
        data[k] = v
    for env in gen.get("envs", []):
        for line in (root / env).read_text().splitlines():
            line = line.strip()
            if line and not line.startswith("#"):
                k, _, v = line.partition("=")
                data[k] = v
    unknown = set(gen) - {"name", "literals", "envs", "behavior"}
    if unknown:
        raise KustomizeError(f"configMapGenerator {gen.get('name')}: unsupported fields {sorted(unknown)}")
    return data


def _containers(r: dict) -> list[dict]:
    spec = r.get("spec", {})
    pod = spec.get("template", {}).get("spec", spec if r["kind"] == "Pod" else {})
    if r["kind"] == "CronJob":
        pod = spec.get("jobTemplate", {}).get("spec", {}).get("template", {}).get("spec", {})
    return pod.get("containers", []) + pod.get("initContainers", [])


def _set_image(c: dict, images: list[dict]) -> None:
    image = c.get("image", "")
    name = image.split("@")[0]
    tail = name.rsplit("/", 1)[-1]
    if ":" in tail:
        name = name[: len(name) - len(tail) + tail.index(":")]
    for img in images:
        if img["name"] != name:
            continue
        new = img.get("newName", name)
        if "digest" in img:
            c["image"] = f"{new}@{img['digest']}"
        elif "newTag" in img:
            c["image"] = f"{new}:{img['newTag']}"
        else:
            c["image"] = new + image[len(name):]
        return


def build(path: str | Path, _top: bool = True) -> list[dict]:
    root = Path(path)
    kfile = root / "kustomization.yaml"
    if not kfile.exists():
        raise KustomizeError(f"{root}: no kustomization.yaml")
    k = yaml.safe_load(kfile.read_text()) or {}
    unknown = set(k) - KNOWN_FIELDS
    if unknown:
        raise KustomizeError(f"{kfile}: unsupported fields {sorted(unknown)}")
    if k.get("generatorOptions"):
        raise KustomizeError(f"{kfile}: generatorOptions are not supported")
    resources: list[dict] = []
    for res in k.get("resources", []):
        p = root / res
        docs = build(p, _top=False) if p.is_dir() else _load_docs(p)
        for d in docs:
            if any(_key(d) == _key(r) for r in resources):
                raise KustomizeError(f"{kfile}: {_key(d)} appears twice")
            resources.append(d)
    for gen in k.get("configMapGenerator", []):
        name = gen["name"]
        behavior = gen.get("behavior", "create")
        data = _generator_data(gen, root)
        existing = next((r for r in resources if r.get(GENERATED) == name), None)
        if behavior == "create":
            if existing:
                raise KustomizeError(f"{kfile}: ConfigMap {name} exists; use behavior: merge or replace")
            resources.append({"apiVersion": "v1", "kind": "ConfigMap", "metadata": {"name": name},
                              "data": data, GENERATED: name})
        elif behavior in ("merge", "replace"):
            if not existing:
                raise KustomizeError(f"{kfile}: ConfigMap {name} to {behavior} does not exist")
            existing["data"] = {**existing["data"], **data} if behavior == "merge" else data
        else:
            raise KustomizeError(f"{kfile}: behavior {behavior!r}")
    for patch in k.get("patches", []):
        if set(patch) != {"path"}:
            raise KustomizeError(f"{kfile}: only `patches: - path:` (strategic merge) is supported")
        for doc in _load_docs(root / patch["path"]):
            target = next((r for r in resources if _key(r) == _key(doc)), None)
            if target is None:
                raise KustomizeError(f"{root / patch['path']}: no {_key(doc)} to patch")
            merged = merge_patch(target, doc)
            target.clear()
            target.update(merged)
    if "namespace" in k:
        for r in resources:
            if r["kind"] not in CLUSTER_SCOPED:
                r["metadata"]["namespace"] = k["namespace"]
    for r in resources:
        for c in _containers(r):
            _set_image(c, k.get("images", []))
    if _top:
        _finish(resources)
    return resources


def _finish(resources: list[dict]) -> None:
    """Hash-suffix the generated ConfigMaps, rename their references, sort."""
    renames: dict[str, str] = {}
    for r in resources:
        if GENERATED in r:
            name = r.pop(GENERATED)
            r["metadata"]["name"] = f"{name}-{_configmap_hash(r['data'])}"
            renames[name] = r["metadata"]["name"]

    def ref(obj):
        if isinstance(obj, dict):
            for key in ("configMapRef", "configMapKeyRef", "configMap"):
                if isinstance(obj.get(key), dict) and obj[key].get("name") in renames:
                    obj[key]["name"] = renames[obj[key]["name"]]
            for v in obj.values():
                ref(v)
        elif isinstance(obj, list):
            for v in obj:
                ref(v)

    for r in resources:
        if r["kind"] != "ConfigMap":
            ref(r.get("spec"))

    def order(r):
        kind = r["kind"]
        if kind in ORDER_FIRST:
            rank = ORDER_FIRST.index(kind)
        elif kind in ORDER_LAST:
            rank = len(ORDER_FIRST) + 1 + ORDER_LAST.index(kind)
        else:
            rank = len(ORDER_FIRST)
        return (rank, r["apiVersion"] + "/" + kind if rank == len(ORDER_FIRST) else "",
                r["metadata"].get("namespace", ""), r["metadata"]["name"])

    resources.sort(key=order)


def render(path: str | Path) -> str:
    return yaml.safe_dump_all(build(path), sort_keys=True, default_flow_style=False)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    try:
        sys.stdout.write(render(sys.argv[1]))
    except (KustomizeError, OSError, yaml.YAMLError) as e:
        print(f"kustomize.py: {e}", file=sys.stderr)
        sys.exit(1)
