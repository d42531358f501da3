"""Robustness (the paper's supplement C.8): the current pair with its cloud corrupted.

The corruptions of ``iag-eval --corrupt`` (:mod:`iag.data.corrupt`): PointCloud-C's
seven (scale, jitter, rotate, dropout_global, dropout_local, add_global,
add_local) at their severities 0-4, as PIAD-C uses them, and four of our own
with a free level: ``rotate_so3`` (largest angle as a fraction of pi),
``partial`` (share of the points cut away by a random plane),
``jitter_relative`` (noise as a fraction of the cloud's scale) and
``dropout`` (share of the points removed), seeded. The scene shows the clean
cloud, the corrupted one with its heatmap and, where the cloud has ground
truth, the truth at the kept points (0 at added points); the table gives both
pairs' AUC, aIOU, SIM and MAE. Moving the level re-grounds at once. For a
PointCloud-C kind, one button shows it at all five levels and another all
seven at the chosen level.
"""

from __future__ import annotations

import math

import viser

from iag.data.corrupt import CORRUPTIONS, DEFAULT_LEVELS, OWN_CORRUPTIONS, POINTCLOUD_C, POINTCLOUD_C_LEVELS

from explorer.panels import user_event
from explorer.studies import Corruptions, follow_study_table, format_seconds, study_state
from explorer.session import ClientSession

__all__ = ["build_robustness_panel", "LEVEL_RANGES", "metrics_table"]

# (low, high, step) of the level slider per kind; partial and dropout keep some points.
LEVEL_RANGES: dict[str, tuple[float, float, float]] = {
    "rotate_so3": (0.0, 1.0, 0.05),
    "partial": (0.0, 0.9, 0.05),
    "jitter_relative": (0.0, 0.05, 0.0025),
    "dropout": (0.0, 0.95, 0.05),
    **{kind: (float(POINTCLOUD_C_LEVELS[0]), float(POINTCLOUD_C_LEVELS[-1]), 1.0) for kind in POINTCLOUD_C},
}
_HINTS = {
    "rotate_so3": "largest rotation angle, as a fraction of pi",
    "partial": "share of the points cut away by a random plane",
    "jitter_relative": "noise standard deviation, as a fraction of the cloud's scale",
    "dropout": "share of the points removed at random",
    "scale": "PointCloud-C severity 0-4: each axis scaled within [1/s, s], s = 1.6 .. 2.0",
    "jitter": "PointCloud-C severity 0-4: Gaussian noise, sigma 0.01 .. 0.05",
    "rotate": "PointCloud-C severity 0-4: Euler angles up to 6 .. 30 degrees per axis",
    "dropout_global": "PointCloud-C severity 0-4: 25% .. 75% of the points removed at random",
    "dropout_local": "PointCloud-C severity 0-4: 100 .. 500 points removed in 1-7 local clusters",
    "add_global": "PointCloud-C severity 0-4: 10 .. 50 points added in the unit ball (truth 0)",
    "add_local": "PointCloud-C severity 0-4: 100 .. 500 points added in 1-7 clusters (truth 0)",
}


def _value(name: str, value: float) -> str:
    if math.isnan(value):
        return "n/a"
    return f"{value:.2f}" if name in ("AUC", "aIOU") else f"{value:.3f}"


def metrics_table(study) -> str:
    """Markdown: each condition's top-1 and, with ground truth, its AUC, aIOU (percent), SIM and MAE."""
    rows = []
    truth = False
    for shown in study.cells:
        cell = shown.cell
        if cell is None:
            continue
        top = f"{cell.affordance} {100 * cell.probability:.0f}%"
        if cell.metrics is None:
            rows.append(f"| {cell.name} | {top} | | | | |")
        else:
            truth = True
            values = " | ".join(_value(name, cell.metrics[name]) for name in ("AUC", "aIOU", "SIM", "MAE"))
            rows.append(f"| {cell.name} | {top} | {values} |")
    head = f"Server **{format_seconds(study.seconds)}** (corrupting, encoding, grounding)"
    note = "" if truth else "\n\nNo ground truth: the cloud has no labels for this affordance."
    return head + "\n\n| cloud | top-1 | AUC | aIOU | SIM | MAE |\n|---|---|---|---|---|---|\n" + "\n".join(rows) + note


