"""Robustness (the paper's supplement C.8): the current pair with its cloud corrupted.

The corruptions of ``iag-eval --corrupt`` (:mod:`iag.corrupt`): ``rotate``
(largest angle as a fraction of pi), ``partial`` (share of the points cut
away by a random plane), ``jitter`` (noise as a fraction of the cloud's
scale) and ``dropout`` (share of the points removed), seeded. The scene
shows the clean cloud, the corrupted one with its heatmap and, where the
cloud has ground truth, the truth at the kept points; the table gives both
pairs' AUC, aIOU, SIM and MAE. Moving the level re-grounds at once.
"""

from __future__ import annotations

import math

import viser

from iag.corrupt import CORRUPTIONS, DEFAULT_LEVELS

from explorer.panels import user_event
from explorer.studies import Corruptions, follow_study_table, format_seconds, study_state
from explorer.session import ClientSession

__all__ = ["build_robustness_panel", "LEVEL_RANGES", "metrics_table"]

# (low, high, step) of the level slider per kind; partial and dropout keep some points.
LEVEL_RANGES: dict[str, tuple[float, float, float]] = {
    "rotate": (0.0, 1.0, 0.05),
    "partial": (0.0, 0.9, 0.05),
    "jitter": (0.0, 0.05, 0.0025),
    "dropout": (0.0, 0.95, 0.05),
}
_HINTS = {
    "rotate": "largest rotation angle, as a fraction of pi",
    "partial": "share of the points cut away by a random plane",
    "jitter": "noise standard deviation, as a fraction of the cloud's scale",
    "dropout": "share of the points removed at random",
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
    first = CORRUPTIONS[1]  # partial: the case the paper's supplement shows
    low, high, step = LEVEL_RANGES[first]

    with gui.add_folder("Robustness", expand_by_default=False):
        gui.add_markdown("The current pair with its cloud corrupted, as `iag-eval --corrupt` does.")
        kind = gui.add_dropdown("Corruption", CORRUPTIONS, initial_value=first)
        level = gui.add_slider("Level", low, high, step, DEFAULT_LEVELS[first], hint=_HINTS[first])
        seed = gui.add_number("Seed", 0, min=0, max=1_000_000, step=1, hint="the same seed, the same corruption")
        show = gui.add_button("Corrupt the cloud", icon=viser.Icon.BOLT)
        sweep = gui.add_button("All four at their default levels", icon=viser.Icon.LAYOUT_GRID)
        table = gui.add_markdown("")

    syncing = [False]  # True while the server moves the slider (its callback then does nothing)

    def request() -> Corruptions:
        return Corruptions((kind.value,), (float(level.value),), int(seed.value))

    def showing_one() -> bool:
        study = studies.study
        return study is not None and study.kind == "robustness" and len(study.request.kinds) == 1

    @kind.on_update
    def _(event) -> None:
        lo, hi, st = LEVEL_RANGES[kind.value]
        syncing[0] = True
        try:
            level.min, level.max, level.step = lo, hi, st
            level.value = DEFAULT_LEVELS[kind.value]
            level.hint = _HINTS[kind.value]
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
        studies.ask(Corruptions(CORRUPTIONS, None, int(seed.value)))

    def show(study) -> None:
        table.content = metrics_table(study)

    follow_study_table(session, "robustness", show)
