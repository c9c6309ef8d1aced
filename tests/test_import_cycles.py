"""No import cycles inside kaoffline, and the layering of kaoffline/__init__.py's docstring: every
`import` of a kaoffline module, at the top of a file or inside a function, is an edge; the graph of
modules must have no cycle, and no edge may go from a layer to a later one."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# cli/ installs as kaoffline.cli (pyproject's package-dir)
PACKAGES = {"kaoffline": ROOT / "kaoffline", "kaoffline.cli": ROOT / "cli"}

# The layers, earliest first: a module may import its own layer and earlier ones. A module's
# layer is that of its name under kaoffline (kaoffline.data.schema: "data").
LAYERS: list[tuple[str, ...]] = [
    ("errors", "settings", "cpu", "subnormals", "plotting", "lazy"),  # import no stage (settings: errors)
    ("envs",),
    ("data", "locks"),  # locks' refusals are DataErrors, and data.convert takes a lock
    ("credit",),
    ("policies",),
    ("predictor",),
    ("render",),  # before collect: `ka collect --camera` films with render.scene's camera
    ("collect",),
    ("annotate",),
    ("rl",),
    ("evaluate",),
    ("frames",),
    ("reproduce",),
    ("cli",),  # the `ka` commands, after every stage
]
STAGES = tuple(names[0] for names in LAYERS[1:-1])  # kaoffline/__init__.py's list, in its order
# (importer, imported) -> why: upward edges kept on purpose; none today
EXCEPTIONS: dict[tuple[str, str], str] = {}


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
                return stack[stack.index(nxt) :] + [nxt]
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


def layer_index(layers: list[tuple[str, ...]]) -> dict[str, int]:
    return {top: i for i, names in enumerate(layers) for top in names}


def layer_of(module: str, index: dict[str, int]) -> int | None:
    """The layer of `module` (None: unplaced); the bare top package is in none (its lazy export
    table imports nothing)."""
    parts = module.split(".")
    return index.get(parts[1]) if len(parts) > 1 else None


def upward_imports(
    graph: dict[str, set[str]], layers: list[tuple[str, ...]], exceptions=frozenset()
) -> tuple[list[tuple[str, str]], list[str]]:
    """(edges from a layer to a later one, but `exceptions`; the modules in no layer)."""
    index = layer_index(layers)
    layer = {m: layer_of(m, index) for m in {*graph, *(b for targets in graph.values() for b in targets)}}
    unplaced = sorted(m for m in graph if m != "kaoffline" and layer[m] is None)
    upward = sorted(
        (a, b)
        for a, targets in graph.items()
        for b in targets
        if None not in (layer[a], layer[b]) and layer[b] > layer[a] and (a, b) not in exceptions
    )
    return upward, unplaced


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


def test_checker_reports_a_planted_upward_import():
    # envs is before data: envs.replay importing data.schema is upward, the reverse is allowed,
    # and imports inside one layer (data.convert -> locks) or into the foundation are allowed
    graph = {
        "kaoffline.envs.replay": {"kaoffline.data.schema", "kaoffline.envs.fetch"},
        "kaoffline.envs.fetch": {"kaoffline.errors"},
        "kaoffline.data.schema": {"kaoffline.errors"},
        "kaoffline.data.convert": {"kaoffline.locks", "kaoffline.envs.fetch"},
        "kaoffline.locks": {"kaoffline.data.schema"},
        "kaoffline.errors": set(),
        "kaoffline.newthing": set(),
    }
    upward, unplaced = upward_imports(graph, LAYERS)
    assert upward == [("kaoffline.envs.replay", "kaoffline.data.schema")] and unplaced == ["kaoffline.newthing"]
    edge = ("kaoffline.envs.replay", "kaoffline.data.schema")
    assert upward_imports(graph, LAYERS, {edge})[0] == []
    # a foundation module importing a stage is upward too
    up = ("kaoffline.errors", "kaoffline.envs")
    assert upward_imports({up[0]: {up[1]}}, LAYERS)[0] == [up]


def test_layers_name_every_stage_of_the_docstring_in_its_order():
    doc = ast.get_docstring(ast.parse((ROOT / "kaoffline/__init__.py").read_text()))
    assert tuple(re.findall(r"^    (\w+) {2,}\S", doc, flags=re.M)) == STAGES
    assert {f"kaoffline.{top}" for names in LAYERS for top in names} <= set(module_files())


def test_every_import_goes_to_the_same_or_an_earlier_layer():
    graph = import_graph()
    assert set(EXCEPTIONS) <= {(a, b) for a, targets in graph.items() for b in targets}, "a stale exception"
    upward, unplaced = upward_imports(graph, LAYERS, set(EXCEPTIONS))
    assert not unplaced, f"modules in no layer of LAYERS: {unplaced}"
    assert not upward, "imports of a later layer (kaoffline/__init__.py's order): " + ", ".join(
        f"{a} -> {b}" for a, b in upward
    )
