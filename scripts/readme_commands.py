#!/usr/bin/env python3
"""Run the command lines of the README and of the docs book on this checkout, so that a documented command that stops
working fails CI.

    .venv/bin/python scripts/readme_commands.py [--only NAME,...] [--list]

`.ci/run` runs it after `make test-ship` (whose release build the commands reuse). Each check below names a
documented command by its first words (and words it must contain); the script finds that command in the ```sh blocks
of README.md and of the book's pages (docs/**/*.md in the order of mkdocs.yml's nav, then the pages not in it; not
the specifications in docs/spec/ nor the generated reports under docs/results/*/), continuation lines joined, the
trailing comment and `[optional]` parts dropped, so the command run is the one the docs show, not a copy of it. The
first page (in that order) with a matching command wins. The cheap ones run as written; the long ones with small
sizes (`--quick` -> `--conditions 5 --pairs 4`, `--count 100000` -> `--count 200`, `-n 2000` -> `-n 40`, ...).
Outputs the README puts under runs/, data/, out/ or into problem.json, traj.json, report.json go under
target/readme-check/ instead, the service's ports 50051/9090 become free ones, and `deft` is target/release/deft. A
check whose command is gone from the README and the book fails too: change the check with the docs. The problem file
(`plan --problem`, `validate`) is the first ```json block after "The problem file".

The last line is `readme: N passed, N failed`; the exit status is 0 only when nothing failed."""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCRATCH = "target/readme-check"
OUTPUT_PREFIXES = ("runs/", "data/", "out/")
OUTPUT_FILES = {"problem.json", "traj.json", "report.json", "tol.json"}
# ONNX Runtime's own lines (ort forwards them through tracing, target ort::logging, span `ort`) below warn.
ORT_CHATTER = re.compile(r"\b(INFO|DEBUG|TRACE)\b.*(\bort::|\bort\{)")


@dataclass
class Check:
    name: str
    start: list[str]                      # the README command's first words
    contains: list[str] = field(default_factory=list)  # words it must contain (to tell two apart)
    sizes: dict[str, list[str]] = field(default_factory=dict)  # a word -> the words that replace it
    values: dict[str, str] = field(default_factory=dict)       # a flag -> its new value
    append: list[str] = field(default_factory=list)
    exit_codes: tuple[int, ...] = (0,)
    mode: str = "run"                     # run | background | until (retry until exit 0) | stop
    env: dict[str, str] = field(default_factory=dict)
    expect_file: str | None = None        # a file (README path, before the rewrite) that must exist after
    expect_stdout: str | None = None      # text the output must contain
    needs: str | None = None              # a program that must be installed, else the check is skipped
    timeout: float = 300.0


