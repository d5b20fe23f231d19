"""The import graph of the packages proto, fsw, simulator, ground and sitl: no cycles, and the layers hold.

Every module of those packages (``proto/generated`` excepted: generated code) is parsed with ``ast``;
every ``import x.y`` and ``from x.y import z`` anywhere in it, inside functions too, is an edge to
the module it names (``x.y.z`` when ``z`` is a module, else ``x.y``; relative imports resolved
against the importing package). Importing ``x.y`` also runs ``x/__init__.py``; those implicit edges
to parent packages are left out (a package's ``__init__`` importing its own submodules would
otherwise look like a cycle with each of them).

Layers (what a package may import of the five): proto nothing else; simulator and ground proto;
fsw proto, and its design-time modules (``fsw.design``, the design commands of ``fsw.cli``, the
gain-table cache) also simulator (they trim and linearize the truth model offline); the flight
runtime (core, controller, process, link, commands, the gain-table contract) imports neither
simulator, ground nor sitl; sitl all of them.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("proto", "fsw", "simulator", "ground", "sitl")
SKIPPED = ("proto.generated",)
ALLOWED: dict[str, frozenset[str]] = {
    "proto": frozenset({"proto"}),
    "simulator": frozenset({"proto", "simulator"}),
    "ground": frozenset({"proto", "ground"}),
    "fsw": frozenset({"proto", "fsw"}),
    "sitl": frozenset(PACKAGES),
}
#: fsw modules that run offline, at design time, and may import the simulator's model.
FSW_DESIGN_TIME = ("fsw.design", "fsw.cli", "fsw.gain_cache")


def allowed_for(module: str) -> frozenset[str]:
    own = module.split(".")[0]
    if own == "fsw" and any(module == m or module.startswith(m + ".") for m in FSW_DESIGN_TIME):
        return ALLOWED["fsw"] | {"simulator"}
    return ALLOWED[own]


@dataclass(frozen=True)
class Edge:
    """``source`` imports ``target`` at ``path:line`` (``name`` as written, resolved to absolute)."""

    source: str
    target: str
    name: str
    path: str
    line: int

    def describe(self) -> str:
        return f"{self.source} -> {self.target}  ({self.path}:{self.line}: {self.name})"


def module_files(root: Path = REPO) -> dict[str, Path]:
    """Module name -> file for every module of PACKAGES (a package is its ``__init__.py``)."""
    modules: dict[str, Path] = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            name = ".".join(parts)
            if any(name == skip or name.startswith(skip + ".") for skip in SKIPPED):
                continue
            modules[name] = path
    return modules


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


def _known(name: str, modules: Mapping[str, Path]) -> str | None:
    """The longest prefix of the dotted ``name`` that is one of ``modules``."""
    parts = name.split(".")
    for end in range(len(parts), 0, -1):
        candidate = ".".join(parts[:end])
        if candidate in modules:
            return candidate
    return None


def imported_names(module: str, path: Path) -> Iterable[tuple[str, int, list[str]]]:
    """(absolute imported module, line, names imported from it) for every import statement in ``path``."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = module if _is_package(path) else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno, []
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)] if node.level > 1 else base
                absolute = ".".join(base + ([node.module] if node.module else []))
            else:
                absolute = node.module or ""
            yield absolute, node.lineno, [alias.name for alias in node.names]


def import_edges(modules: Mapping[str, Path], root: Path = REPO) -> list[Edge]:
    """The edges between ``modules`` (imports of anything else, third-party or generated, are dropped)."""
    edges = []
    for module, path in modules.items():
        rel = str(path.relative_to(root))
        for name, line, names in imported_names(module, path):
            targets = []
            plain = []
            for item in names:
                submodule = f"{name}.{item}"
                if submodule in modules:
                    targets.append((submodule, f"from {name} import {item}"))
                else:
                    plain.append(item)
            if not names:
                targets.append((_known(name, modules), f"import {name}"))
            elif plain:
                targets.append((_known(name, modules), f"from {name} import {', '.join(plain)}"))
            for target, written in targets:
                if target is not None and target != module:
                    edges.append(Edge(module, target, written, rel, line))
    return edges


def layer_violations(modules: Mapping[str, Path], root: Path = REPO) -> list[str]:
    """Imports across the layers: ``path:line: module imports name`` for each."""
    found = []
    for module, path in modules.items():
        allowed = allowed_for(module)
        for name, line, _names in imported_names(module, path):
            top = name.split(".")[0]
            if top in PACKAGES and top not in allowed:
                found.append(f"{path.relative_to(root)}:{line}: {module} imports {name} "
                             f"({module} may import {', '.join(sorted(allowed))})")
    return found


