"""A whole split's results, to find where a model succeeds and where it fails.

:class:`SplitResults` holds, for every evaluated pair, the four PIAD metrics,
the predicted top-1 affordance and the pair's image, cloud, object and
affordance; no heatmap (a pair's heatmap is grounded again when it is
opened), so 10,000 pairs take a few megabytes. From it come the overall,
per-affordance and per-object figures (through :mod:`iag.metrics`, as
``iag-eval`` computes them), the confusion matrix of the predicted top-1
against the true affordance, pairs ranked by a metric (worst or best first,
filtered by object and affordance), and the per-pair differences of two
models.

Results come from three places, all the same protocol as ``iag-eval``:

- :class:`SplitEvaluation` runs :func:`iag.evaluate.evaluate` a few items at
  a time, so a caller can show progress and stop it;
- :func:`read_eval_results` reads the ``RESULTS.json`` that ``iag-eval --out``
  wrote, refusing one made on another dataset, setting, split or checkpoint;
- :class:`ResultsCache` keeps them in memory and on disk, keyed by
  :class:`ResultsKey` (the checkpoint's content hash, the data folder, the
  setting, the split and the corruption), written atomically.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import logging
import math
import os
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from iag.atomic import atomic_write_text
from iag.constants import AFFORDANCES, OBJECTS, SETTINGS
from iag.corrupt import parse_corruption
from iag.errors import CheckpointError, FileFormatError, InputError
from iag.metrics import METRIC_NAMES, format_metric, grouped_metrics, summarize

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
    "compare_results",
    "lower_is_better",
    "MAX_RESULTS_BYTES",
]

log = logging.getLogger(__name__)

ALL = "all"  # the filter value that keeps every object / affordance
CACHE_FORMAT = "iag-explore split results 1"
MAX_RESULTS_BYTES = 200_000_000  # a results JSON larger than this is refused (PIAD's ~8k pairs take ~4 MB)
_HASH_CHUNK = 1 << 20


def lower_is_better(metric: str) -> bool:
    """True for MAE (an error), False for AUC, aIOU and SIM."""
    if metric not in METRIC_NAMES:
        raise InputError(f"metric: {metric!r}, expected one of {', '.join(METRIC_NAMES)}")
    return metric == "MAE"


# --------------------------------------------------------------------- keys


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file's content, as hex."""
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as handle:
            for chunk in iter(lambda: handle.read(_HASH_CHUNK), b""):
                digest.update(chunk)
    except OSError as exc:
        raise CheckpointError(path, f"cannot read: {exc.strerror or exc}") from None
    return digest.hexdigest()


