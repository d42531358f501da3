"""Results: a whole split in the browser, to find where a model succeeds and where it fails.

For the open dataset's setting, its test split, a model and a corruption:

- "Evaluate" runs the PIAD protocol of ``iag-eval`` (the same code, pairs
  and metrics, :mod:`iag.evaluation.results`) in a background thread, with a progress
  bar (pairs done / total, time left) and "Cancel"; the tab's other panels
  keep grounding meanwhile. Results are kept in memory and on disk, keyed by
  the checkpoint's content hash, the data folder, setting, split and
  corruption, so coming back is instant. "Load results" reads what
  ``iag-eval --out ... --save-predictions`` wrote (a path on the server, or
  an upload) and refuses one made on another dataset, split or checkpoint.
- The overall figures in one line, with the digits ``iag-eval`` prints.
- Charts: the chosen metric per affordance and per object, the histogram of
  per-pair values, the confusion matrix of the predicted top-1 affordance.
- Ranked pairs, worst or best first, filtered by object and affordance;
  "Open pair" / "Open worst pair" show one in the main view exactly as the
  Input tab's lists would (its image, boxes, cloud, heatmap, ground truth);
  "Back to my input" then puts back what the user had (uploads, boxes,
  orientation, the camera).
- Two models: per-pair differences, the pairs where they differ most, a
  scatter of one against the other.
- A corruption (any kind and level of
  ``iag-eval --corrupt``), with the drop against the clean figures.
- Downloads: each chart as a paper-style PNG, the ranked table as CSV.

:class:`ResultsPanel` (:mod:`.panel`) is the one object per browser tab that
the parts share; each part is a module named for its job: :mod:`.controls`
(the controls, top to bottom, and their callbacks), :mod:`.evaluation` (the
background thread), :mod:`.loading`, :mod:`.ranking` (the overall line and the
ranked tables), :mod:`.charts`, :mod:`.opening` (a pair in the main view, and
back: to the results or to the user's own input), :mod:`.downloads`, with
:mod:`.sources` (checkpoint files, cache, readable folders) and :mod:`.shown`
(what is on show). The work behind them lives in :mod:`iag.evaluation.results` and
:mod:`iag.evaluation.result_charts`; tests drive the panel's methods without a browser.
"""

from __future__ import annotations

from explorer.panels.results.panel import ResultsPanel, build_results_panel, results_panel
from explorer.panels.results.shown import CHARTS, CLEAN, ROWS_SHOWN
from explorer.panels.results.sources import ResultsSources

__all__ = ["ResultsSources", "ResultsPanel", "build_results_panel", "results_panel", "ROWS_SHOWN", "CHARTS", "CLEAN"]
