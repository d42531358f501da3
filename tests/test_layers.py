"""The layout of docs/architecture.md, checked on the import statements of every module.

- ``iag`` never imports ``explorer``; inside ``iag`` a package imports only from the layers below it
  (the core modules -> network -> data -> the door -> evaluation, rendering, synthesis -> training ->
  command lines), never from one beside it in its own layer.
- No two modules import each other, directly or round a longer circle (imports inside functions count:
  they are circles all the same, only later).
- No module imports another module's private name (a leading underscore); tests aside.
- ``explorer`` uses only the library's public door modules, never a private
  name and never the network's internals (the model, its modules, the point
  ops, encodings).
"""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import REPO
# Where modules live that these rules cover (tests aside).
TREES = ("iag", "explorer", "benchmarks", "scripts")

# Layers of iag, lowest first. A package imports only from layers before its own; the core modules of layer 0
# (small, used by every layer) may import each other.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("iag.errors", "iag.constants", "iag.affordances", "iag.atomic"),
    ("iag.network",),
    ("iag.data",),
    ("iag.inference",),
    ("iag.evaluation", "iag.render", "iag.synth"),
    ("iag.train",),
    ("iag.cli",),
)
LAYER_OF = {package: level for level, packages in enumerate(LAYERS) for package in packages}
# What the explorer may import: the door (Grounder and its types) and the public readers, renders and studies.
EXPLORER_MAY_USE = frozenset({
    "iag", "iag.constants", "iag.affordances", "iag.errors", "iag.inference", "iag.data.io", "iag.render",
    "iag.render.colours", "iag.render.share_page", "iag.evaluation.studies", "iag.data.corrupt", "iag.evaluation.metrics",
    "iag.data.piad_files", "iag.data.orientation", "iag.evaluation.results", "iag.evaluation.result_charts",
})


def _imports(path: Path):
    """(imported module, names, line) of every import statement in ``path``, inside functions too."""
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module, [a.name for a in node.names], node.lineno
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, [], node.lineno


def _module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _package(module: str) -> str:
    """The layered unit a module belongs to: ``iag.network.model`` -> ``iag.network``; a core module is its own."""
    return ".".join(module.split(".")[:2])


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for tree in TREES for p in sorted(REPO.joinpath(tree).rglob("*.py"))}


def test_every_library_module_has_a_layer():
    packages = {_package(_module_name(p)) for p in REPO.joinpath("iag").rglob("*.py")} - {"iag"}
    assert packages <= set(LAYER_OF), f"add to LAYERS (and docs/architecture.md): {sorted(packages - set(LAYER_OF))}"


def test_the_library_imports_downwards_only_and_never_the_explorer():
    problems = []
    for path in sorted(REPO.joinpath("iag").rglob("*.py")):
        here = _package(_module_name(path))
        for module, _, line in _imports(path):
            where = f"{path.relative_to(REPO)}:{line}"
            if module.split(".")[0] == "explorer":
                problems.append(f"{where} imports {module}")
            if module.split(".")[0] != "iag" or here == "iag":
                continue  # the package's own __init__ is the facade over every layer
            target = _package(module)
            if target == "iag":
                if here != "iag.cli":
                    problems.append(f"{where} imports the facade iag (only the command lines may)")
                continue
            if target == here or LAYER_OF[target] == LAYER_OF[here] == 0:
                continue
            if LAYER_OF[target] >= LAYER_OF[here]:
                problems.append(f"{where}: {here} (layer {LAYER_OF[here]}) imports {target} (layer {LAYER_OF[target]})")
    assert not problems, "\n".join(problems)