class CheckpointFile:
    """A checkpoint file as it was when its model was loaded: its content hash, computed on first use.

    The hash names the results of that model, so a file that changed since
    (retrained in place) must not lend its new hash to the old weights:
    :meth:`sha256` refuses when the size or modification time moved.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path).expanduser().resolve()
        stat = self._stat()
        self._seen = (stat.st_size, stat.st_mtime_ns)
        self._sha256: str | None = None
        self._lock = threading.Lock()

    def _stat(self) -> os.stat_result:
        try:
            return self.path.stat()
        except OSError as exc:
            raise CheckpointError(self.path, f"cannot read: {exc.strerror or exc}") from None

    def sha256(self) -> str:
        """The file's SHA-256 (hex).

        Raises:
            CheckpointError: the file changed on disk since it was loaded, or cannot be read.
        """
        with self._lock:
            stat = self._stat()
            if (stat.st_size, stat.st_mtime_ns) != self._seen:
                raise CheckpointError(
                    self.path, "changed on disk since the model was loaded; restart to evaluate the new weights"
                )
            if self._sha256 is None:
                self._sha256 = file_sha256(self.path)
            return self._sha256


def data_root(data: str | Path, setting: str) -> str:
    """The dataset folder (the one holding ``Seen/`` and ``Unseen/``) of ``data``, resolved, as text.

    ``iag-eval`` and the explorer accept the root or its setting folder; both
    name the same dataset here.
    """
    path = Path(data).expanduser().resolve()
    if path.name == setting and not (path / setting).is_dir():
        path = path.parent
    return str(path)


def corruption_label(corruption: str | tuple[str, float] | None) -> str | None:
    """``"kind:level"`` with the level as ``%g`` (e.g. ``"partial:0.5"``); None for the clean clouds."""
    if corruption is None:
        return None
    if isinstance(corruption, str):
        kind, level = parse_corruption(corruption)
    else:
        kind, level = parse_corruption(f"{corruption[0]}:{corruption[1]}")
    return f"{kind}:{level:g}"


@dataclass(frozen=True)
class ResultsKey:
    """What a split's results depend on; equal keys, equal results."""

    checkpoint_sha256: str
    data: str  # see data_root
    setting: str
    split: str = "test"
    corruption: str | None = None  # see corruption_label
    seed: int = 0  # of the corruption

    def clean(self) -> ResultsKey:
        """The same key without the corruption."""
        return replace(self, corruption=None, seed=0)

    def file_name(self) -> str:
        text = json.dumps(asdict(self), sort_keys=True)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:40] + ".json"

    def describe(self) -> str:
        state = "clean" if self.corruption is None else f"{self.corruption} (seed {self.seed})"
        return f"{Path(self.data).name}/{self.setting} {self.split}, {state}, checkpoint {self.checkpoint_sha256[:12]}"


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/iag-explore`` (``~/.cache/iag-explore`` without it)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "iag-explore"


# --------------------------------------------------------------------- results


@dataclass(frozen=True)
class Confusion:
    """The predicted top-1 affordance against the true one."""

    labels: tuple[str, ...]  # row and column names, PIAD's affordance order
    counts: np.ndarray  # [L, L] int64, rows: true, columns: predicted
    accuracy: float  # share of pairs on the diagonal

    @property
    def pairs(self) -> int:
        return int(self.counts.sum())


