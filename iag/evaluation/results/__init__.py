"""A whole split's results, to find where a model succeeds and where it fails.

:class:`SplitResults` holds, for every evaluated pair, the four PIAD metrics,
the predicted top-1 affordance and the pair's image, cloud, object and
affordance; no heatmap (a pair's heatmap is grounded again when it is
opened), so 10,000 pairs take a few megabytes. From it come the overall,
per-affordance and per-object figures (through :mod:`iag.evaluation.metrics`, as
``iag-eval`` computes them), the confusion matrix of the predicted top-1
against the true affordance, pairs ranked by a metric (worst or best first,
filtered by object and affordance), and the per-pair differences of two
models.

Results come from three places, all the same protocol as ``iag-eval``:

- :class:`SplitEvaluation` runs :func:`iag.evaluation.evaluate.evaluate` a few items at
  a time, so a caller can show progress and stop it;
- :func:`read_eval_results` reads the ``RESULTS.json`` that ``iag-eval --out``
  wrote, refusing one made on another dataset, setting, split or checkpoint;
- :class:`ResultsCache` keeps them in memory and on disk, keyed by
  :class:`ResultsKey` (the checkpoint's content hash, the data folder, the
  setting, the split and the corruption), written atomically.

A package whose modules are its sections: :mod:`~iag.evaluation.results.keys`,
:mod:`~iag.evaluation.results.split`, :mod:`~iag.evaluation.results.compare`,
:mod:`~iag.evaluation.results.evaluation`, :mod:`~iag.evaluation.results.files` and
:mod:`~iag.evaluation.results.cache`; every name below is importable from ``iag.evaluation.results``.
"""


from __future__ import annotations

from iag.evaluation.results.cache import ResultsCache
from iag.evaluation.results.compare import PairDifferences, compare_results
from iag.evaluation.results.evaluation import SplitEvaluation, evaluate_split, results_key
from iag.evaluation.results.files import parse_eval_results, read_eval_results
from iag.evaluation.results.keys import (
    ALL,
    MAX_RESULTS_BYTES,
    CheckpointFile,
    ResultsKey,
    corruption_label,
    data_root,
    default_cache_dir,
    file_sha256,
    lower_is_better,
)
from iag.evaluation.results.split import Confusion, SplitResults

__all__ = [
    "ALL",
    "ResultsKey",
    "SplitResults",
    "Confusion",
    "PairDifferences",
    "SplitEvaluation",
    "results_key",
    "evaluate_split",
    "ResultsCache",
    "CheckpointFile",
    "file_sha256",
    "data_root",
    "corruption_label",
    "default_cache_dir",
    "read_eval_results",
    "parse_eval_results",
    "compare_results",
    "lower_is_better",
    "MAX_RESULTS_BYTES",
]