def _import_graph() -> dict[str, set[str]]:
    """Module -> the modules it imports (``from a.b import c`` names a.b, and a.b.c when c is a module)."""
    modules = _modules()
    graph = {name: set() for name in modules}
    for name, path in modules.items():
        for module, names, _ in _imports(path):
            for target in (module, *(f"{module}.{n}" for n in names)):
                if target in modules and target != name:
                    graph[name].add(target)
    return graph


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected parts of ``graph`` with more than one module (Tarjan's algorithm, iteratively)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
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
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                part = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    part.append(member)
                    if member == node:
                        break
                if len(part) > 1:
                    found.append(sorted(part))
    return found


def test_the_circle_finder_finds_a_circle():
    """The finder on a made-up graph: a -> b -> c -> a is one circle, d -> a hangs off it, e imports itself only."""
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert _circles(graph) == [["a", "b", "c"]]
    assert _circles({"a": {"b"}, "b": set()}) == []


def test_no_module_imports_another_that_imports_it_back():
    circles = _circles(_import_graph())
    assert not circles, "import circles:\n" + "\n".join(" <-> ".join(c) for c in circles)


def test_no_private_name_is_imported_across_modules():
    """A shared helper gets a public name in its one home (tests, which may reach in, are not checked; nor are
    other packages' private parts, which explorer/viser_private.py alone reaches, as tests/test_viser_private.py
    checks)."""
    problems = []
    for path in _modules().values():
        for module, names, line in _imports(path):
            if module.split(".")[0] not in TREES:
                continue
            private = [n for n in names if n.startswith("_") and not n.startswith("__")]
            private += [part for part in module.split(".") if part.startswith("_") and not part.startswith("__")]
            problems += [f"{path.relative_to(REPO)}:{line} imports {module}.{n}" if n in names else
                         f"{path.relative_to(REPO)}:{line} imports the private module {module}" for n in private]
    assert not problems, "\n".join(problems)


def test_the_explorer_uses_only_the_librarys_door():
    problems = []
    for path in sorted(REPO.joinpath("explorer").rglob("*.py")):
        where = lambda line: f"{path.relative_to(REPO)}:{line}"  # noqa: E731
        for module, names, line in _imports(path):
            if module.split(".")[0] != "iag":
                continue
            if module not in EXPLORER_MAY_USE:
                problems.append(f"{where(line)} imports {module}")
            problems += [f"{where(line)} imports the private {module}.{n}" for n in names if n.startswith("_")]
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            # Reaching into an encoding ties the app to the network's layout (PreparedCloud.sa3_centres exists).
            if isinstance(node, ast.Attribute) and node.attr in ("encoding", "network_points"):
                problems.append(f"{where(node.lineno)} reads .{node.attr}")
    assert not problems, "\n".join(problems)


def _explorer_imports() -> dict[str, list[tuple[str, list[str], int]]]:
    """explorer module -> its imports of other explorer modules (module, names, line); lazy imports included."""
    found = {}
    for path in sorted(REPO.joinpath("explorer").rglob("*.py")):
        here = _module_name(path)
        found[here] = [(m, names, line) for m, names, line in _imports(path) if m.split(".")[0] == "explorer" and m != here]
    return found


def test_the_explorer_has_no_import_circles():
    """Following the imports between explorer modules never leads back to where it started (explorer.app and
    explorer.launch once imported each other)."""
    modules = _explorer_imports()
    edges = {here: {m for m, _, _ in imports if m in modules} for here, imports in modules.items()}
    # A package's __init__ is reached through its modules' names; an edge to it is an edge to the package itself.
    problems = []
    for start in edges:
        stack, seen = [(start, (start,))], set()
        while stack:
            node, path = stack.pop()
            for nxt in edges.get(node, ()):
                if nxt == start and not start.startswith(nxt + ".") and not nxt.startswith(start + "."):
                    problems.append(" -> ".join((*path, nxt)))
                elif nxt not in seen:
                    seen.add(nxt)
                    stack.append((nxt, (*path, nxt)))
    assert not problems, "\n".join(sorted(set(problems)))


def test_the_explorer_imports_no_private_name_of_another_module():
    problems = [f"{here}:{line} imports {module}.{name}"
                for here, imports in _explorer_imports().items() for module, names, line in imports
                for name in names if name.startswith("_") and not name.startswith("__")]
    assert not problems, "\n".join(problems)


def test_no_explorer_module_is_over_700_lines():
    long = {str(p.relative_to(REPO)): n for p in REPO.joinpath("explorer").rglob("*.py")
            if (n := len(p.read_text().splitlines())) > 700}
    assert not long, long