@dataclass
class SplitResults:
    """The per-pair figures of one model on one split (dataset order).

    Attributes:
        key: what they were computed from (None when unknown).
        model: a display name of the model.
        images / clouds: ``K`` paths, as ``iag-eval`` records them.
        objects / affordances: ``K`` object classes and true affordances.
        predicted: ``K`` predicted top-1 affordances (arg-max of the logits).
        values: ``{"AUC", "aIOU", "SIM", "MAE"}`` -> ``[K]`` float64 (AUC and
            aIOU in percent, NaN where undefined).
        index: ``[K]`` int64 the dataset item of each pair.
        source: where they came from ("evaluated", "cache" or a file path).
        seconds: the evaluation's time (0 when unknown).
    """

    key: ResultsKey | None
    model: str
    images: tuple[str, ...]
    clouds: tuple[str, ...]
    objects: tuple[str, ...]
    affordances: tuple[str, ...]
    predicted: tuple[str, ...]
    values: dict[str, np.ndarray]
    index: np.ndarray
    source: str = "evaluated"
    seconds: float = 0.0

    def __post_init__(self) -> None:
        size = len(self.images)
        columns = {"clouds": self.clouds, "objects": self.objects, "affordances": self.affordances, "predicted": self.predicted}
        columns.update({name: self.values.get(name, ()) for name in METRIC_NAMES})
        columns["index"] = self.index
        wrong = {name: len(column) for name, column in columns.items() if len(column) != size}
        if wrong:
            raise InputError(f"results: {size} images but column lengths {wrong}")
        self.values = {name: np.asarray(self.values[name], dtype=np.float64) for name in METRIC_NAMES}
        self.index = np.asarray(self.index, dtype=np.int64)

    @classmethod
    def from_samples(
        cls, samples: Sequence[Mapping[str, Any]], *, key: ResultsKey | None = None, model: str = "", source: str = "evaluated",
        seconds: float = 0.0,
    ) -> SplitResults:
        """From ``iag-eval``'s per-sample records (:attr:`iag.evaluate.EvalResult.samples`); None metrics are NaN."""

        def number(value: Any) -> float:
            return math.nan if value is None else float(value)

        return cls(
            key=key,
            model=model,
            images=tuple(str(s["image"]) for s in samples),
            clouds=tuple(str(s["cloud"]) for s in samples),
            objects=tuple(str(s["object"]) for s in samples),
            affordances=tuple(str(s["affordance"]) for s in samples),
            predicted=tuple(str(s["predicted_affordance"]) for s in samples),
            values={name: np.array([number(s[name]) for s in samples], dtype=np.float64) for name in METRIC_NAMES},
            index=np.array([int(s["index"]) for s in samples], dtype=np.int64),
            source=source,
            seconds=seconds,
        )

    def __len__(self) -> int:
        return len(self.images)

    # -- names -------------------------------------------------------------

    @cached_property
    def image_names(self) -> tuple[str, ...]:
        """The image file stems (``Img_Test_Bag_lift_1``), as the explorer names images."""
        return tuple(Path(p).stem for p in self.images)

    @cached_property
    def cloud_names(self) -> tuple[str, ...]:
        return tuple(Path(p).stem for p in self.clouds)

    @cached_property
    def pair_keys(self) -> tuple[tuple[str, str], ...]:
        """(image name, cloud name) of every pair: what two results of one split share."""
        return tuple(zip(self.image_names, self.cloud_names))

    # -- tables ------------------------------------------------------------

    @cached_property
    def overall(self) -> dict[str, float]:
        """The split's figures, as :func:`iag.metrics.summarize` (and ``iag-eval``) computes them."""
        return summarize(self.values)

    @cached_property
    def per_affordance(self) -> dict[str, dict[str, float]]:
        return grouped_metrics(self.values, self.affordances, AFFORDANCES)

    @cached_property
    def per_object(self) -> dict[str, dict[str, float]]:
        return grouped_metrics(self.values, self.objects, OBJECTS)

    def overall_line(self, baseline: Mapping[str, float] | None = None) -> str:
        """``AUC 94.92 · aIOU 62.45 · SIM 0.810 · MAE 0.110``, the decimals of ``iag-eval``'s tables.

        With ``baseline`` (e.g. the clean figures of a corrupted run), each
        value is followed by its change, ``AUC 84.10 (-6.25)``.
        """
        parts = []
        for name in METRIC_NAMES:
            text = f"{name} {format_metric(name, self.overall[name])}"
            if baseline is not None:
                change = self.overall[name] - baseline[name]
                shown = format_metric(name, change)
                text += f" ({'+' if change >= 0 and shown != '-' else ''}{shown})"
            parts.append(text)
        return " · ".join(parts)

    @cached_property
    def confusion(self) -> Confusion:
        """The confusion matrix of the predicted top-1 against the true affordance, and the accuracy."""
        present = set(self.affordances) | set(self.predicted)
        labels = [name for name in AFFORDANCES if name in present]
        labels += sorted(present - set(labels))  # a class index beyond the 17 names, as iag-eval records it
        where = {name: i for i, name in enumerate(labels)}
        counts = np.zeros((len(labels), len(labels)), dtype=np.int64)
        np.add.at(counts, ([where[a] for a in self.affordances], [where[p] for p in self.predicted]), 1)
        accuracy = float(np.trace(counts) / counts.sum()) if counts.sum() else math.nan
        return Confusion(tuple(labels), counts, accuracy)

    # -- ranking -----------------------------------------------------------

    def select(self, object_class: str = ALL, affordance: str = ALL) -> np.ndarray:
        """``[K]`` bool: the pairs of ``object_class`` and ``affordance`` (:data:`ALL` keeps every one)."""
        keep = np.ones(len(self), dtype=bool)
        if object_class != ALL:
            keep &= np.asarray(self.objects, dtype=object) == object_class
        if affordance != ALL:
            keep &= np.asarray(self.affordances, dtype=object) == affordance
        return keep

    def ranked(self, metric: str, *, worst_first: bool = True, object_class: str = ALL, affordance: str = ALL) -> np.ndarray:
        """Positions of the selected pairs ordered by ``metric``.

        Worst first is lowest first for AUC, aIOU and SIM and highest first
        for MAE; best first the reverse. Pairs where the metric is undefined
        (NaN) come last either way; ties keep dataset order.
        """
        flip = lower_is_better(metric) == worst_first  # sort descending
        positions = np.flatnonzero(self.select(object_class, affordance))
        values = self.values[metric][positions]
        undefined = np.isnan(values)
        order_key = np.where(undefined, 0.0, -values if flip else values)
        return positions[np.lexsort((positions, order_key, undefined))]

    def rows(self, positions: Sequence[int], metric_order: Sequence[str] = METRIC_NAMES) -> list[dict[str, Any]]:
        """Table rows of ``positions``: rank (1-based), image, cloud, object, affordance, the metrics, predicted."""
        rows = []
        for rank, i in enumerate(positions, start=1):
            row = {"rank": rank, "image": self.image_names[i], "cloud": self.cloud_names[i], "object": self.objects[i],
                   "affordance": self.affordances[i]}
            row.update({name: float(self.values[name][i]) for name in metric_order})
            row["predicted"] = self.predicted[i]
            rows.append(row)
        return rows

    def csv_text(self, positions: Sequence[int]) -> str:
        """:meth:`rows` as CSV, values at full precision (undefined ones empty)."""
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        header = ["rank", "image", "cloud", "object", "affordance", *METRIC_NAMES, "predicted"]
        writer.writerow(header)
        for row in self.rows(positions):
            cells = []
            for name in header:
                value = row[name]
                if name in METRIC_NAMES:
                    value = "" if math.isnan(value) else repr(value)
                cells.append(value)
            writer.writerow(cells)
        return buffer.getvalue()

    # -- saving ------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """Columns as JSON values (NaN as None), with the key."""
        return {
            "format": CACHE_FORMAT,
            "key": None if self.key is None else asdict(self.key),
            "model": self.model,
            "seconds": self.seconds,
            "images": list(self.images),
            "clouds": list(self.clouds),
            "objects": list(self.objects),
            "affordances": list(self.affordances),
            "predicted": list(self.predicted),
            "index": self.index.tolist(),
            "values": {name: [None if math.isnan(v) else float(v) for v in self.values[name]] for name in METRIC_NAMES},
        }

    @classmethod
    def from_dict(cls, document: Mapping[str, Any], *, source: str) -> SplitResults:
        """The inverse of :meth:`to_dict`; raises KeyError / TypeError / ValueError on a malformed document."""
        if document.get("format") != CACHE_FORMAT:
            raise ValueError(f"format {document.get('format')!r}, expected {CACHE_FORMAT!r}")
        key = document["key"]
        return cls(
            key=None if key is None else ResultsKey(**key),
            model=str(document["model"]),
            images=tuple(map(str, document["images"])),
            clouds=tuple(map(str, document["clouds"])),
            objects=tuple(map(str, document["objects"])),
            affordances=tuple(map(str, document["affordances"])),
            predicted=tuple(map(str, document["predicted"])),
            values={name: np.array([math.nan if v is None else float(v) for v in document["values"][name]]) for name in METRIC_NAMES},
            index=np.asarray(document["index"], dtype=np.int64),
            source=source,
            seconds=float(document.get("seconds", 0.0)),
        )


