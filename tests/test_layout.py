"""The package layout: import-linter's contracts (pyproject.toml, ``[tool.importlinter]``) are kept, and no module
of xsrl_jax, envs_mjx or envs_bullet takes part in an import cycle, counting imports inside functions."""

from __future__ import annotations

import os
import subprocess
import sys

import grimp

import xsrl_jax

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGES = ("xsrl_jax", "envs_mjx", "envs_bullet")


def cycles(graph: grimp.ImportGraph) -> list[list[str]]:
    """The import cycles of ``graph``: its strongly connected components of more than one module, and the modules
    that import themselves (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    for root in sorted(graph.modules):
        if root in index:
            continue
        work = [(root, iter(sorted(graph.find_modules_directly_imported_by(root))))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.find_modules_directly_imported_by(child)))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                scc = []
                while True:
                    m = stack.pop()
                    on_stack.discard(m)
                    scc.append(m)
                    if m == node:
                        break
                if len(scc) > 1 or graph.direct_import_exists(importer=node, imported=node):
                    out.append(sorted(scc))
    return out


def test_the_import_contracts_are_kept():
    lint = os.path.join(os.path.dirname(sys.executable), "lint-imports")
    p = subprocess.run([lint, "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0 and "0 broken" in p.stdout, p.stdout[-5000:] + p.stderr[-3000:]


def test_no_import_cycle_counting_imports_inside_functions():
    assert os.path.dirname(os.path.abspath(xsrl_jax.__file__)) == os.path.join(ROOT, "xsrl_jax")  # this checkout
    graph = grimp.build_graph(*PACKAGES, cache_dir=None)  # grimp reads every import statement, in functions too
    assert "xsrl_jax.cli.command" in graph.modules and graph.direct_import_exists(
        importer="xsrl_jax.cli.command", imported="xsrl_jax.cli.interrupt")
    found = cycles(graph)
    chains = [graph.find_shortest_chain(importer=c[0], imported=c[1]) for c in found if len(c) > 1]
    assert not found, f"import cycles: {found}; e.g. {chains[:3]}"


def test_the_cycle_check_finds_cycles():
    graph = grimp.ImportGraph()
    for m in ("p.a", "p.b", "p.c", "p.d"):
        graph.add_module(m)
    graph.add_import(importer="p.a", imported="p.b")
    graph.add_import(importer="p.b", imported="p.c")
    graph.add_import(importer="p.c", imported="p.d")
    assert cycles(graph) == []
    graph.add_import(importer="p.c", imported="p.a")  # e.g. an import inside a function of p.c
    assert cycles(graph) == [["p.a", "p.b", "p.c"]]
    graph.add_import(importer="p.d", imported="p.d")
    assert cycles(graph) == [["p.d"], ["p.a", "p.b", "p.c"]] or sorted(cycles(graph)) == [["p.a", "p.b", "p.c"],
                                                                                          ["p.d"]]
