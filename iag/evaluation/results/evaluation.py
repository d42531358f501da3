"""Evaluating a split a few items at a time, so a caller can show progress and stop it."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

from iag.constants import SETTINGS
from iag.errors import InputError
from iag.evaluation.evaluate import evaluate
from iag.evaluation.results.cache import ResultsCache
from iag.evaluation.results.keys import CheckpointFile, ResultsKey, corruption_label, data_root, file_sha256
from iag.evaluation.results.split import SplitResults


class SplitEvaluation:
    """``iag-eval``'s evaluation of a dataset, a few items per step.

    Each step runs :func:`iag.evaluation.evaluate.evaluate` on the next items (the same
    code, the same per-pair corruption seeds); the samples gathered make the
    :class:`SplitResults`. The figures equal one whole run's.

    Args:
        model: an :class:`iag.network.model.IAG`.
        dataset: a :class:`iag.data.piad_dataset.PiadDataset` (test split).
        key: the results' key (its corruption and seed are applied).
        model_name: a display name.
        batch_size: items per forward pass.
        items_per_step: items per step (a multiple of ``batch_size`` keeps the batches of a whole run).
        device: where the model runs.
    """

    def __init__(self, model, dataset, key: ResultsKey, *, model_name: str = "", batch_size: int = 8,
                 items_per_step: int | None = None, device="cpu"):
        self.model = model
        self.dataset = dataset
        self.key = key
        self.model_name = model_name
        self.batch_size = batch_size
        self.items_per_step = items_per_step or batch_size
        self.device = device
        self.samples: list[dict[str, Any]] = []
        self.items_done = 0
        self.seconds = 0.0

    @property
    def total_items(self) -> int:
        return len(self.dataset)

    @property
    def total_pairs(self) -> int:
        return len(self.dataset) * int(getattr(self.dataset, "pairs_per_image", 1))

    @property
    def pairs_done(self) -> int:
        return len(self.samples)

    @property
    def finished(self) -> bool:
        return self.items_done >= self.total_items

    def step(self) -> int:
        """Evaluate the next items; returns the pairs done so far."""
        if self.finished:
            return self.pairs_done
        started = time.perf_counter()
        stop = min(self.items_done + self.items_per_step, self.total_items)
        corruption = None if self.key.corruption is None else self.key.corruption
        part = evaluate(
            self.model, self.dataset, batch_size=self.batch_size, device=self.device, corruption=corruption,
            seed=self.key.seed, progress=False, indices=range(self.items_done, stop),
        )
        self.samples.extend(part.samples)
        self.items_done = stop
        self.seconds += time.perf_counter() - started
        return self.pairs_done

    def run(self, progress: Callable[[int, int], None] | None = None,
            cancelled: Callable[[], bool] | None = None) -> SplitResults | None:
        """Step to the end; ``progress(done, total)`` after each step; None when ``cancelled()`` turned true."""
        while not self.finished:
            if cancelled is not None and cancelled():
                return None
            done = self.step()
            if progress is not None:
                progress(done, self.total_pairs)
        return self.results()

    def results(self) -> SplitResults:
        if not self.finished:
            raise InputError(f"evaluation: {self.items_done} of {self.total_items} items done; run it to the end first")
        return SplitResults.from_samples(self.samples, key=self.key, model=self.model_name, seconds=self.seconds)


def results_key(checkpoint: CheckpointFile | str | Path, data: str | Path, setting: str, *,
                corruption: str | tuple[str, float] | None = None, seed: int = 0, split: str = "test") -> ResultsKey:
    """The :class:`ResultsKey` of a checkpoint (file or :class:`CheckpointFile`) on a dataset's split."""
    if setting not in SETTINGS:
        raise InputError(f"setting: {setting!r}, expected one of {', '.join(SETTINGS)}")
    sha = checkpoint.sha256() if isinstance(checkpoint, CheckpointFile) else file_sha256(checkpoint)
    label = corruption_label(corruption)
    return ResultsKey(sha, data_root(data, setting), setting, split, label, int(seed) if label else 0)


def evaluate_split(
    model,
    key: ResultsKey,
    *,
    cache: ResultsCache | None = None,
    model_name: str = "",
    batch_size: int = 8,
    device="cpu",
    progress: Callable[[int, int], None] | None = None,
    cancelled: Callable[[], bool] | None = None,
    skip_bad: bool = False,
) -> SplitResults | None:
    """The results of ``key``: from ``cache`` when there, else evaluated (step by step) and cached.

    Args:
        model: the :class:`iag.network.model.IAG` of ``key``'s checkpoint.
        key: see :func:`results_key`.
        cache: where to look first and keep the results (None: always evaluate).
        progress / cancelled: see :meth:`SplitEvaluation.run`; a cancelled run returns None and caches nothing.
        skip_bad: as ``iag-eval --skip-bad``.

    Raises:
        DatasetError / InputError: the dataset cannot be read.
    """
    from iag.data.piad_dataset import PiadDataset

    if cache is not None:
        found = cache.get(key)
        if found is not None:
            if progress is not None:
                progress(len(found), len(found))
            return replace(found, model=model_name or found.model, source="cache")
    dataset = PiadDataset(key.data, key.setting, key.split, skip_bad=skip_bad, body=model.config.body_cue)
    run = SplitEvaluation(model, dataset, key, model_name=model_name, batch_size=batch_size, device=device)
    results = run.run(progress, cancelled)
    if results is not None and cache is not None:
        cache.put(results)
    return results


