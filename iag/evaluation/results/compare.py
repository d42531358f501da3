"""Two models on the same pairs: per-pair differences."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from iag.errors import InputError
from iag.evaluation.results.keys import lower_is_better
from iag.evaluation.results.split import SplitResults


@dataclass(frozen=True)
class PairDifferences:
    """Two models on the same pairs: ``second - first`` of a metric, pair by pair (positions of ``first``)."""

    metric: str
    first: np.ndarray  # [K] the first model's values
    second: np.ndarray  # [K] the second model's, same pairs
    positions_second: np.ndarray  # [K] where each pair of the first is in the second

    @property
    def difference(self) -> np.ndarray:
        return self.second - self.first

    def most_different(self) -> np.ndarray:
        """Positions (of the first) by ``|difference|``, largest first; undefined pairs last."""
        gap = np.abs(self.difference)
        undefined = np.isnan(gap)
        positions = np.arange(gap.size)
        return positions[np.lexsort((positions, np.where(undefined, 0.0, -gap), undefined))]

    def summary(self) -> dict[str, float]:
        """Mean difference over defined pairs, and how many pairs the second model does better / worse on."""
        diff = self.difference[~np.isnan(self.difference)]
        better = diff < 0 if lower_is_better(self.metric) else diff > 0
        worse = diff > 0 if lower_is_better(self.metric) else diff < 0
        return {"mean": float(diff.mean()) if diff.size else math.nan, "better": int(better.sum()), "worse": int(worse.sum())}


def compare_results(first: SplitResults, second: SplitResults, metric: str = "AUC") -> PairDifferences:
    """Match two results pair by pair (image and cloud) and take the difference of ``metric``.

    Raises:
        InputError: they do not hold the same pairs (another split or dataset).
    """
    lower_is_better(metric)  # checks the name
    where = {pair: i for i, pair in enumerate(second.pair_keys)}
    missing = [pair for pair in first.pair_keys if pair not in where]
    if missing or len(first) != len(second):
        raise InputError(
            f"the two results do not hold the same pairs ({len(first)} and {len(second)} pairs, "
            f"{len(missing)} of the first missing from the second, e.g. {missing[:1]})"
        )
    positions = np.array([where[pair] for pair in first.pair_keys], dtype=np.int64)
    return PairDifferences(metric, first.values[metric], second.values[metric][positions], positions)


