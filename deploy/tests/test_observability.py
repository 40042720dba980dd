"""Prometheus and Grafana files against the real service: every query of the dashboard and of the alerts
parses, names only metrics and labels that a real `deft serve` (started from the runtime tree) exports,
and — where Prometheus is installed — a real Prometheus scraping that server answers every dashboard
query and evaluates every alert without error."""

from __future__ import annotations

import json
import re
import shutil
import socket
import subprocess
import time
import urllib.parse
import urllib.request
from pathlib import Path

import promql_parser
import pytest
import yaml
from prometheus_client.parser import text_string_to_metric_families

import kustomize
import validate
from conftest import DEPLOY

DASHBOARD = DEPLOY / "grafana" / "deft-dashboard.json"
SCRAPE = DEPLOY / "prometheus" / "scrape-config.yaml"
ALERTS = DEPLOY / "prometheus" / "alerts.yaml"
PODMONITOR = DEPLOY / "prometheus" / "podmonitor.yaml"
# Labels that scraping adds (relabel_configs in scrape-config.yaml, job/instance) and `le` of buckets.
SCRAPE_LABELS = {"namespace", "pod", "node", "job", "instance"}


def dashboard_queries() -> list[tuple[str, str]]:
    d = json.loads(DASHBOARD.read_text())
    out = []
    for p in d["panels"]:
        for t in p.get("targets", []):
            out.append((p["title"], t["expr"]))
    for v in d["templating"]["list"]:
        if v["type"] == "query":
            q = v["query"]["query"] if isinstance(v["query"], dict) else v["query"]
            m = re.fullmatch(r"label_values\((.+),\s*(\w+)\)", q)
            assert m, f"variable {v['name']}: {q}"
            out.append((f"variable {v['name']}", m.group(1)))
    return out


def alert_queries() -> list[tuple[str, str]]:
    rules = yaml.safe_load(ALERTS.read_text())
    return [(r["alert"], r["expr"]) for g in rules["groups"] for r in g["rules"]]


def grafana_to_promql(expr: str, rate_interval: str = "1m") -> str:
    return (expr.replace("$__rate_interval", rate_interval).replace("$namespace", ".*").replace("$pod", ".*"))


def selectors(expr: str) -> list[tuple[str, set[str], set[str]]]:
    """(metric, label names in its matchers, label names the enclosing aggregations group by)."""
    found: list = []
    groupings: list[set[str]] = []

    def pre(node):
        if isinstance(node, promql_parser.AggregateExpr) and node.modifier is not None:
            groupings.append(set(node.modifier.labels))
        if isinstance(node, promql_parser.VectorSelector):
            grouped_by = set().union(*groupings) if groupings else set()
            found.append((node.name, {m.name for m in node.matchers.matchers}, grouped_by))
        return True

    def post(node):
        if isinstance(node, promql_parser.AggregateExpr) and node.modifier is not None:
            groupings.pop()
        return True

    promql_parser.walk(promql_parser.parse(grafana_to_promql(expr)), pre, post)
    return found