CHECKS = [
    Check("fk", ["cargo", "run", "--release", "--", "fk"], expect_stdout="tcp"),
    Check("plan --problem", ["cargo", "run", "--release", "--", "plan", "--problem"], expect_file="traj.json"),
    Check("validate", ["cargo", "run", "--release", "--", "validate", "--trajectory"], expect_stdout='"valid"'),
    Check("deft validate", ["deft", "validate", "--trajectory", "traj.json", "--problem"], expect_stdout='"valid"'),
    Check("plan --start --failures", ["cargo", "run", "--release", "--", "plan", "--start"],
          contains=["--failures", "--planner"]),
    Check("plan --sample-period", ["cargo", "run", "--release", "--", "plan", "--start"],
          contains=["--sample-period", "--max-velocity-scaling-factor"], expect_stdout='"found": true'),
    Check("bench-timing", ["cargo", "run", "--release", "--", "bench-timing"],
          values={"--problems": "20"}, expect_file="runs/bench-timing.json",
          expect_stdout="now_over_before"),
    Check("bench-rrt", ["cargo", "run", "--release", "--", "bench-rrt"], values={"--count": "6"},
          append=["--repeats", "1", "--throughput", "64"], expect_file="runs/hard.json", expect_stdout="median_ms"),
    Check("bench-engine", ["cargo", "run", "--release", "--", "bench-engine"],
          append=["--requests", "16", "--batches", "1,8"], expect_stdout="ceiling"),
    Check("bench-plan", ["cargo", "run", "--release", "--", "bench-plan"],
          values={"--problems": "4"}, append=["--configs", "cascade,deft", "--concurrency", "1,2"],
          expect_file="runs/bench-plan.json"),
    Check("gen-data", ["cargo", "run", "--release", "--", "gen-data", "--count", "100000"],
          values={"--count": "200"}, expect_file="data/panda-100k/manifest.json"),
    Check("eval", ["cargo", "run", "--release", "--", "eval", "--quick"],
          sizes={"--quick": ["--conditions", "5", "--pairs", "4"]}, expect_file="runs/quick.jsonl",
          expect_stdout="ood_conditions"),
    Check("make report", ["make", "report", "RESULTS=runs/quick.jsonl"], expect_file="out/quick/report.md"),
    Check("gen-data scenes", ["cargo", "run", "--release", "--", "gen-data", "--count", "200", "--scenes"],
          values={"--count": "20"}, expect_file="data/scenes-200/manifest.json"),
    Check("eval scenes", ["cargo", "run", "--release", "--", "eval", "scenes"],
          values={"--scene-count": "1", "--pairs": "2"}, expect_file="runs/scenes-s1.jsonl",
          expect_stdout="slots_given_up"),
    Check("make scene-report", ["make", "scene-report", "RESULTS=runs/scenes-s1.jsonl"],
          expect_file="out/scenes-s1/report.md"),
    Check("gen-data fixture", ["cargo", "run", "--release", "--", "gen-data", "--count", "2000"],
          values={"--count": "300"}, expect_file="data/fixture-2k/manifest.json"),
    Check("eval tiny", ["cargo", "run", "--release", "--", "eval", "--model", "tests/fixtures/tiny-denoiser.json"],
          values={"--conditions": "8", "--pairs": "4"}, expect_file="runs/tiny.jsonl"),
    Check("make report tiny", ["make", "report", "RESULTS=runs/tiny.jsonl"], expect_file="out/tiny/report.md"),
    Check("deft serve", ["deft", "serve", "--model"], mode="background"),
    Check("healthcheck", ["deft", "healthcheck", "--addr"], mode="until", timeout=90.0),
    Check("metrics", ["curl", "-s"], expect_stdout="deft_ready 1"),
    Check("grpcurl Plan", ["grpcurl", "-plaintext"], expect_stdout="PLAN_STATUS", needs="grpcurl"),
    Check("grpcurl PutScene", ["grpcurl", "-plaintext"], contains=["deft.v1.Planner/PutScene"],
          expect_stdout='"version"', needs="grpcurl"),
    Check("grpcurl Plan scene_id", ["grpcurl", "-plaintext"], contains=["-max-time"],
          expect_stdout='"cell"', needs="grpcurl"),
    Check("loadgen", ["deft", "loadgen", "--addr"], values={"-n": "40"}, expect_file="report.json"),
    Check("stop deft serve", ["deft", "serve", "--model"], mode="stop"),
    Check("make serve", ["make", "serve"], mode="background"),
    Check("make serve: healthy", ["deft", "healthcheck", "--addr"], mode="until", timeout=180.0,
          env={"PORT_OF": "make serve"}),
    Check("make serve: quiet ONNX Runtime", ["make", "serve"], mode="stop"),
]


def readme_commands(text: str) -> list[list[str]]:
    """Every command of the README's ```sh blocks, as words."""
    out = []
    for block in re.findall(r"^```(?:sh|bash|shell)\n(.*?)^```", text, flags=re.S | re.M):
        lines, cur = [], ""
        for line in block.splitlines():
            if line.rstrip().endswith("\\"):
                cur += line.rstrip()[:-1] + " "
                continue
            lines.append(cur + line)
            cur = ""
        for line in lines:
            try:
                words = shlex.split(line, comments=True)
            except ValueError:
                continue
            kept, depth = [], 0
            for w in words:  # drop [--optional flag] groups (a JSON argument starts with [{ or a number)
                if depth or w.startswith("[-"):
                    depth += w.count("[") - w.count("]")
                    continue
                kept.append(w)
            if kept:
                out.append(kept)
    return out


def doc_pages(root: Path = ROOT) -> list[Path]:
    """README.md, then the book's pages: mkdocs.yml's nav order, then the other pages under docs/ (sorted);
    not docs/spec/ (the specifications, copied as written) nor the reports generated under docs/results/*/."""
    docs = root / "docs"
    pages = [p for p in sorted(docs.rglob("*.md"))
             if not p.relative_to(docs).parts[0] == "spec"
             and not (p.relative_to(docs).parts[0] == "results" and len(p.relative_to(docs).parts) > 2)]
    nav = []
    cfg = root / "mkdocs.yml"
    if cfg.exists():  # the nav's entries end in a page path: `- Title: page.md` or `- page.md`
        in_nav = False
        for line in cfg.read_text().splitlines():
            if re.match(r"^nav:\s*$", line):
                in_nav = True
                continue
            if in_nav and line and not line[0].isspace():
                break
            m = re.search(r"(\S+\.md)[\"']?\s*$", line) if in_nav else None
            if m and (docs / m.group(1)) in pages:
                nav.append(docs / m.group(1))
    ordered = nav + [p for p in pages if p not in nav]
    return [root / "README.md"] + list(dict.fromkeys(ordered))


