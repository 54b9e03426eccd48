#!/usr/bin/env python3
"""Finds import circles between the modules of each crate of the workspace.

A module's dependencies are the top-level modules of its own crate that its
code names as `crate::<module>` (in `use` lines and in paths); the binary's command
groups (`src/cli/<group>.rs`) are modules of their own, naming each other
as `super::<group>`. Comments and the
`#[cfg(test)]` part of a file (the unit tests at its end) are left out:
tests may use anything. Prints each circle (a strongly connected set of
two or more modules, with the edges inside it) and exits 1 if there is one.

    python3 scripts/module-cycles.py [WORKSPACE]
"""

import os
import re
import sys
import tomllib


def crates(root):
    """(name, src dir) of every workspace member with a src/ dir, and the binary."""
    with open(os.path.join(root, "Cargo.toml"), "rb") as f:
        members = tomllib.load(f)["workspace"]["members"]
    out = [(m, os.path.join(root, m, "src")) for m in members if m != "."]
    out.append(("handful (binary)", os.path.join(root, "src")))
    return [(n, s) for n, s in out if os.path.isdir(s)]


def top_module(src, path):
    """The crate's top-level module a file belongs to; the binary's
    `src/cli/<group>.rs` files count as modules of their own."""
    rel = os.path.relpath(path, src)[:-3].split(os.sep)
    if rel[-1] in ("mod", "lib", "main"):
        rel = rel[:-1]
    if not rel:
        return None
    if rel[0] == "cli" and len(rel) > 1:
        return rel[1]
    return rel[0]


def code_of(path):
    """The file's code without comments and without its #[cfg(test)] part."""
    lines = []
    for line in open(path, encoding="utf-8").read().split("\n"):
        if line.strip() == "#[cfg(test)]":
            break
        lines.append(re.sub(r"//.*", "", line))
    return "\n".join(lines)


def graph(src):
    files = [
        os.path.join(d, f)
        for d, _, fs in os.walk(src)
        for f in fs
        if f.endswith(".rs") and f != "tests.rs"
    ]
    mods = {}
    for f in files:
        m = top_module(src, f)
        if m is not None:
            mods.setdefault(m, []).append(f)
    g = {m: set() for m in mods}
    for m, fs in mods.items():
        for f in fs:
            text = code_of(f)
            names = re.findall(r"\bcrate::(\w+)", text)
            if os.path.basename(os.path.dirname(f)) == "cli":
                names += re.findall(r"\bsuper::(\w+)", text)
            g[m].update(n for n in names if n in g and n != m)
    return g


def circles(g):
    """Strongly connected components of two or more modules (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(g[v]):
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

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def main():
    root = sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(__file__), "..")
    found = 0
    for name, src in crates(root):
        g = graph(src)
        for comp in circles(g):
            found += 1
            edges = {m: sorted(g[m] & set(comp)) for m in comp}
            print(f"{name}: import circle {comp}: {edges}")
        print(f"{name}: {len(g)} modules, {sum(len(e) for e in g.values())} imports between them")
    if found:
        print(f"{found} import circle(s)", file=sys.stderr)
        return 1
    print("no import circles")
    return 0


if __name__ == "__main__":
    sys.exit(main())
