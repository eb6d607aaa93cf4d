#!/usr/bin/env python3
"""Prints the import cycles between the source files of each crate of the workspace, and exits 1 if there is
one. DESIGN.md ("Methods and learners") asks that no file import a file that imports it, and that a crate's
primitives (PRIMITIVES: the modules below its algorithms) import only each other; a primitive that imports
an algorithm is reported and exits 1 too; so is a module that imports a crate's loop (LOOPS) from outside
the modules allowed to (the loop's own, its methods and the config its hooks read).

A file imports another when its code (comments, strings and `#[cfg(test)]` modules left out) names a path
into it: `crate::a::b`, `super::b`, or a child module it declares (`mod b;` then `b::X`). A name the crate
root re-exports (`pub use a::X` in lib.rs) counts as the file that defines it; other root items as lib.rs.
The root's own `pub use` lines are the crate's face, not imports.

Usage:
    scripts/module-graph.py            # the cycles, if any
    scripts/module-graph.py --edges    # every edge, for a look at the structure
"""
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CRATES = ["storage", "envs", "trainers", "evaluators", "pipeline", "onnx", "plot"]
# The modules of a crate that sit below everything else in it (trainers/src/lib.rs lists its layers).
PRIMITIVES = {
    "trainers": {"adam", "ceiling", "columns", "conv", "export", "layer", "linalg", "maths", "params", "replay", "rng"},
}
# A crate's loop, and the top modules that may import it: no job, stage, dataset or sweep calls back into it.
LOOPS = {
    "pipeline": ("continual", {"continual", "methods", "config", "lib"}),
}


def module_path(src: Path, file: Path) -> tuple:
    parts = list(file.relative_to(src).with_suffix("").parts)
    if parts[-1] in ("mod", "lib"):
        parts = parts[:-1]
    return tuple(parts)


def code_of(text: str) -> str:
    """The text without `#[cfg(test)] mod ... { ... }` blocks, comments and string literals."""
    out, i = [], 0
    for m in re.finditer(r"#\[cfg\(test\)\]\s*mod\s+\w+\s*\{", text):
        if m.start() < i:
            continue
        out.append(text[i:m.start()])
        depth, j = 1, m.end()
        while depth and j < len(text):
            depth += {"{": 1, "}": -1}.get(text[j], 0)
            j += 1
        i = j
    out.append(text[i:])
    code = re.sub(r"//[^\n]*", "", "".join(out))
    return re.sub(r'"(?:[^"\\\n]|\\.)*"', '""', code)


def expand(path: str) -> list:
    """`a::{b::C, d}` -> [a::b::C, a::d] (one level of braces is enough here)."""
    m = re.match(r"^(.*?)::\{(.*)\}$", path)
    if not m:
        return [path]
    return [f"{m.group(1)}::{p.strip()}" for p in m.group(2).split(",") if p.strip()]


def edges(crate: str):
    src = ROOT / crate / "src"
    modules = {module_path(src, f): f for f in src.rglob("*.rs")}
    root_text = code_of((src / "lib.rs").read_text())
    reexports = {}
    for m in re.finditer(r"pub use (\w+)::(?:\{([^}]*)\}|(\w+));", root_text):
        names = m.group(2).split(",") if m.group(2) else [m.group(3)]
        for n in names:
            n = n.strip().split(" as ")[-1]
            if n:
                reexports[n] = (m.group(1),)
    for here, file in modules.items():
        code = code_of(file.read_text())
        if here == ():
            code = re.sub(r"pub use [^;]*;", "", code)
        children = {p[-1] for p in modules if len(p) == len(here) + 1 and p[: len(here)] == here}
        paths = []
        for m in re.finditer(r"\b(crate|super)((?:::(?:\w+|\{[^{}]*\}))+)", code):
            base, rest = m.group(1), m.group(2)[2:]
            # `super` is the parent of the file's module (`a/b.rs` and `a/b/mod.rs` are both `a::b`).
            start = list(here[:-1]) if base == "super" else []
            for p in expand(rest):
                paths.append(start + p.split("::"))
        for m in re.finditer(r"(?<![:\w])(\w+)((?:::(?:\w+|\{[^{}]*\}))+)", code):
            if m.group(1) in children:
                for p in expand(m.group(2)[2:]):
                    paths.append(list(here) + [m.group(1)] + p.split("::"))
        targets = set()
        for full in paths:
            target = ()
            for n in range(len(full), 0, -1):
                if tuple(full[:n]) in modules:
                    target = tuple(full[:n])
                    break
            if target == () and full and full[0] in reexports:
                target = reexports[full[0]]
            if target != here:
                targets.add(target)
        for t in targets:
            yield "::".join(here) or "lib", "::".join(t) or "lib"


def cycles(graph):
    seen, stack, found = set(), [], []

    def visit(v):
        if v in stack:
            found.append(stack[stack.index(v):] + [v])
            return
        if v in seen:
            return
        seen.add(v)
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            visit(w)
        stack.pop()

    for v in sorted(graph):
        visit(v)
    return found


def main() -> int:
    bad = 0
    for crate in CRATES:
        graph = {}
        for a, b in edges(crate):
            graph.setdefault(a, set()).add(b)
            if "--edges" in sys.argv:
                print(f"{crate}: {a} -> {b}")
        for c in cycles(graph):
            print(f"{crate}: cycle {' -> '.join(c)}")
            bad = 1
        low = PRIMITIVES.get(crate, set())
        for a in sorted(low):
            for b in sorted(graph.get(a, ())):
                if b.split("::")[0] not in low:
                    print(f"{crate}: primitive {a} imports {b}, a layer above it")
                    bad = 1
        if crate in LOOPS:
            loop, allowed = LOOPS[crate]
            for a in sorted(graph):
                if a.split("::")[0] in allowed:
                    continue
                for b in sorted(graph[a]):
                    if b.split("::")[0] == loop:
                        print(f"{crate}: {a} imports the loop ({b})")
                        bad = 1
    if not bad:
        print("no import cycles between the files of any crate, no primitive imports a layer above it, and no job imports the loop")
    return bad


if __name__ == "__main__":
    sys.exit(main())