# --------------------------------------------------------------------- two models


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


# --------------------------------------------------------------------- evaluation in steps


class SplitEvaluation:
    """``iag-eval``'s evaluation of a dataset, a few items per step.

    Each step runs :func:`iag.evaluate.evaluate` on the next items (the same
    code, the same per-pair corruption seeds); the samples gathered make the
    :class:`SplitResults`. The figures equal one whole run's.

    Args:
        model: an :class:`iag.model.IAG`.
        dataset: a :class:`iag.data.PiadDataset` (test split).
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
        from iag.evaluate import evaluate  # here: iag.evaluate imports this module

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
        model: the :class:`iag.model.IAG` of ``key``'s checkpoint.
        key: see :func:`results_key`.
        cache: where to look first and keep the results (None: always evaluate).
        progress / cancelled: see :meth:`SplitEvaluation.run`; a cancelled run returns None and caches nothing.
        skip_bad: as ``iag-eval --skip-bad``.

    Raises:
        DatasetError / InputError: the dataset cannot be read.
    """
    from iag.data import PiadDataset

    if cache is not None:
        found = cache.get(key)
        if found is not None:
            if progress is not None:
                progress(len(found), len(found))
            return replace(found, model=model_name or found.model, source="cache")
    dataset = PiadDataset(key.data, key.setting, key.split, skip_bad=skip_bad)
    run = SplitEvaluation(model, dataset, key, model_name=model_name, batch_size=batch_size, device=device)
    results = run.run(progress, cancelled)
    if results is not None and cache is not None:
        cache.put(results)
    return results


