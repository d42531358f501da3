"""Ground-truth comparison: the GT of an affordance beside the prediction, the error, the pair's metrics.

The column compared is the image's affordance by default (a dataset image's
from its file name; an upload's once the user names it under Heatmap ›
Photo's affordance: until then nothing is compared, never the model's own
guess), or any of the 17. Beside the
prediction the scene shows the ground truth or the error ``|pred - gt|`` in
the same colour map; the metrics are this pair's AUC and aIOU (percent), SIM
and MAE, computed as the PIAD protocol does (:func:`iag.evaluation.metrics.per_sample_metrics`).
Only clouds with labels (PIAD point files) have a ground truth.
"""

from __future__ import annotations

import math

import numpy as np
import viser

from iag.constants import AFFORDANCES

from explorer.colors import heat_colors
from explorer.glossary import term
from explorer.session import ClientSession
from explorer.state import COMPARE_VIEWS, IMAGE_AFFORDANCE

__all__ = ["build_compare_panel", "compare_values", "metrics_text", "NEEDS_AFFORDANCE"]

NEEDS_AFFORDANCE = (
    "No ground truth compared: this photo's affordance is **unknown**. Name it under Heatmap › Photo's affordance "
    "(or choose a column above) to see the cloud's ground truth of it beside the prediction and this pair's "
    f"{term('AUC')}, {term('aIOU')}, {term('SIM')} and {term('MAE')}."
)


def compare_values(session: ClientSession) -> tuple[np.ndarray | None, str]:
    """``([N] values, label)`` of the comparison cloud under the current view; None when there is nothing to show."""
    state = session.state
    truth = state.ground_truth()
    affordance = state.gt_affordance()
    if truth is None or state.compare_view == "hidden":
        return None, ""
    if state.compare_view == "ground truth":
        return truth, f"ground truth: {affordance}"
    result = state.current_result()
    if result is None or result.grounding.heatmap.shape != truth.shape:
        return None, ""
    return np.abs(result.grounding.heatmap - truth), f"|prediction - ground truth| ({affordance})"


def _format(name: str, value: float) -> str:
    if math.isnan(value):
        return "n/a"
    return f"{value:.2f}" if name in ("AUC", "aIOU") else f"{value:.3f}"


def build_compare_panel(gui: viser.GuiApi, session: ClientSession) -> None:
    state, view = session.state, session.view

    with gui.add_folder("Ground truth"):
        column = gui.add_dropdown("Affordance", (IMAGE_AFFORDANCE, *AFFORDANCES), initial_value=state.gt_column)
        beside = gui.add_dropdown("Beside the prediction", COMPARE_VIEWS, initial_value=state.compare_view)
        metrics = gui.add_markdown("")

    @column.on_update
    def _(event) -> None:
        state.set_gt_column(column.value)
        session.changed("compare")

    @beside.on_update
    def _(event) -> None:
        state.set_compare_view(beside.value)
        session.changed("compare")

    @session.on_redraw
    def _(changes: frozenset[str]) -> None:
        if not changes & {"grounding", "compare", "display", "cloud", "image", "photo_affordance"}:
            return
        prepared = state.prepared
        values, label = compare_values(session)
        if prepared is None or values is None:
            view.show_compare(None, None, state.point_size)
        else:
            view.show_compare(prepared.normalised, heat_colors(values, state.colormap), state.point_size, label)
        metrics.content = metrics_text(state)


def metrics_text(state) -> str:
    """The Ground truth folder's text: the pair's metrics against the compared column, or what they would need."""
    cloud = state.cloud
    if cloud is None or cloud.labels is None:
        return ("This cloud has no labels, so there is no ground truth to compare: a PIAD point file carries them "
                "(upload one, or pick a dataset cloud).")
    affordance = state.gt_affordance()
    if affordance is None:
        return NEEDS_AFFORDANCE
    found = state.metrics()
    if found is None:
        return "No grounding to compare yet."
    head = " | ".join(term(name) for name in ("AUC", "aIOU", "SIM", "MAE"))
    rows = " | ".join(_format(name, found[name]) for name in ("AUC", "aIOU", "SIM", "MAE"))
    note = ""
    if math.isnan(found["AUC"]):
        note = "\n\nAUC and aIOU are undefined: no point of this column reaches 0.5."
    return f"Against **{affordance}**:\n\n| {head} |\n|---|---|---|---|\n| {rows} |{note}"
