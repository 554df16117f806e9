"""Every module of service/ and workers/ imports without a cycle.

The graph is built from the source (every ``import``, at module level or inside a
function, since a function-level import that closes a cycle is still one); imports
under ``if TYPE_CHECKING:`` are left out because they never run.
"""

from __future__ import annotations

import ast
import graphlib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("service", "workers")


def _modules(root: Path) -> dict[str, tuple[Path, bool]]:
    """Dotted module name → (file, is a package's __init__)."""
    found = {}
    for package in PACKAGES:
        for path in (root / package).rglob("*.py"):
            parts = list(path.relative_to(root).with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            found[".".join(parts[:-1] if is_package else parts)] = (path, is_package)
    return found


def _runtime_nodes(tree: ast.AST):
    """Every node except those under ``if TYPE_CHECKING:``."""
    stack = [tree]
    while stack:
        node = stack.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            if (isinstance(child, ast.If) and isinstance(child.test, ast.Name | ast.Attribute)
                    and ast.unparse(child.test).endswith("TYPE_CHECKING")):
                stack.extend(child.orelse)
                continue
            stack.append(child)


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """Module → the modules of service/ and workers/ it imports."""
    modules = _modules(root)
    graph: dict[str, set[str]] = {}
    for name, (path, is_package) in modules.items():
        package = name.split(".") if is_package else name.split(".")[:-1]
        edges = graph.setdefault(name, set())
        for node in _runtime_nodes(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module
                if node.level:
                    base = ".".join(package[: len(package) - node.level + 1]
                                    + ([node.module] if node.module else []))
                # `from a import b` imports the module a.b when there is one, else a.
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base
                           for a in node.names]
            else:
                continue
            edges.update(t for t in targets if t in modules and t != name)
    return graph


def test_the_import_graph_is_built_from_every_module():
    graph = import_graph()
    assert "workers.pipeline" in graph and "service.app" in graph
    assert "workers.spec" in graph["workers.pipeline"]
    # Function-level imports count: runner imports the pipeline inside the forked child.
    assert "workers.pipeline" in graph["workers.runner"]
    # Subpackages count: the routers, the intake package, the context.
    assert "service.intake.door" in graph["service.routes.jobs"]
    assert "service.intake.prepare" in graph["service.intake.local"]
    assert "workers.zipsafe" in graph["service.intake.frames"]
    assert "workers.context" in graph["service.routes.deps"]


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (each holds a cycle)."""
    def reach(start: str) -> set[str]:
        seen, stack = set(), [start]
        while stack:
            for nxt in graph.get(stack.pop(), ()):
                if nxt not in seen:
                    seen.add(nxt)
                    stack.append(nxt)
        return seen

    reachable = {m: reach(m) for m in graph}
    components = {frozenset(m2 for m2 in reachable[m] if m in reachable[m2]) for m in graph
                  if m in reachable[m]}
    return sorted(sorted(c) for c in components if len(c) > 1)


def test_cycles_are_found():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": {"e"}}
    assert _cycles(graph) == [["a", "b", "c"]]


def test_no_import_cycles_in_service_and_workers():
    graph = import_graph()
    assert _cycles(graph) == []
    graphlib.TopologicalSorter(graph).prepare()  # raises CycleError on any cycle


def test_trimesh_checks_its_caches_with_xxhash():
    """trimesh hashes whole arrays to verify its caches; without ``xxhash`` (a
    dependency of the project for that reason) it falls back to hashlib's blake2b,
    which costs a large share of a million-face export."""
    import trimesh.caching

    assert trimesh.caching.hash_fast is not trimesh.caching.hash_fallback
