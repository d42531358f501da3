"""The Results panel: one object per browser tab that the parts of the tab share, and its builder.
"""

from __future__ import annotations

import threading

import viser

from iag.evaluation.results import PairDifferences

from explorer.panels.results.charts import ResultsCharts
from explorer.panels.results.controls import ResultsControls
from explorer.panels.results.downloads import ResultsDownloads
from explorer.panels.results.evaluation import EvaluationJob
from explorer.panels.results.loading import ResultsLoading
from explorer.panels.results.opening import PairOpening
from explorer.panels.results.ranking import ResultsRanking
from explorer.panels.results.shown import ShownResults
from explorer.panels.results.sources import results_sources
from explorer.saved_input import SavedInput
from explorer.session import ClientSession

__all__ = ["ResultsPanel", "results_panel", "build_results_panel"]


class ResultsPanel(ResultsControls, EvaluationJob, ResultsLoading, ResultsRanking, ResultsCharts, PairOpening,
                   ResultsDownloads):
    """The Results tab of one browser tab: the shared state (the results on show, the pair opened, the job) that
    each part (:mod:`explorer.panels.results`'s modules, one per job) reads and changes."""

    def __init__(self, gui: viser.GuiApi, session: ClientSession):
        self.session = session
        self.context = session.context
        self.sources = results_sources(session)
        self.catalog = self.context.catalog
        self.lock = threading.RLock()
        self.shown: ShownResults | None = None
        self.differences: PairDifferences | None = None
        self.opened: int | None = None  # position of the pair opened in the main view
        self.evaluations = 0  # finished evaluations (tests wait on it)
        self.saved: SavedInput | None = None  # the user's input before the first pair was opened
        self._job: threading.Thread | None = None
        self._cancel = threading.Event()
        self._build(gui)



def results_panel(session: ClientSession) -> ResultsPanel | None:
    """The tab's :class:`ResultsPanel`, once built."""
    found = session.panel_data.get(ResultsPanel)
    return found if isinstance(found, ResultsPanel) else None


def build_results_panel(gui: viser.GuiApi, session: ClientSession) -> None:
    session.shared(ResultsPanel, lambda: ResultsPanel(gui, session))