def doc_commands(pages: list[Path]) -> list[tuple[list[str], str]]:
    """Every command of the pages' ```sh blocks, as words, with the page it is on."""
    return [(c, str(p.relative_to(ROOT))) for p in pages for c in readme_commands(p.read_text())]


def find(commands: list[tuple[list[str], str]], check: Check) -> list[str] | None:
    found = find_where(commands, check)
    return found[0] if found else None


def find_where(commands: list[tuple[list[str], str]], check: Check) -> tuple[list[str], str] | None:
    n = len(check.start)
    for c, page in commands:
        if c[:n] == check.start and all(w in c for w in check.contains):
            return c, page
    return None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rewrite(words: list[str], check: Check, ports: dict[str, int]) -> list[str]:
    out: list[str] = []
    skip = 0
    for i, w in enumerate(words):
        if skip:
            skip -= 1
            continue
        if w in check.sizes:
            out += check.sizes[w]
            continue
        if w in check.values and i + 1 < len(words):
            out += [w, check.values[w]]
            skip = 1
            continue
        out.append(w)
    out += check.append

    def path(v: str) -> str:
        return f"{SCRATCH}/{v}" if v.startswith(OUTPUT_PREFIXES) or v in OUTPUT_FILES else v

    res = []
    for w in out:
        if "=" in w and not w.startswith("-") and re.match(r"^[A-Z_]+=", w):
            k, v = w.split("=", 1)
            w = f"{k}={path(v)}"
        else:
            w = path(w)
        w = w.replace("127.0.0.1:50051", f"127.0.0.1:{ports['grpc']}").replace("127.0.0.1:9090",
                                                                            f"127.0.0.1:{ports['metrics']}")
        res.append(w)
    if res and res[0] == "deft":
        res[0] = "target/release/deft"
    return res


def tail(s: str, n: int = 25) -> str:
    return "\n".join(s.splitlines()[-n:])


