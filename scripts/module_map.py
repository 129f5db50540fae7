"""The rooms of the house: lines per module, who imports whom, imports inside functions, cycles.

    python scripts/module_map.py [--json]

Reads the sources of ``primo`` and ``embedding`` (no import is executed). An
import is "deferred" when it sits inside a function or method body; deferred
imports hide the dependency graph unless the module is heavy and optional.
A cycle is a loop in the graph of module-level (not deferred) imports.
"""
from __future__ import annotations

import argparse
import ast
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("primo", "embedding")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(path: Path, name: str) -> tuple[set[str], set[str], int]:
    """(module-level internal imports, deferred internal imports, count of deferred imports of anything)."""
    tree = ast.parse(path.read_text(), str(path))
    top, deferred, n_deferred = set(), set(), 0
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]

    def targets(node) -> list[str]:
        if isinstance(node, ast.Import):
            return [a.name for a in node.names]
        if node.level:
            base = package.split(".")
            base = base[: len(base) - node.level + 1]
            mod = ".".join(base + ([node.module] if node.module else []))
        else:
            mod = node.module or ""
        return [mod] + [f"{mod}.{a.name}" for a in node.names]

    def visit(node, in_function: bool) -> None:
        nonlocal n_deferred
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                if in_function:
                    n_deferred += 1
                for t in targets(child):
                    if t.split(".")[0] in PACKAGES:
                        (deferred if in_function else top).add(t)
            if isinstance(child, ast.If) and isinstance(child.test, ast.Name) and child.test.id == "TYPE_CHECKING":
                continue
            visit(child, in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))

    visit(tree, False)
    return top, deferred, n_deferred


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    files = sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))
    mods = {module_name(p): p for p in files}
    rows = {}
    for name, p in mods.items():
        top, deferred, n_def = imports_of(p, name)

        def resolve(ts):
            out = set()
            for t in ts:
                while t and t not in mods:
                    t = t.rpartition(".")[0]
                if t and t != name:
                    out.add(t)
            return out

        rows[name] = {"lines": len(p.read_text().splitlines()), "imports": sorted(resolve(top)),
                      "deferred": sorted(resolve(deferred) - resolve(top)), "deferred_imports": n_def}
    # cycles among module-level imports (package __init__ re-exports excluded: they are lazy)
    graph = {m: [d for d in r["imports"] if not mods[d].name == "__init__.py"] for m, r in rows.items()}
    cycles, state = [], {}

    def dfs(m, stack):
        state[m] = 1
        stack.append(m)
        for d in graph.get(m, []):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                dfs(d, stack)
        stack.pop()
        state[m] = 2

    for m in graph:
        if m not in state:
            dfs(m, [])
    if args.json:
        print(json.dumps({"modules": rows, "cycles": cycles}, indent=1))
        return
    total = sum(r["lines"] for r in rows.values())
    print(f"{len(rows)} modules, {total} lines, {sum(r['deferred_imports'] for r in rows.values())} imports inside functions")
    for m, r in rows.items():
        dep = ", ".join(d.replace("primo.", "").replace("embedding.", "emb.") for d in r["imports"])
        late = ", ".join(d.replace("primo.", "").replace("embedding.", "emb.") for d in r["deferred"])
        print(f"{r['lines']:5d}  {m:32s} {r['deferred_imports']:3d} deferred | {dep}" + (f" | later: {late}" if late else ""))
    print("cycles:", "none" if not cycles else "; ".join(" -> ".join(c) for c in cycles))


if __name__ == "__main__":
    main()