# --------------------------------------------------------------------- iag-eval's files


def _fail(path: Path, problem: str) -> FileFormatError:
    return FileFormatError(path, problem)


def read_eval_results(path: str | Path, expected: ResultsKey | None = None, *, model: str = "",
                      checkpoint: str | Path | None = None) -> SplitResults:
    """Read the ``RESULTS.json`` that ``iag-eval --out`` wrote.

    Args:
        path: the JSON file.
        expected: the key of the dataset, setting, split and checkpoint the
            caller has open; a file made on another one is refused. Its
            corruption is taken from the file. None accepts any.
        model: a display name for the results.
        checkpoint: the open checkpoint's path, compared instead of the hash
            for files written before ``iag-eval`` recorded it.

    Raises:
        FileFormatError: the file cannot be read, is not ``iag-eval``'s, is
            damaged, or was made on another dataset, setting, split or
            checkpoint (the message says which).
    """
    path = Path(path).expanduser()
    try:
        size = path.stat().st_size
        if size > MAX_RESULTS_BYTES:
            raise _fail(path, f"{size:,} bytes, more than the {MAX_RESULTS_BYTES // 1_000_000} MB a results file may have")
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise _fail(path, "no such results file") from None
    except IsADirectoryError:
        raise _fail(path, "is a folder, expected iag-eval's RESULTS.json") from None
    except OSError as exc:
        raise _fail(path, f"cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise _fail(path, "not a UTF-8 text file, expected iag-eval's RESULTS.json") from None
    return parse_eval_results(text, path, expected, model=model, checkpoint=checkpoint)


def parse_eval_results(text: str, path: str | Path, expected: ResultsKey | None = None, *, model: str = "",
                       checkpoint: str | Path | None = None) -> SplitResults:
    """:func:`read_eval_results` of a file's text (an upload), ``path`` naming it in errors."""
    path = Path(path)
    try:
        document = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FileFormatError(path, f"not valid JSON ({exc.msg})", line=exc.lineno) from None
    if not isinstance(document, dict) or not isinstance(document.get("samples"), list) or not isinstance(document.get("eval"), dict):
        raise _fail(path, "not iag-eval's results (expected a JSON object with 'eval' and 'samples', as iag-eval --out writes)")
    info = document["eval"]
    setting, split = info.get("setting"), info.get("split", "test")
    if setting not in SETTINGS:
        raise _fail(path, f"eval.setting is {setting!r}, expected one of {', '.join(SETTINGS)}")
    data = info.get("data")
    if not isinstance(data, str):
        raise _fail(path, "eval.data is missing: the file does not say which dataset it was made on")
    corruption = info.get("corruption")
    try:
        label = None if corruption is None else corruption_label((corruption["kind"], corruption["level"]))
        seed = int(info.get("seed") or 0)
    except (InputError, KeyError, TypeError, ValueError):
        raise _fail(path, f"eval.corruption {corruption!r} is not a corruption iag-eval writes") from None
    sha = document.get("checkpoint_sha256")
    key = ResultsKey(sha if isinstance(sha, str) else "", data_root(data, setting), setting, str(split), label, seed if label else 0)
    if expected is not None:
        problems = []
        if key.data != expected.data:
            problems.append(f"dataset: made on {key.data}, the open dataset is {expected.data}")
        if key.setting != expected.setting:
            problems.append(f"setting: made on {key.setting}, the open one is {expected.setting}")
        if key.split != expected.split:
            problems.append(f"split: made on {key.split}, the open one is {expected.split}")
        if key.checkpoint_sha256:
            if key.checkpoint_sha256 != expected.checkpoint_sha256:
                problems.append(
                    f"checkpoint: made with {document.get('checkpoint')} (sha256 {key.checkpoint_sha256[:12]}), "
                    f"not the open model's (sha256 {expected.checkpoint_sha256[:12]})"
                )
        elif checkpoint is None or str(Path(str(document.get("checkpoint"))).resolve()) != str(Path(checkpoint).resolve()):
            problems.append(
                f"checkpoint: made with {document.get('checkpoint')}, the open model is {checkpoint} "
                "(and the file records no checkpoint hash to tell them apart)"
            )
        if problems:
            raise _fail(path, "refused, made on another " + "; ".join(problems))
        key = replace(key, checkpoint_sha256=expected.checkpoint_sha256)
    try:
        results = SplitResults.from_samples(document["samples"], key=key, model=model, source=str(path),
                                            seconds=float(document.get("seconds") or 0.0))
    except (KeyError, TypeError, ValueError, InputError) as exc:
        raise _fail(path, f"damaged samples ({type(exc).__name__}: {exc}); expected iag-eval's per-sample records") from None
    if not len(results):
        raise _fail(path, "holds no samples")
    return results


# --------------------------------------------------------------------- the cache


class ResultsCache:
    """Split results in memory (the last ``memory`` of them) and on disk, one JSON file per :class:`ResultsKey`.

    A damaged or foreign cache file is a miss (logged), replaced at the next
    :meth:`put`. Writes are atomic. ``folder=None`` keeps memory only.
    """

    def __init__(self, folder: str | Path | None = None, *, memory: int = 16):
        self.folder = None if folder is None else Path(folder).expanduser()
        self.memory = memory
        self._items: OrderedDict[ResultsKey, SplitResults] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0  # from memory or disk (tests read them)
        self.disk_hits = 0

    def path(self, key: ResultsKey) -> Path | None:
        return None if self.folder is None else self.folder / "results" / key.file_name()

    def peek(self, key: ResultsKey) -> SplitResults | None:
        """In memory only (cheap, for redraws)."""
        with self._lock:
            return self._items.get(key)

    def get(self, key: ResultsKey) -> SplitResults | None:
        with self._lock:
            found = self._items.get(key)
            if found is not None:
                self._items.move_to_end(key)
                self.hits += 1
                return found
        path = self.path(key)
        if path is None or not path.is_file():
            return None
        try:
            document = json.loads(path.read_text(encoding="utf-8"))
            found = SplitResults.from_dict(document, source="cache")
            if found.key != key:
                raise ValueError(f"holds the results of {found.key}, not {key}")
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError, InputError) as exc:
            log.warning("%s: unusable cache file, evaluating again (%s: %s)", path, type(exc).__name__, exc)
            return None
        with self._lock:
            self.hits += 1
            self.disk_hits += 1
        self._remember(found)
        return found

    def put(self, results: SplitResults, *, disk: bool = True) -> None:
        """Keep ``results`` under its key (on disk too unless ``disk`` is False, e.g. for a loaded file)."""
        if results.key is None:
            raise InputError("results: no key to cache them under")
        self._remember(results)
        path = self.path(results.key)
        if disk and path is not None:
            try:
                atomic_write_text(path, json.dumps(results.to_dict(), allow_nan=False))
            except OSError as exc:  # OutputError included: a cache that cannot be written is only slower
                log.warning("%s: results not cached on disk (%s)", path, exc)

    def _remember(self, results: SplitResults) -> None:
        with self._lock:
            self._items[results.key] = results
            self._items.move_to_end(results.key)
            while len(self._items) > self.memory:
                self._items.popitem(last=False)
