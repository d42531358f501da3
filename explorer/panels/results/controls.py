"""The Results tab's controls, built top to bottom in the order the user reads them, each wired to the panel's
method it calls.

A part of :class:`~explorer.panels.results.panel.ResultsPanel` (a mixin): it works on the panel's shared
state and controls (``self.shown``, ``self.lock``, ``self.session``, the control handles).
"""

from __future__ import annotations

import numpy as np
import viser

from iag.data.corrupt import CORRUPTIONS, DEFAULT_LEVELS
from iag.evaluation.metrics import METRIC_NAMES
from iag.evaluation.results import ALL

from explorer.panels import escape_markdown, user_event
from explorer.panels.results.shown import CLEAN, ORDERS, CHARTS, MAX_UPLOAD_NOTE
from explorer.panels.robustness import LEVEL_RANGES

__all__ = ["ResultsControls"]


class ResultsControls:
    """Builds the tab's controls (as attributes of the panel) and wires their callbacks."""

    def _build(self, gui: viser.GuiApi) -> None:
        names = self.context.model_names
        with gui.add_folder("Split results"):
            if self.catalog is None or self.sources is None:
                self.what = gui.add_markdown("No dataset is open: results need a dataset (`--data`).")
            else:
                self.what = gui.add_markdown(
                    f"**{escape_markdown(self.catalog.root.name)}** / {self.catalog.setting}, test split, "
                    "as `iag-eval` evaluates it."
                )
            self.model = gui.add_dropdown("Model", names, initial_value=self.session.state.model, visible=len(names) > 1)
            self.corruption = gui.add_dropdown("Corruption", (CLEAN, *CORRUPTIONS), hint="as iag-eval --corrupt KIND:LEVEL")
            low, high, step = LEVEL_RANGES["partial"]
            self.level = gui.add_slider("Level", low, high, step, DEFAULT_LEVELS["partial"], visible=False)
            self.seed = gui.add_number("Seed", 0, min=0, max=1_000_000, step=1, visible=False, hint="iag-eval --seed")
            self.evaluate_button = gui.add_button("Evaluate", icon=viser.Icon.PLAYER_PLAY)
            self.cancel_button = gui.add_button("Cancel", icon=viser.Icon.PLAYER_STOP, color="red", visible=False)
            self.progress = gui.add_progress_bar(0.0, visible=False, animated=False)
            self.progress_text = gui.add_markdown("")
            self.path = gui.add_text("Results file", "", hint="RESULTS.json written by iag-eval --out: a path on the server, under the data folder, the results cache or the folder iag-explore started in (upload other files)")
            self.load_button = gui.add_button("Load results", icon=viser.Icon.FILE_IMPORT)
            self.upload_button = gui.add_upload_button(
                "Upload results (.json)", icon=viser.Icon.UPLOAD, mime_type="application/json", hint=MAX_UPLOAD_NOTE
            )
            self.overall = gui.add_markdown("No results yet: **Evaluate**, or load iag-eval's results.")
        with gui.add_folder("Charts") as self.charts_folder:
            self.metric = gui.add_dropdown("Metric", METRIC_NAMES, initial_value="AUC", hint="of the charts and the ranking")
            blank = np.full((40, 160, 3), 255, dtype=np.uint8)
            self.bars_affordance = gui.add_image(blank, label="per affordance", format="png")
            self.bars_object = gui.add_image(blank, label="per object", format="png")
            self.histogram = gui.add_image(blank, label="per pair", format="png")
            self.confusion = gui.add_image(blank, label="predicted top-1 vs true affordance", format="png")
        with gui.add_folder("Ranked pairs"):
            self.order = gui.add_dropdown("Order", ORDERS)
            self.object_filter = gui.add_dropdown("Object", (ALL,))
            self.affordance_filter = gui.add_dropdown("Affordance", (ALL,))
            self.table = gui.add_markdown("")
            self.rank = gui.add_number("Rank", 1, min=1, max=1, step=1)
            self.open_button = gui.add_button("Open pair", icon=viser.Icon.EYE)
            self.open_worst_button = gui.add_button("Open worst pair", icon=viser.Icon.ALERT_TRIANGLE)
            self.opened_text = gui.add_markdown("")
            self.back_button = gui.add_button("Back to results", icon=viser.Icon.ARROW_BACK, visible=False)
            self.input_button = gui.add_button(
                "Back to my input", icon=viser.Icon.ARROW_BACK_UP, visible=False,
                hint="the image, boxes, cloud, orientation and view you had before opening a pair",
            )
        with gui.add_folder("Two models", expand_by_default=False, visible=len(names) > 1):
            others = tuple(n for n in names if n != self.session.state.model) or names
            self.against = gui.add_dropdown("Against", others)
            self.compare_button = gui.add_button("Compare the models", icon=viser.Icon.ARROWS_DIFF)
            self.compare_text = gui.add_markdown("")
            self.scatter = gui.add_image(blank, label="per-pair AUC", format="png", visible=False)
            self.different = gui.add_markdown("")
            self.different_rank = gui.add_number("Rank (most different)", 1, min=1, max=1, step=1)
            self.open_different_button = gui.add_button("Open this pair", icon=viser.Icon.EYE)
        with gui.add_folder("Export", expand_by_default=False):
            self.chart_choice = gui.add_dropdown("Chart", CHARTS)
            self.chart_button = gui.add_button("Download chart (PNG)", icon=viser.Icon.DOWNLOAD)
            self.csv_button = gui.add_button("Download ranked table (CSV)", icon=viser.Icon.FILE_DOWNLOAD)
        self._wire()

    def _wire(self) -> None:
        @self.corruption.on_update
        def _(event) -> None:
            kind = self.corruption.value
            clean = kind == CLEAN
            self.level.visible = self.seed.visible = not clean
            if not clean:
                low, high, step = LEVEL_RANGES[kind]
                self.level.min, self.level.max, self.level.step = low, high, step
                self.level.value = DEFAULT_LEVELS[kind]

        @self.evaluate_button.on_click
        def _(event) -> None:
            self.start_evaluation()

        @self.cancel_button.on_click
        def _(event) -> None:
            self.cancel()

        @self.load_button.on_click
        def _(event) -> None:
            self.load_path(self.path.value)

        @self.upload_button.on_upload
        def _(event) -> None:
            upload = self.upload_button.value
            self.load_upload(upload.content, upload.name)

        for control in (self.metric, self.order, self.object_filter, self.affordance_filter):
            control.on_update(lambda event: self._redraw(charts=event.target is self.metric) if user_event(event) else None)

        @self.open_button.on_click
        def _(event) -> None:
            self.open_rank(int(self.rank.value))

        @self.open_worst_button.on_click
        def _(event) -> None:
            self.open_worst()

        @self.back_button.on_click
        def _(event) -> None:
            self.back()

        @self.input_button.on_click
        def _(event) -> None:
            self.back_to_input()

        @self.compare_button.on_click
        def _(event) -> None:
            self.start_comparison(self.against.value)

        @self.open_different_button.on_click
        def _(event) -> None:
            self.open_different(int(self.different_rank.value))

        @self.chart_button.on_click
        def _(event) -> None:
            self.download_chart(self.chart_choice.value)

        @self.csv_button.on_click
        def _(event) -> None:
            self.download_csv()