def strongly_connected(graph: Mapping[str, Iterable[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components (iterative), each as a sorted list of nodes."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    components: list[list[str]] = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph.get(start, ()))))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                components.append(sorted(component))
    return components


def cycles(edges: Iterable[Edge]) -> list[list[Edge]]:
    """One shortest cycle through the first node of every strongly connected component that has one."""
    edges = list(edges)
    graph: dict[str, set[str]] = {}
    by_pair: dict[tuple[str, str], Edge] = {}
    for edge in edges:
        graph.setdefault(edge.source, set()).add(edge.target)
        graph.setdefault(edge.target, set())
        by_pair.setdefault((edge.source, edge.target), edge)
    found = []
    for component in strongly_connected(graph):
        members = set(component)
        start = component[0]
        if len(component) == 1 and start not in graph[start]:
            continue
        previous: dict[str, str] = {}
        frontier = [start]
        while frontier and start not in previous:  # breadth first, inside the component, back to start
            following = []
            for node in frontier:
                for child in sorted(graph[node] & members):
                    if child not in previous:
                        previous[child] = node
                        following.append(child)
            frontier = following
        path = [start]
        node = previous[start]
        while node != start:
            path.append(node)
            node = previous[node]
        path.append(start)
        path.reverse()
        found.append([by_pair[(a, b)] for a, b in zip(path, path[1:], strict=False)])
    return found


def _describe(cycle: list[Edge]) -> str:
    chain = " -> ".join([cycle[0].source] + [edge.target for edge in cycle])
    return chain + "\n" + "\n".join(f"    {edge.describe()}" for edge in cycle)


# --- the checks on this repository -------------------------------------------------------------------

def test_every_module_of_the_packages_is_in_the_graph() -> None:
    modules = module_files()
    for package in PACKAGES:
        assert package in modules
    assert "fsw.control.watchdog" in modules
    assert not any(name.startswith("proto.generated") for name in modules)
    edges = import_edges(modules)
    assert any(e.source == "fsw.control.watchdog" and e.target == "fsw.control.flight_controller" for e in edges)


def test_the_import_graph_has_no_cycles() -> None:
    found = cycles(import_edges(module_files()))
    report = "\n".join(_describe(cycle) for cycle in found)
    if found:
        print(f"import cycles:\n{report}")
    assert not found, f"{len(found)} import cycle(s):\n{report}"


def test_the_flight_runtime_does_not_import_the_design_tools() -> None:
    """The gain-table contract, the core, the controller and the process read a table, they do not
    build one: no fsw module outside the design-time ones imports fsw.design (issue 9, item 3)."""
    found = []
    for module, path in module_files().items():
        if not module.startswith("fsw") or allowed_for(module) != ALLOWED["fsw"]:
            continue
        for name, line, _names in imported_names(module, path):
            if name == "fsw.design" or name.startswith("fsw.design."):
                found.append(f"{path.relative_to(REPO)}:{line}: {module} imports {name}")
    assert not found, "the flight runtime imports the design tools:\n" + "\n".join(found)


def test_each_package_imports_only_the_layers_below_it() -> None:
    found = layer_violations(module_files())
    if found:
        print("layer violations:\n" + "\n".join(found))
    assert not found, f"{len(found)} import(s) across the layers:\n" + "\n".join(found)


# --- the checker itself ------------------------------------------------------------------------------

def test_the_parser_finds_absolute_relative_from_and_function_level_imports(tmp_path: Path) -> None:
    for package in PACKAGES:
        (tmp_path / package).mkdir()
        (tmp_path / package / "__init__.py").write_text("")
    (tmp_path / "fsw" / "a.py").write_text("import fsw.b\n\ndef f():\n    from fsw import c\n")
    (tmp_path / "fsw" / "b.py").write_text("from .c import thing\nimport numpy\n")
    (tmp_path / "fsw" / "c.py").write_text("def g():\n    from simulator import x\n    import fsw.a as again\n")
    (tmp_path / "simulator" / "x.py").write_text("")
    modules = module_files(tmp_path)
    pairs = {(e.source, e.target) for e in import_edges(modules, tmp_path)}
    assert {("fsw.a", "fsw.b"), ("fsw.a", "fsw.c"), ("fsw.b", "fsw.c"), ("fsw.c", "simulator.x"),
            ("fsw.c", "fsw.a")} <= pairs
    assert not any(target == "numpy" for _, target in pairs)
    [cycle] = cycles(import_edges(modules, tmp_path))  # a -> b -> c -> a and a -> c -> a: one component
    assert [(e.source, e.target) for e in cycle] == [("fsw.a", "fsw.c"), ("fsw.c", "fsw.a")]  # the shortest
    assert [e.describe() for e in cycle] == ["fsw.a -> fsw.c  (fsw/a.py:4: from fsw import c)",
                                             "fsw.c -> fsw.a  (fsw/c.py:3: import fsw.a)"]
    assert [v.split(": ", 1)[0] for v in layer_violations(modules, tmp_path)] == ["fsw/c.py:2"]


def test_tarjan_finds_each_cycle_and_ignores_acyclic_parts() -> None:
    graph = {"a": ["b"], "b": ["c"], "c": ["a", "d"], "d": [], "e": ["e"], "f": ["d"]}
    components = strongly_connected(graph)
    assert sorted(c for c in components if len(c) > 1) == [["a", "b", "c"]]
    edges = [Edge(s, t, "", "x.py", 1) for s, ts in graph.items() for t in ts]
    found = {tuple(e.source for e in cycle) for cycle in cycles(edges)}
    assert found == {("a", "b", "c"), ("e",)}
