"""The package's import graph has no cycle (function-local imports included).

The graph is read from the source with ``ast``, the way ``structure_check.py`` reads it: every
``import`` and ``from ... import`` anywhere in a module (inside functions too) is an edge to the
package module it names; imports of the module's own parent packages and of ``drake_etnmpc``
itself (its lazy re-exports) are not edges. A cycle fails with the modules named in order and
the line of each import that closes it.
"""
from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[2] / "drake_etnmpc"


def package_modules(package: Path) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` file under ``package`` (``__init__`` is the package)."""
    mods = {}
    for path in sorted(package.rglob("*.py")):
        parts = list(path.relative_to(package.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        mods[".".join(parts)] = path
    return mods


def import_graph(package: Path) -> dict[str, dict[str, int]]:
    """module -> {imported package module: line of the first such import}."""
    mods = package_modules(package)
    root = package.name
    graph: dict[str, dict[str, int]] = {m: {} for m in mods}
    for m, path in mods.items():
        here = m.split(".") if path.name == "__init__.py" else m.split(".")[:-1]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
            if isinstance(node, ast.ImportFrom):
                base = here[: len(here) - node.level + 1] if node.level else []
                target = ".".join(base + (node.module.split(".") if node.module else []))
                names = [target] + [f"{target}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for name in names:
                if name in mods and name != m and name != root and not m.startswith(name + "."):
                    graph[m].setdefault(name, node.lineno)
    return graph


def import_cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """One cycle (its modules in import order, the first repeated at the end) per strongly
    connected component of the graph that has one (Tarjan's algorithm, then a path back)."""
    index, low, on_stack, stack, components = {}, {}, set(), [], []

    def connect(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            components.append(comp)

    for v in sorted(graph):
        if v not in index:
            connect(v)
    cycles = []
    for comp in components:
        if len(comp) < 2:
            continue
        start = min(comp)
        # breadth-first from start's successors back to start, inside the component
        paths = {w: [start, w] for w in sorted(graph[start]) if w in comp}
        frontier = list(paths)
        while start not in paths:
            nxt = []
            for u in frontier:
                for w in sorted(graph[u]):
                    if w in comp and w not in paths:
                        paths[w] = paths[u] + [w]
                        nxt.append(w)
            frontier = nxt
        cycles.append(paths[start])
    return cycles


def describe(cycle: list[str], graph: dict[str, dict[str, int]], package: Path) -> str:
    mods = package_modules(package)
    steps = [f"{a} (line {graph[a][b]} of {mods[a].relative_to(package.parent)}) imports {b}"
             for a, b in zip(cycle, cycle[1:])]
    return "import cycle " + " -> ".join(cycle) + ":\n  " + "\n  ".join(steps)


def test_the_package_has_no_import_cycle():
    graph = import_graph(PACKAGE)
    assert len(graph) > 40 and any(graph.values())  # the package was found and read
    cycles = import_cycles(graph)
    assert not cycles, "\n".join(describe(c, graph, PACKAGE) for c in cycles)


def test_a_cycle_through_a_function_local_import_is_found_and_named(tmp_path):
    """A package built here: ``a`` imports ``b`` at module level, ``b`` imports ``c`` inside a
    function, ``c`` imports ``a`` relatively; ``d`` imports its own package and ``a`` (no cycle)."""
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("from pkg.a import x\n")
    (pkg / "a.py").write_text("from pkg.sub import b\nx = 1\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "b.py").write_text("def f():\n    from pkg.sub.c import y\n    return y\n")
    (pkg / "sub" / "c.py").write_text("from ..a import x as y\n")
    (pkg / "d.py").write_text("import pkg\nfrom pkg import a\n")
    graph = import_graph(pkg)
    assert graph["pkg.sub.b"] == {"pkg.sub.c": 2}
    assert graph["pkg.d"] == {"pkg.a": 2}
    cycles = import_cycles(graph)
    assert cycles == [["pkg.a", "pkg.sub.b", "pkg.sub.c", "pkg.a"]]
    text = describe(cycles[0], graph, pkg)
    assert "pkg.a -> pkg.sub.b -> pkg.sub.c -> pkg.a" in text and "line 2 of pkg/sub/b.py" in text
    (pkg / "sub" / "c.py").write_text("y = 2\n")  # the cycle broken
    assert import_cycles(import_graph(pkg)) == []
