"""Opening a pair of the results in the main view (as the Input tab's lists would), and going back: to the
results, or to the user's own input.

A part of :class:`~explorer.panels.results.panel.ResultsPanel` (a mixin): it works on the panel's shared
state and controls (``self.shown``, ``self.lock``, ``self.session``, the control handles).
"""

from __future__ import annotations

from pathlib import Path

from iag.errors import IagError
from iag.evaluation.metrics import METRIC_NAMES

from explorer.catalog import CloudItem
from explorer.changes import Change
from explorer.panels import escape_markdown
from explorer.panels.dataset import PairOpener
from explorer.panels.orientation import cloud_orientation
from explorer.panels.results.shown import cell
from explorer.saved_input import restore_input, save_input
from explorer.studies.controller import study_state

__all__ = ["PairOpening"]


class PairOpening:
    """Opens ranked pairs in the main view and puts the user's input back."""

    def open_rank(self, rank: int) -> bool:
        """Open the pair at ``rank`` (1-based) of the ranked list in the main view."""
        positions = self.ranked()
        if not 1 <= rank <= len(positions):
            self.session.notify("No such rank", f"rank {rank}: the ranked list has {len(positions)} pair(s)", error=True)
            return False
        return self.open_position(int(positions[rank - 1]), f"rank {rank} of {len(positions)}, {self.order.value} by {self.metric.value}")

    def open_worst(self) -> bool:
        """Open the worst pair of the chosen metric and filters."""
        with self.lock:
            shown = self.shown
        if shown is None:
            self.session.notify("No results", "evaluate or load results first", error=True)
            return False
        positions = shown.results.ranked(self.metric.value, worst_first=True, object_class=self.object_filter.value,
                                         affordance=self.affordance_filter.value)
        if not len(positions):
            self.session.notify("No pairs", "no pair matches the filters", error=True)
            return False
        return self.open_position(int(positions[0]), f"the worst of {len(positions)} by {self.metric.value}")

    def open_different(self, rank: int) -> bool:
        """Open the pair at ``rank`` of the two models' most different pairs."""
        differences = self.differences
        if differences is None:
            self.session.notify("No comparison", "compare the models first", error=True)
            return False
        order = differences.most_different()
        if not 1 <= rank <= len(order):
            self.session.notify("No such rank", f"rank {rank}: {len(order)} pair(s)", error=True)
            return False
        return self.open_position(int(order[rank - 1]), f"rank {rank} of the most different pairs")

    def open_position(self, position: int, how: str) -> bool:
        """Show pair ``position`` in the main view through the Input tab's own path (image, boxes, cloud, heatmap)."""
        with self.lock:
            shown = self.shown
        if shown is None:
            return False
        results = shown.results
        opener = self.session.panel_data.get(PairOpener)
        if opener is None or self.catalog is None:
            self.session.notify("Cannot open the pair", "no dataset browser in this tab", error=True)
            return False
        try:
            image = self.catalog.image(results.image_names[position])
            cloud = self._cloud_item(results.clouds[position])
        except IagError as exc:
            self.session.notify("Cannot open the pair", str(exc), error=True)
            return False
        studies = study_state(self.session)
        if studies.request is not None:
            studies.close()  # a study replaces the main view; the pair is shown there
        state = self.session.state
        if self.saved is None:  # the first pair opened: keep what the user had, to go back to
            self.saved = save_input(self.session, cloud_orientation(self.session))
        if results.model in self.context.model_names and state.model != results.model:
            state.set_model(results.model)
            self.session.changed(Change.MODEL)
        opener.open(image, cloud)
        values = " · ".join(f"{m} {cell(m, results.values[m][position])}" for m in METRIC_NAMES)
        corrupted = results.key is not None and results.key.corruption is not None
        note = "  \nThe main view shows the clean cloud (Studies › Robustness corrupts it)." if corrupted else ""
        with self.lock:
            self.opened = position
            self.opened_text.content = (
                f"**Opened** {how}: `{image.name}` with `{Path(results.clouds[position]).stem}`  \n{values} · "
                f"predicted {escape_markdown(results.predicted[position])}, true {escape_markdown(results.affordances[position])}"
                f"{note}"
            )
            self.back_button.visible = True
            self.input_button.visible = True
            self.charts_folder.expand_by_default = False
            self.charts_folder.visible = False
        return True

    def _cloud_item(self, recorded: str) -> CloudItem | None:
        """The catalog's cloud for a path ``iag-eval`` recorded: the same path, the same file, or the same name."""
        path = Path(recorded)
        for candidate in (path, path.resolve()):
            try:
                return self.catalog.cloud(candidate)
            except IagError:
                pass
        named = [c for c in self.catalog.clouds if c.name == path.stem and c.split == "Test"]
        return named[0] if named else None

    def back(self) -> None:
        """Back to the results overview (the charts and the ranked list)."""
        with self.lock:
            self.opened = None
            self.opened_text.content = ""
            self.back_button.visible = False
            self.charts_folder.visible = True

    def back_to_input(self) -> bool:
        """Put back the input the user had before the first pair was opened (uploads, boxes, orientation, view)."""
        saved = self.saved
        if saved is None:
            return False
        try:
            restore_input(self.session, cloud_orientation(self.session), saved)
        except IagError as exc:
            self.session.notify("Input not restored", str(exc), error=True)
            return False
        with self.lock:
            self.saved = None
            self.input_button.visible = False
        self.back()
        return True