class Runner:
    def __init__(self, commands: list[tuple[list[str], str]]):
        self.commands = commands
        self.background: dict[str, tuple[subprocess.Popen, Path]] = {}
        self.ports = {"grpc": free_port(), "metrics": free_port()}
        # `make serve` listens where DEFT_LISTEN says (its README form has no flags): other free ports.
        self.serve_ports = {"grpc": free_port(), "metrics": free_port()}
        self.passed = self.failed = self.skipped = 0

    def run(self, check: Check) -> None:
        t0 = time.time()
        try:
            ok, note = self._run(check)
        except Exception as e:  # a check that crashes fails, the rest still run
            ok, note = False, f"{type(e).__name__}: {e}"
        dt = time.time() - t0
        if ok is None:
            self.skipped += 1
            print(f"skip {dt:6.1f} s  {check.name}: {note}", flush=True)
        elif ok:
            self.passed += 1
            print(f"ok   {dt:6.1f} s  {check.name}{': ' + note if note else ''}", flush=True)
        else:
            self.failed += 1
            print(f"FAIL {dt:6.1f} s  {check.name}\n{note}", flush=True)

    def _run(self, check: Check) -> tuple[bool | None, str]:
        if check.needs and not shutil.which(check.needs):
            return None, f"{check.needs} is not installed"
        words = find(self.commands, check)
        if words is None:
            return False, f"no command of the README or the book starts with `{shlex.join(check.start)}`" + (
                f" and contains {check.contains}" if check.contains else "") + ": update the check with the docs"
        ports = self.serve_ports if check.env.get("PORT_OF") == "make serve" else self.ports
        argv = rewrite(words, check, ports)
        env = {k: v for k, v in os.environ.items()}
        env.update({k: v for k, v in check.env.items() if k != "PORT_OF"})
        if check.mode == "background":
            return self._start(check, argv, env)
        if check.mode == "stop":
            return self._stop(check, argv)
        if argv[0] == "curl" and not shutil.which("curl"):
            url = argv[-1] if argv[-1].startswith("http") else "http://" + argv[-1]
            with urllib.request.urlopen(url, timeout=10) as r:
                out = r.read().decode()
            return self._expect(check, 0, out, "", "urllib (no curl)")
        cmd = shlex.join(argv)
        if check.mode == "until":
            deadline = time.time() + check.timeout
            while True:
                p = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True, timeout=30)
                if p.returncode == 0 or time.time() > deadline:
                    break
                time.sleep(1)
            return self._expect(check, p.returncode, p.stdout, p.stderr, cmd)
        p = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True, timeout=check.timeout)
        return self._expect(check, p.returncode, p.stdout, p.stderr, cmd)

    def _expect(self, check: Check, code: int, out: str, err: str, cmd: str) -> tuple[bool, str]:
        problems = []
        if code not in check.exit_codes:
            problems.append(f"exit status {code}, expected {check.exit_codes}")
        if check.expect_stdout and check.expect_stdout not in out:
            problems.append(f"output without `{check.expect_stdout}`")
        if check.expect_file:
            f = ROOT / SCRATCH / check.expect_file
            if not f.exists():
                problems.append(f"{f.relative_to(ROOT)} was not written")
        if problems:
            return False, f"  $ {cmd}\n  " + "; ".join(problems) + f"\n--- stdout\n{tail(out)}\n--- stderr\n{tail(err)}"
        return True, cmd

    def _start(self, check: Check, argv: list[str], env: dict) -> tuple[bool, str]:
        log = ROOT / SCRATCH / f"{check.name.replace(' ', '-')}.log"
        if argv[:2] == ["make", "serve"]:
            env["DEFT_LISTEN"] = f"127.0.0.1:{self.serve_ports['grpc']}"
            env["DEFT_METRICS_LISTEN"] = f"127.0.0.1:{self.serve_ports['metrics']}"
            env.pop("RUST_LOG", None)  # the default filter is what is checked
        f = open(log, "w")
        p = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
        self.background[shlex.join(check.start)] = (p, log)
        time.sleep(0.5)
        if p.poll() is not None:
            return False, f"  $ {shlex.join(argv)}\n  exited at once ({p.returncode})\n{tail(log.read_text())}"
        return True, shlex.join(argv) + " &"

    def _stop(self, check: Check, argv: list[str]) -> tuple[bool, str]:
        key = shlex.join(check.start)
        if key not in self.background:
            return False, "it was not started"
        p, log = self.background.pop(key)
        os.killpg(p.pid, signal.SIGTERM)  # the process group this script started (make, cargo, deft)
        try:
            code = p.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            code = p.wait()
            return False, f"did not stop within 60 s of SIGTERM\n{tail(log.read_text())}"
        deadline = time.time() + 30  # make has ended: wait for the rest of its group (cargo, deft)
        while time.time() < deadline:
            try:
                os.killpg(p.pid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.2)
        text = log.read_text()
        if argv[:2] == ["make", "serve"]:
            chatter = [line for line in text.splitlines() if ORT_CHATTER.search(line)]
            if chatter:
                return False, "ONNX Runtime's info lines in the log by default:\n" + "\n".join(chatter[:5])
            if "INFO" not in text:
                return False, f"no service log lines captured\n{tail(text)}"
            return True, "no ONNX Runtime line below warn"
        if code != 0:
            return False, f"exit status {code} after SIGTERM\n{tail(text)}"
        return True, "drained, exit 0"

    def cleanup(self) -> None:
        for p, _ in self.background.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", default=None, help="comma-separated check names (background/stop pairs included)")
    ap.add_argument("--list", action="store_true", help="print each check's command as it would run, run nothing")
    a = ap.parse_args(argv)
    pages = doc_pages()
    commands = doc_commands(pages)
    checks = CHECKS if not a.only else [c for c in CHECKS if c.name in a.only.split(",")]
    runner = Runner(commands)
    if a.list:
        for c in checks:
            f = find_where(commands, c)
            print(f"{c.name:28} " + (f"{shlex.join(rewrite(f[0], c, runner.ports))}    [{f[1]}]" if f
                                      else "NOT IN THE README NOR THE BOOK"))
        return 0
    scratch = ROOT / SCRATCH
    shutil.rmtree(scratch, ignore_errors=True)
    for d in ("runs", "data", "out"):
        (scratch / d).mkdir(parents=True, exist_ok=True)
    # The docs' problem file example, for `plan --problem problem.json` and `validate`: the first page that has one.
    m = None
    for page in pages:
        m = re.search(r"The problem file[^\n]*\n+```json\n(.*?)```", page.read_text(), flags=re.S)
        if m:
            json.loads(m.group(1))
            (scratch / "problem.json").write_text(m.group(1))
            break
    t0 = time.time()
    try:
        if not m:
            runner.failed += 1
            print("FAIL problem file: no page of the README or the book has a ```json block after 'The problem file'",
                  flush=True)
        for c in checks:
            runner.run(c)
    finally:
        runner.cleanup()
    print(f"== README and book commands ({len(pages)} pages): {time.time() - t0:.0f} s, {runner.skipped} skipped")
    print(f"readme: {runner.passed} passed, {runner.failed} failed")
    return 0 if runner.failed == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
