#!/usr/bin/env python3
"""The workspace's house rules, checked on the sources (CI's `lint` stage runs it; exit 1 on a breach):

- no file over 700 lines in the library crates (`crates/*/src`, their test files included);
- no function over 120 lines outside tests (a `fn` from its signature to its closing brace);
- no import circle between the files of a crate: file A naming file B (`use super::b::…`,
  `crate::x::b::…`, `super::super::…` resolved to the deepest module that is a file) while B, directly
  or through other files, names A. A file naming one of its ancestor modules (`super::X` in a child) is
  not an edge: the parent holds what its children share. Test code (`#[cfg(test)]` modules and
  `*tests.rs` files) is left out.

    python3 scripts/house_rules.py [--root DIR] [--verbose]

Rust is read with a small hand-written scanner (strings, chars, comments and lifetimes skipped; braces
counted) rather than a parser dependency: the rules need only braces, `fn` headers and paths.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

MAX_FILE_LINES = 700
MAX_FN_LINES = 120
PATH_RE = re.compile(r"\b(crate|super|self)((?:::(?:super|[A-Za-z_][A-Za-z0-9_]*))+)")
USE_GROUP_RE = re.compile(r"\buse\s+((?:crate|super|self)(?:::(?:super|[A-Za-z_][A-Za-z0-9_]*))*)::\{")
FN_RE = re.compile(
    r"^(\s*)(?:pub(?:\([^)]*\))?\s+)?(?:const\s+)?(?:async\s+)?(?:unsafe\s+)?(?:extern\s+\"C\"\s+)?fn\s+(\w+)"
)


def blank_strings_and_comments(text: str) -> str:
    """The text with string/char literal contents and comments replaced by spaces (newlines kept)."""
    out = []
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if text.startswith("//", i):
            j = text.find("\n", i)
            j = n if j < 0 else j
            out.append(" " * (j - i))
            i = j
        elif text.startswith("/*", i):
            depth, j = 1, i + 2
            while j < n and depth:
                if text.startswith("/*", j):
                    depth, j = depth + 1, j + 2
                elif text.startswith("*/", j):
                    depth, j = depth - 1, j + 2
                else:
                    j += 1
            out.append("".join(ch if ch == "\n" else " " for ch in text[i:j]))
            i = j
        elif c == "r" and re.match(r'r#*"', text[i:]) and (i == 0 or not (text[i - 1].isalnum() or text[i - 1] == "_")):
            m = re.match(r'r(#*)"', text[i:])
            end = '"' + m.group(1)
            j = text.find(end, i + len(m.group(0)))
            j = n if j < 0 else j + len(end)
            out.append("".join(ch if ch == "\n" else " " for ch in text[i:j]))
            i = j
        elif c == '"':
            j = i + 1
            while j < n and text[j] != '"':
                j += 2 if text[j] == "\\" else 1
            j += 1
            out.append("".join(ch if ch == "\n" else " " for ch in text[i:j]))
            i = j
        elif c == "'":
            # a char literal ('a', '\n', '\u{..}', '{') or a lifetime ('a)
            m = re.match(r"'(\\.|\\u\{[0-9a-fA-F]+\}|[^\\'])'", text[i:])
            if m:
                out.append(" " * len(m.group(0)))
                i += len(m.group(0))
            else:
                out.append(c)
                i += 1
        else:
            out.append(c)
            i += 1
    return "".join(out)


def strip_tests(code: str) -> str:
    """The code without `#[cfg(test)]` items (a module, a function, a use): blanked to their end."""
    out = list(code)
    for m in re.finditer(r"#\[cfg\(test\)\]", code):
        j = m.end()
        # the item: up to its `;` or its balanced `{…}`
        depth, k = 0, j
        while k < len(code):
            ch = code[k]
            if ch == "{":
                depth += 1
            elif ch == "}":
                depth -= 1
                if depth == 0:
                    k += 1
                    break
            elif ch == ";" and depth == 0:
                k += 1
                break
            k += 1
        for x in range(m.start(), k):
            if out[x] != "\n":
                out[x] = " "
    return "".join(out)


def long_functions(code: str) -> list[tuple[str, int, int]]:
    """(name, first line, length) of every fn longer than MAX_FN_LINES (code already blanked)."""
    lines = code.split("\n")
    found = []
    for idx, line in enumerate(lines):
        m = FN_RE.match(line)
        if not m:
            continue
        # from the fn line: find its body's opening brace (or a `;`: a declaration), then its end
        depth, started = 0, False
        for j in range(idx, len(lines)):
            for ch in lines[j]:
                if ch == "{":
                    depth += 1
                    started = True
                elif ch == "}":
                    depth -= 1
                elif ch == ";" and not started and depth == 0:
                    break
            else:
                if started and depth == 0:
                    length = j - idx + 1
                    if length > MAX_FN_LINES:
                        found.append((m.group(2), idx + 1, length))
                    break
                continue
            break
    return found


def module_of(src: Path, f: Path) -> tuple[str, ...]:
    rel = f.relative_to(src).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] in ("lib", "mod", "main"):
        parts = parts[:-1]
    return tuple(parts)


def resolve(path: tuple[str, ...], here: tuple[str, ...], files: dict[tuple[str, ...], Path]) -> tuple[str, ...] | None:
    """The deepest file module a path (`crate`/`super`/`self` + segments) names, from module `here`."""
    head, *rest = path
    if head == "crate":
        base: list[str] = []
    elif head == "self":
        base = list(here)
    else:  # super
        base = list(here[:-1])
    while rest and rest[0] == "super":
        base = base[:-1]
        rest = rest[1:]
    cur = tuple(base)
    best = cur if cur in files else None
    for seg in rest:
        cur = cur + (seg,)
        if cur in files:
            best = cur
        else:
            break
    return best


def edges_of(code: str, here: tuple[str, ...], files) -> set[tuple[str, ...]]:
    out = set()
    paths = []
    for m in USE_GROUP_RE.finditer(code):
        # `use super::{a::X, b}`: each item under the group's prefix
        prefix = tuple(m.group(1).split("::"))
        depth, k = 1, m.end()
        while k < len(code) and depth:
            depth += {"{": 1, "}": -1}.get(code[k], 0)
            k += 1
        inner = code[m.end() : k - 1]
        for item in re.findall(r"(?:^|[,{])\s*([A-Za-z_][A-Za-z0-9_]*(?:::[A-Za-z_][A-Za-z0-9_]*)*)", inner):
            paths.append(prefix + tuple(item.split("::")))
    for m in PATH_RE.finditer(code):
        paths.append((m.group(1),) + tuple(s for s in m.group(2).split("::") if s))
    for p in paths:
        t = resolve(p, here, files)
        if t is None or t == here or here[: len(t)] == t:  # itself or an ancestor
            continue
        out.add(t)
    return out


def circles(graph: dict) -> list[list]:
    """The strongly connected components with more than one file (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in graph:
        if v not in index:
            visit(v)
    return out


def check(root: Path, verbose: bool) -> list[str]:
    problems = []
    for crate in sorted((root / "crates").iterdir()):
        src = crate / "src"
        if not src.is_dir():
            continue
        rs = sorted(src.rglob("*.rs"))
        files = {module_of(src, f): f for f in rs}
        graph = {}
        for f in rs:
            text = f.read_text()
            n = text.count("\n") + (0 if text.endswith("\n") else 1)
            rel = f.relative_to(root)
            if n > MAX_FILE_LINES:
                problems.append(f"{rel}: {n} lines (at most {MAX_FILE_LINES})")
            if f.name.endswith("tests.rs"):
                continue
            code = strip_tests(blank_strings_and_comments(text))
            for name, line, length in long_functions(code):
                problems.append(f"{rel}:{line}: fn {name} is {length} lines (at most {MAX_FN_LINES})")
            here = module_of(src, f)
            graph[here] = edges_of(code, here, files)
        for comp in circles(graph):
            names = " <-> ".join(str(files[m].relative_to(root)) for m in comp)
            problems.append(f"{crate.name}: import circle: {names}")
        if verbose:
            for k, v in sorted(graph.items()):
                print(f"{crate.name}:{'::'.join(k) or 'lib'} -> {sorted('::'.join(x) for x in v)}")
    return problems


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, default=Path(__file__).resolve().parent.parent)
    ap.add_argument("--verbose", action="store_true")
    args = ap.parse_args()
    problems = check(args.root, args.verbose)
    for p in problems:
        print(p)
    print(f"house rules: {len(problems)} problem(s)")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
