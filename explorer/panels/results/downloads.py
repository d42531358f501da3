"""The Results tab's downloads: each chart as a paper-style PNG, the ranked table as CSV.

A part of :class:`~explorer.panels.results.panel.ResultsPanel` (a mixin): it works on the panel's shared
state and controls (``self.shown``, ``self.lock``, ``self.session``, the control handles).
"""

from __future__ import annotations

from iag.errors import IagError, InputError

from explorer.panels.export import export_name, figure_png
from explorer.panels.results.shown import EXPORT_SCALE

__all__ = ["ResultsDownloads"]


class ResultsDownloads:
    """Sends charts and the ranked table as downloads."""

    def chart_png(self, name: str) -> bytes:
        """Chart ``name`` (see :data:`CHARTS`) as a paper-style PNG."""
        with self.lock:
            shown = self.shown
        if shown is None:
            raise InputError("no results on show: evaluate or load them first")
        return figure_png(self._chart(name, shown, self.metric.value, EXPORT_SCALE))

    def download_chart(self, name: str) -> bool:
        try:
            content = self.chart_png(name)
        except IagError as exc:
            self.session.notify("Not exported", str(exc), error=True)
            return False
        self.session.client.send_file_download(export_name(f"results {name} {self.metric.value}", ".png"), content,
                                               save_immediately=True)
        return True

    def download_csv(self) -> bool:
        """The whole ranked list (chosen metric, order, filters) as CSV."""
        with self.lock:
            shown = self.shown
        if shown is None:
            self.session.notify("Not exported", "no results on show: evaluate or load them first", error=True)
            return False
        content = shown.results.csv_text(self.ranked()).encode("utf-8")
        self.session.client.send_file_download(export_name(f"results ranked {self.metric.value}", ".csv"), content,
                                               save_immediately=True)
        return True
