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
    ("iag.errors", "iag.constants", "iag.affordances", "iag.atomic", "iag.render.colours", "iag.data.corrupt", "iag.data.corrupt_pointcloud_c", "iag.evaluation.metrics",
     "iag.data.piad_files", "iag.data.augment", "iag.data.orientation", "iag.network.imagenet_classes"),
    ("iag.network.ops", "iag.network.image_ops", "iag.network.grouped_mlp"),
    ("iag.network.backbones", "iag.network.folded_trunk", "iag.train.mixstyle", "iag.modules", "iag.network.model", "iag.train.losses"),
    ("iag.network.checkpoint",),
    ("iag.data.io", "iag.data", "iag.data.piad_c", "iag.synth", "iag.render"),
    ("iag.inference",),
    ("iag.evaluation.studies", "iag.evaluate", "iag.evaluation.corruption_suite", "iag.train", "iag.render.share_page", "iag.evaluation.results",
     "iag.evaluation.result_charts"),
    ("iag.cli",),
)
LAYER_OF = {module: level for level, modules in enumerate(LAYERS) for module in modules}
# What the explorer may import: the door (Grounder and its types) and the public readers, renders and studies.
EXPLORER_MAY_USE = frozenset({
    "iag", "iag.constants", "iag.affordances", "iag.errors", "iag.inference", "iag.data.io", "iag.render.colours", "iag.render", "iag.evaluation.studies",
    "iag.data.corrupt", "iag.evaluation.metrics", "iag.data.piad_files", "iag.data.orientation", "iag.render.share_page", "iag.evaluation.results",
    "iag.evaluation.result_charts",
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
