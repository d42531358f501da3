"""The layer rule of docs/architecture.md, checked on the import statements of every module.

- ``iag`` never imports ``explorer``; inside ``iag`` a module imports only
  from its own layer or the layers below it (point ops -> network -> weights
  -> inputs and data -> the door -> applications -> command lines).
- ``explorer`` uses only the library's public door modules, never a private
  name and never the network's internals (the model, its modules, the point
  ops, encodings).
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# Layers of iag, lowest first (a module may import from its layer and those before it).
LAYERS: tuple[tuple[str, ...], ...] = (
    ("iag.errors", "iag.constants", "iag.affordances", "iag.atomic", "iag.colours", "iag.corrupt", "iag.corrupt_pointcloud_c", "iag.metrics",
     "iag.piad_files", "iag.augment", "iag.orientation", "iag.imagenet_classes"),
    ("iag.ops", "iag.image_ops", "iag.grouped_mlp"),
    ("iag.backbones", "iag.folded_trunk", "iag.mixstyle", "iag.modules", "iag.model", "iag.losses"),
    ("iag.checkpoint",),
    ("iag.io", "iag.data", "iag.piad_c", "iag.synth", "iag.render"),
    ("iag.inference",),
    ("iag.studies", "iag.evaluate", "iag.corruption_suite", "iag.train", "iag.share_page", "iag.results",
     "iag.result_charts"),
    ("iag.cli",),
)
LAYER_OF = {module: level for level, modules in enumerate(LAYERS) for module in modules}
# What the explorer may import: the door (Grounder and its types) and the public readers, renders and studies.
EXPLORER_MAY_USE = frozenset({
    "iag", "iag.constants", "iag.affordances", "iag.errors", "iag.inference", "iag.io", "iag.colours", "iag.render", "iag.studies",
    "iag.corrupt", "iag.metrics", "iag.piad_files", "iag.orientation", "iag.share_page", "iag.results",
    "iag.result_charts",
})


def _imports(path: Path):
    """(imported module, names, line) of every import statement in ``path``."""
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module, [a.name for a in node.names], node.lineno
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, [], node.lineno


def _module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _top(module: str) -> str:
    return ".".join(module.split(".")[:2])


def test_every_library_module_has_a_layer():
    tops = {_top(_module_name(p)) for p in REPO.joinpath("iag").rglob("*.py")} - {"iag"}
    assert tops <= set(LAYER_OF), f"add to LAYERS (and docs/architecture.md): {sorted(tops - set(LAYER_OF))}"


def test_the_library_imports_downwards_only_and_never_the_explorer():
    problems = []
    for path in sorted(REPO.joinpath("iag").rglob("*.py")):
        here = _top(_module_name(path))
        for module, _, line in _imports(path):
            where = f"{path.relative_to(REPO)}:{line}"
            if module.split(".")[0] == "explorer":
                problems.append(f"{where} imports {module}")
            if module.split(".")[0] != "iag" or here == "iag":
                continue  # the package's own __init__ is the facade over every layer
            target = _top(module)
            if target == "iag":
                if here != "iag.cli":
                    problems.append(f"{where} imports the facade iag (only the command lines may)")
                continue
            if target != here and LAYER_OF[target] > LAYER_OF[here]:
                problems.append(f"{where}: {here} (layer {LAYER_OF[here]}) imports {target} (layer {LAYER_OF[target]})")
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
