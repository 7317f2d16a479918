#!/usr/bin/env python3
"""Check that the modules' `use crate::...` references form no cycle (dependencies point
down: from the whole pipeline to its stages to shared geometry; issue 12).

Usage: scripts/check_modules.py SRC_DIR...   (scripts/test: crates/pipeline/src src)

Each .rs file is one module (mod.rs and lib.rs: their directory's module). A reference
`crate::a::b::item`, in a `use` line (nested groups included) or written inline, is an edge
from the file's module to the longest existing module prefix (`a::b`). Test modules
(`#[cfg(test)] mod tests` to the end of the file) and comments are ignored. Prints every
cycle with its edges and exits 1 if there is one. A light stand-in for
`cargo modules dependencies`, which needs rust-analyzer built from source.
"""

import os
import re
import sys


def modules(root):
    """Module path -> file."""
    out = {}
    for dirpath, _, files in os.walk(root):
        for f in files:
            if f.endswith(".rs"):
                path = os.path.join(dirpath, f)
                parts = os.path.relpath(path, root)[:-3].split(os.sep)
                if parts[-1] in ("mod", "lib"):
                    parts = parts[:-1]
                out["::".join(parts)] = path
    return out


def split_group(inner):
    """Split `a, b::{c, d}` at its top-level commas."""
    parts, depth, cur = [], 0, ""
    for ch in inner:
        depth += ch == "{"
        depth -= ch == "}"
        if ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
        else:
            cur += ch
    parts.append(cur)
    return [p.strip() for p in parts if p.strip()]


def use_paths(tree, prefix=()):
    """Every path a `use` tree names: `a::{b, c::d}` -> a::b, a::c::d."""
    tree = tree.strip()
    m = re.match(r"^((?:\w+::)*)\{(.*)\}$", tree, re.S)
    if not m:
        yield "::".join(prefix + (tree.split(" as ")[0].strip(),))
        return
    head = tuple(p for p in m.group(1).split("::") if p)
    for part in split_group(m.group(2)):
        yield from use_paths(part, prefix + head)


def references(path):
    text = open(path, encoding="utf-8").read()
    cut = text.find("#[cfg(test)]\nmod tests")
    if cut >= 0:
        text = text[:cut]
    text = re.sub(r"//[^\n]*", "", text)
    refs = set()
    for u in re.finditer(r"\buse\s+crate::([^;]+);", text):
        refs.update(use_paths(u.group(1)))
    refs.update(m.group(1) for m in re.finditer(r"\bcrate::((?:\w+::)*\w+)", text))
    return refs


def edges(mods):
    out = {}
    for m, path in mods.items():
        for r in references(path):
            parts = r.split("::")
            target = next(("::".join(parts[:k]) for k in range(len(parts), 0, -1) if "::".join(parts[:k]) in mods), None)
            if target is not None and target != m:
                out.setdefault(m, set()).add(target)
    return out


def cycles(nodes, graph):
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, found, counter = {}, {}, [], set(), [], [0]
    sys.setrecursionlimit(10000)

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
                found.append(sorted(comp))

    for v in nodes:
        if v not in index:
            visit(v)
    return found


def main(roots):
    bad = False
    for root in roots:
        mods = modules(root)
        graph = edges(mods)
        found = cycles(mods, graph)
        print(f"{root}: {len(mods)} modules, {sum(len(v) for v in graph.values())} use edges, {len(found)} cycles")
        for comp in found:
            bad = True
            print("  cycle:", ", ".join(c or "(crate root)" for c in comp))
            for a in comp:
                for b in sorted(graph.get(a, ())):
                    if b in comp:
                        print(f"    {a or '(crate root)'} -> {b or '(crate root)'}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:] or ["crates/pipeline/src", "src"]))
