"""No import cycles inside kaoffline: every `import` of a kaoffline module, at the top of a file or
inside a function, is an edge, and the graph of modules must have no cycle."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# cli/ installs as kaoffline.cli (pyproject's package-dir)
PACKAGES = {"kaoffline": ROOT / "kaoffline", "kaoffline.cli": ROOT / "cli"}


def module_files() -> dict[str, Path]:
    modules = {}
    for prefix, folder in PACKAGES.items():
        for path in sorted(folder.rglob("*.py")):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join([prefix, *parts])] = path
    return modules


def runtime_nodes(tree: ast.AST):
    """Every node of `tree` but those under `if TYPE_CHECKING:`, which never run."""
    stack = [tree]
    while stack:
        node = stack.pop()
        yield node
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            stack.extend(node.orelse)
            continue
        stack.extend(ast.iter_child_nodes(node))


def imported_modules(name: str, path: Path, known: set[str]) -> set[str]:
    """The kaoffline modules `name` imports; `from pkg import sub` counts as importing pkg.sub."""
    is_package = path.name == "__init__.py"
    edges = set()
    for node in runtime_nodes(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            edges |= {a.name for a in node.names if a.name in known}
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = name.split(".") if is_package else name.split(".")[:-1]
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                if f"{target}.{alias.name}" in known:
                    edges.add(f"{target}.{alias.name}")
                elif target in known:
                    edges.add(target)
    # the top package's lazy export table is not an import of anything
    return edges - {name, "kaoffline"}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    colour = dict.fromkeys(graph, 0)  # 0 unseen, 1 on the stack, 2 done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        colour[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if colour[nxt] == 1:
                return stack[stack.index(nxt):] + [nxt]
            if colour[nxt] == 0 and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        colour[node] = 2
        return None

    for node in sorted(graph):
        if colour[node] == 0 and (cycle := visit(node)):
            return cycle
    return None


def import_graph() -> dict[str, set[str]]:
    files = module_files()
    return {name: imported_modules(name, path, set(files)) for name, path in files.items()}


def test_finder_sees_a_planted_cycle():
    # a -> b -> c -> a, beside an acyclic d -> a
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "d": {"a", "b"}}) is None


def test_graph_sees_lazy_imports_inside_functions():
    graph = import_graph()
    # kaoffline.policies.factory imports the scripted experts at its top; collect imports the
    # policy factory inside a worker function: both must be edges
    assert "kaoffline.policies.scripted" in graph["kaoffline.policies.factory"]
    assert "kaoffline.policies" in graph["kaoffline.collect.collector"]


def test_type_checking_imports_are_not_edges():
    # rundir annotates with the Trainer under TYPE_CHECKING; train imports rundir for real
    graph = import_graph()
    assert "kaoffline.rl.rundir" in graph["kaoffline.rl.train"]
    assert "kaoffline.rl.train" not in graph["kaoffline.rl.rundir"]


def test_no_import_cycle_inside_kaoffline():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])
