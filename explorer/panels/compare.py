"""Ground-truth comparison: the GT of an affordance beside the prediction, the error, the pair's metrics.

The column compared is the image's affordance by default (for an uploaded
image without one, the predicted top-1), or any of the 17. Beside the
prediction the scene shows the ground truth or the error ``|pred - gt|`` in
the same colour map; the metrics are this pair's AUC and aIOU (percent), SIM
and MAE, computed as the PIAD protocol does (:func:`iag.metrics.per_sample_metrics`).
Only clouds with labels (PIAD point files) have a ground truth.
"""

from __future__ import annotations

import math

import numpy as np
import viser

from iag.constants import AFFORDANCES

from explorer.colors import heat_colors
from explorer.session import ClientSession
from explorer.state import COMPARE_VIEWS, IMAGE_AFFORDANCE

__all__ = ["build_compare_panel", "compare_values"]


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
        if not changes & {"grounding", "compare", "display", "cloud", "image"}:
            return
        prepared = state.prepared
        values, label = compare_values(session)
        if prepared is None or values is None:
            view.show_compare(None, None, state.point_size)
        else:
            view.show_compare(prepared.normalised, heat_colors(values, state.colormap), state.point_size, label)
        cloud = state.cloud
        if cloud is None or cloud.labels is None:
            metrics.content = "This cloud has no labels (upload a PIAD point file to compare)."
            return
        found = state.metrics()
        affordance = state.gt_affordance()
        if found is None:
            metrics.content = "No grounding to compare yet."
            return
        rows = " | ".join(_format(name, found[name]) for name in ("AUC", "aIOU", "SIM", "MAE"))
        note = ""
        if math.isnan(found["AUC"]):
            note = "\n\nAUC and aIOU are undefined: no point of this column reaches 0.5."
        metrics.content = f"Against **{affordance}**:\n\n| AUC | aIOU | SIM | MAE |\n|---|---|---|---|\n| {rows} |{note}"
