"""Model comparison: every loaded model's heatmap for the current pair, side by side.

With several ``--checkpoint`` arguments (e.g. IAG and the paper's Baseline),
each model grounds the current image and boxes on the current cloud (the
cloud encoded once per model and kept); the scene shows one copy per model,
labelled with the checkpoint's name and its variant, and the ground truth
where the cloud has it.
"""

from __future__ import annotations

import math

import viser

from explorer.panels import escape_markdown
from explorer.studies import AllModels, follow_study_table, format_seconds, study_state
from explorer.session import ClientSession

__all__ = ["build_models_panel"]


def _table(study) -> str:
    rows = []
    for shown in study.cells:
        cell = shown.cell
        if cell is None:
            continue
        sim = "n/a" if cell.metrics is None or math.isnan(cell.metrics["SIM"]) else f"{cell.metrics['SIM']:.3f}"
        rows.append(f"| {escape_markdown(shown.title)} | {cell.affordance} {100 * cell.probability:.0f}% | {sim} |")
    head = f"Server **{format_seconds(study.seconds)}** (grounding {format_seconds(study.ground_seconds)})"
    return head + "\n\n| model | top-1 | SIM |\n|---|---|---|\n" + "\n".join(rows)


def build_models_panel(gui: viser.GuiApi, session: ClientSession) -> None:
    studies, context = study_state(session), session.context
    names = context.model_names

    with gui.add_folder("Compare models", expand_by_default=False):
        if len(names) < 2:
            gui.add_markdown(
                "One model is loaded. Start `iag-explore` with several `--checkpoint` arguments "
                "(e.g. IAG and the Baseline) to see their heatmaps side by side."
            )
        else:
            gui.add_markdown(f"{len(names)} models: " + ", ".join(f"**{escape_markdown(n)}**" for n in names))
        run = gui.add_button(f"Compare the {len(names)} models", icon=viser.Icon.LAYOUT_COLUMNS, disabled=len(names) < 2)
        table = gui.add_markdown("")

    @run.on_click
    def _(event) -> None:
        studies.ask(AllModels())

    def show(study) -> None:
        table.content = _table(study)

    follow_study_table(session, "models", show)