def build_robustness_panel(gui: viser.GuiApi, session: ClientSession) -> None:
    studies = study_state(session)
    first = "partial"  # the case the paper's supplement shows
    low, high, step = LEVEL_RANGES[first]

    with gui.add_folder("Robustness", expand_by_default=False):
        gui.add_markdown("The current pair with its cloud corrupted, as `iag-eval --corrupt` does.")
        kind = gui.add_dropdown("Corruption", CORRUPTIONS, initial_value=first)
        level = gui.add_slider("Level", low, high, step, DEFAULT_LEVELS[first], hint=_HINTS[first])
        seed = gui.add_number("Seed", 0, min=0, max=1_000_000, step=1, hint="the same seed, the same corruption")
        show = gui.add_button("Corrupt the cloud", icon=viser.Icon.BOLT)
        sweep = gui.add_button("Our four at their default levels", icon=viser.Icon.LAYOUT_GRID)
        all_levels = gui.add_button("This kind at levels 0-4", icon=viser.Icon.LAYOUT_GRID, disabled=first not in POINTCLOUD_C,
                                    hint="a PointCloud-C kind at each of its five severities")
        all_kinds = gui.add_button("All seven PointCloud-C at this level", icon=viser.Icon.LAYOUT_GRID,
                                   disabled=first not in POINTCLOUD_C, hint="PIAD-C's seven corruptions at the chosen severity")
        table = gui.add_markdown("")

    syncing = [False]  # True while the server moves the slider (its callback then does nothing)

    def chosen_level() -> float | int:
        return int(round(level.value)) if kind.value in POINTCLOUD_C else float(level.value)

    def request() -> Corruptions:
        return Corruptions((kind.value,), (chosen_level(),), int(seed.value))

    def showing_one() -> bool:
        study = studies.study
        if study is None or study.kind != "robustness" or len(study.request.kinds) != 1:
            return False
        levels = study.request.levels
        return levels is None or not isinstance(levels[0], (tuple, list))  # not one kind at all its levels

    @kind.on_update
    def _(event) -> None:
        lo, hi, st = LEVEL_RANGES[kind.value]
        syncing[0] = True
        try:
            level.min, level.max, level.step = lo, hi, st
            level.value = DEFAULT_LEVELS[kind.value]
            level.hint = _HINTS[kind.value]
            all_levels.disabled = all_kinds.disabled = kind.value not in POINTCLOUD_C
        finally:
            syncing[0] = False
        if user_event(event) and showing_one():
            studies.ask(request())

    @level.on_update
    def _(event) -> None:
        # Live: while the one-corruption view is shown, the level moves the heatmap.
        if not syncing[0] and user_event(event) and showing_one():
            studies.ask(request())

    @seed.on_update
    def _(event) -> None:
        if user_event(event) and showing_one():
            studies.ask(request())

    @show.on_click
    def _(event) -> None:
        studies.ask(request())

    @sweep.on_click
    def _(event) -> None:
        studies.ask(Corruptions(OWN_CORRUPTIONS, None, int(seed.value)))

    @all_levels.on_click
    def _(event) -> None:
        if kind.value in POINTCLOUD_C:
            studies.ask(Corruptions((kind.value,), (POINTCLOUD_C_LEVELS,), int(seed.value)))

    @all_kinds.on_click
    def _(event) -> None:
        if kind.value in POINTCLOUD_C:
            studies.ask(Corruptions(POINTCLOUD_C, (chosen_level(),) * len(POINTCLOUD_C), int(seed.value)))

    def show(study) -> None:
        table.content = metrics_table(study)

    follow_study_table(session, "robustness", show)