@pytest.fixture(scope="module")
def scraped(server, tree):
    """Sample name -> label names, from the server's /metrics after Plan and Validate traffic."""
    deft = str(Path(tree) / "bin" / "deft")
    for call in ("plan", "validate"):
        r = subprocess.run([deft, "loadgen", "--addr", server.grpc_addr, "--call", call, "-n", "10", "-c", "2"],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
    out: dict[str, set[str]] = {}
    for fam in text_string_to_metric_families(server.metrics()):
        for s in fam.samples:
            out.setdefault(s.name, set()).update(s.labels)
    return out


@pytest.mark.parametrize("where,expr", dashboard_queries() + alert_queries(), ids=lambda x: x[:40])
def test_every_query_uses_real_metrics_and_labels(scraped, where, expr):
    sels = selectors(expr)
    assert sels, f"{where}: no metric in {expr}"
    for name, matched, grouped in sels:
        assert name in scraped, f"{where}: {name} is not exported (have {sorted(scraped)})"
        have = scraped[name] | SCRAPE_LABELS
        assert matched <= have, f"{where}: {name} has no label {sorted(matched - have)}"
        assert grouped <= have, f"{where}: grouping by {sorted(grouped - have)}, which {name} lacks"


def test_the_dashboard_shows_what_operators_need():
    d = json.loads(DASHBOARD.read_text())
    exprs = [e for _, e in dashboard_queries()]
    text = "\n".join(exprs)
    for q in ("0.5", "0.95", "0.99"):
        assert f"histogram_quantile({q}, sum by (le) (rate(deft_request_duration_seconds_bucket" in text, q
    assert re.search(r"sum by \(method, code\) \(rate\(deft_requests_total", text)
    assert re.search(r"sum by \(planner, result\) \(rate\(deft_plans_total", text)
    for m in ("deft_batch_size_bucket", "deft_queue_depth", "deft_queue_wait_seconds_bucket",
              "deft_denoiser_run_seconds_bucket", "deft_ready"):
        assert m in text, m
    ids = [p["id"] for p in d["panels"]]
    assert len(ids) == len(set(ids)), "panel ids repeat"
    cells = set()
    for p in d["panels"]:
        g = p["gridPos"]
        assert g["x"] + g["w"] <= 24
        mine = {(x, y) for x in range(g["x"], g["x"] + g["w"]) for y in range(g["y"], g["y"] + g["h"])}
        assert not cells & mine, f"panel {p['title']} overlaps another"
        cells |= mine
    for p in d["panels"]:
        for t in p.get("targets", []):
            assert t["datasource"]["uid"] == "${datasource}"


def test_the_scrape_config_matches_the_pods():
    cfg = yaml.safe_load(SCRAPE.read_text())
    job = next(j for j in cfg["scrape_configs"] if j["job_name"] == "deft")
    rs = kustomize.build(validate.targets()["cpu"])
    dep = next(r for r in rs if r["kind"] == "Deployment")
    pod = dep["spec"]["template"]
    ports = {p["name"] for p in pod["spec"]["containers"][0]["ports"]}
    keep = {tuple(r["source_labels"]): r["regex"] for r in job["relabel_configs"] if r.get("action") == "keep"}
    labels, annotations = pod["metadata"]["labels"], pod["metadata"]["annotations"]
    assert keep[("__meta_kubernetes_pod_label_app_kubernetes_io_name",)] == labels["app.kubernetes.io/name"]
    assert keep[("__meta_kubernetes_pod_annotation_prometheus_io_scrape",)] == annotations["prometheus.io/scrape"]
    assert keep[("__meta_kubernetes_pod_container_port_name",)] in ports
    assert job["kubernetes_sd_configs"][0]["namespaces"]["names"] == [dep["metadata"]["namespace"]]
    targets = {r.get("target_label") for r in job["relabel_configs"]}
    assert {"namespace", "pod"} <= targets, "the dashboard filters by namespace and pod"
    pm = yaml.safe_load(PODMONITOR.read_text())
    assert pm["spec"]["selector"]["matchLabels"].items() <= pod["metadata"]["labels"].items()
    assert {e["port"] for e in pm["spec"]["podMetricsEndpoints"]} <= ports


def _promtool():
    p = shutil.which("promtool")
    if not p:
        pytest.skip("promtool is not installed (Debian package prometheus)")
    return p


def test_promtool_accepts_the_rules_and_the_scrape_job(tmp_path):
    promtool = _promtool()
    r = subprocess.run([promtool, "check", "rules", str(ALERTS)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    # Debian's Prometheus is built without Kubernetes discovery: check the job with a static target in
    # its place (relabelling, paths, intervals are what promtool checks here).
    cfg = yaml.safe_load(SCRAPE.read_text())
    for j in cfg["scrape_configs"]:
        assert j.pop("kubernetes_sd_configs")
        j["static_configs"] = [{"targets": ["127.0.0.1:9090"]}]
    cfg["rule_files"] = [str(ALERTS)]
    (tmp_path / "prometheus.yml").write_text(yaml.safe_dump(cfg))
    r = subprocess.run([promtool, "check", "config", str(tmp_path / "prometheus.yml")], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    broken = dict(cfg, scrape_configs=[dict(cfg["scrape_configs"][0], scrape_timeout="30s")])
    (tmp_path / "broken.yml").write_text(yaml.safe_dump(broken))
    r = subprocess.run([promtool, "check", "config", str(tmp_path / "broken.yml")], capture_output=True, text=True)
    assert r.returncode != 0, "promtool accepted a timeout longer than the interval: it checks nothing"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=10) as r:
        return json.loads(r.read())


def test_a_real_prometheus_answers_every_dashboard_query(server, tree, tmp_path):
    prom = shutil.which("prometheus")
    if not prom:
        pytest.skip("prometheus is not installed (Debian package prometheus)")
    cfg = {"global": {"scrape_interval": "1s", "evaluation_interval": "1s"},
           "rule_files": [str(ALERTS)],
           "scrape_configs": [{"job_name": "deft", "scrape_interval": "1s", "scrape_timeout": "1s",
                               "static_configs": [{"targets": [server.metrics_addr]}]}]}
    (tmp_path / "prometheus.yml").write_text(yaml.safe_dump(cfg))
    port = _free_port()
    api = f"http://127.0.0.1:{port}/api/v1"
    p = subprocess.Popen([prom, f"--config.file={tmp_path / 'prometheus.yml'}",
                          f"--storage.tsdb.path={tmp_path / 'data'}",
                          f"--web.listen-address=127.0.0.1:{port}", "--log.level=warn"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deft = str(Path(tree) / "bin" / "deft")
    load = None
    try:
        end = time.monotonic() + 30
        while True:
            try:
                if _get(f"{api}/query?query=up")["data"]["result"]:
                    break
            except OSError:
                pass
            assert p.poll() is None, p.stderr.read()
            assert time.monotonic() < end, "Prometheus never scraped"
            time.sleep(0.2)
        # Traffic through the queries: Plan calls at a steady rate for a while.
        load = subprocess.Popen([deft, "loadgen", "--addr", server.grpc_addr, "--call", "plan", "-z", "12s",
                                 "--rate", "40", "-c", "4"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(6)
        empty = []
        for where, expr in dashboard_queries():
            q = grafana_to_promql(expr, "5s")
            r = _get(f"{api}/query?" + urllib.parse.urlencode({"query": q}))
            assert r["status"] == "success", (where, q, r)
            if not r["data"]["result"]:
                empty.append(where)
        # Only the shares of outcomes that this traffic cannot produce may be empty.
        assert set(empty) <= {"Refused (RESOURCE_EXHAUSTED)", "No valid trajectory"}, empty
        rules = _get(f"{api}/rules")["data"]["groups"]
        health = {r["name"]: (r["health"], r.get("lastError", "")) for g in rules for r in g["rules"]}
        assert set(health) == {a for a, _ in alert_queries()}
        assert all(h == "ok" for h, _ in health.values()), health
        firing = _get(f"{api}/alerts")["data"]["alerts"]
        assert not [a for a in firing if a["labels"]["alertname"] == "DeftNoReadyPods"], "the server is SERVING"
    finally:
        if load is not None:
            load.kill()
            load.wait()
        p.terminate()
        p.wait(20)
