"""PIAD evaluation metrics: AUC, aIOU, SIM and MAE, per pair and per dataset.

A *pair* is one (image, point cloud) test sample: a predicted heatmap ``p``
and a soft ground truth ``t``, both of length ``N``. The protocol (the
authors' evaluation script, restated in the PIAD reference):

- ``SIM = sum(min(p / (sum p + 1e-12), t / (sum t + 1e-12)))``.
- ``MAE = mean |p - t|``.
- ``AUC``: ROC AUC of the binary truth ``t >= 0.5`` scored by ``p``, equal
  to scikit-learn's ``roc_auc_score`` (ties count one half).
- ``aIOU``: mean over the thresholds ``linspace(0, 1, 20)`` of
  ``IoU(p >= thr, t >= 0.5)``.

AUC and aIOU are undefined (NaN) for a pair whose binary truth has no
positive point, and such pairs are left out of their averages; SIM and MAE
average over all pairs. AUC and aIOU are reported in percent.

All functions take numpy arrays or CPU tensors ``[K, N]`` (``[N]`` counts as
one pair) and compute in float64.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from iag.errors import InputError

METRIC_NAMES: tuple[str, ...] = ("AUC", "aIOU", "SIM", "MAE")
IOU_THRESHOLDS = np.linspace(0.0, 1.0, 20)
POSITIVE_THRESHOLD = 0.5  # a ground-truth point counts as positive from here on
SIM_EPS = 1e-12
# Decimals per metric as the paper's tables print them (AUC/aIOU in percent).
TABLE_DECIMALS: dict[str, int] = {"AUC": 2, "aIOU": 2, "SIM": 3, "MAE": 3}


def _as_pairs(pred, gt) -> tuple[np.ndarray, np.ndarray]:
    """Check and convert ``pred``/``gt`` to float64 arrays ``[K, N]``."""
    arrays = []
    for name, value in (("pred", pred), ("gt", gt)):
        if hasattr(value, "detach"):  # torch tensor
            value = value.detach().cpu().numpy()
        try:
            array = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InputError(f"{name}: expected a numeric array [K, N], got {type(value).__name__}") from exc
        if array.ndim == 1:
            array = array[None, :]
        if array.ndim != 2 or array.shape[1] == 0:
            raise InputError(f"{name}: expected shape [K, N] with N >= 1, got {list(np.shape(value))}")
        if not np.isfinite(array).all():
            raise InputError(f"{name}: contains NaN or infinite values")
        arrays.append(array)
    p, t = arrays
    if p.shape != t.shape:
        raise InputError(f"pred and gt must have the same shape [K, N], got {list(p.shape)} and {list(t.shape)}")
    return p, t


def roc_auc(scores: np.ndarray, positive: np.ndarray) -> np.ndarray:
    """ROC AUC per row, as scikit-learn's ``roc_auc_score`` defines it.

    Uses the Mann-Whitney statistic with average ranks for tied scores,
    ``AUC = (R_pos - n_pos (n_pos + 1) / 2) / (n_pos n_neg)``, which is the
    area under the ROC curve with ties counted one half.

    Args:
        scores: ``[K, N]`` float scores.
        positive: ``[K, N]`` bool binary truth.

    Returns:
        ``[K]`` float64 AUC in [0, 1]; NaN for a row without a positive or
        without a negative point (the curve is undefined there).
    """
    scores = np.asarray(scores, dtype=np.float64)
    positive = np.asarray(positive, dtype=bool)
    if scores.ndim != 2 or scores.shape != positive.shape:
        raise InputError(f"scores and positive must both be [K, N], got {list(scores.shape)} and {list(positive.shape)}")
    k, n = scores.shape
    order = np.argsort(scores, axis=1)  # order within a tie is irrelevant
    sorted_scores = np.take_along_axis(scores, order, axis=1)
    sorted_positive = np.take_along_axis(positive, order, axis=1)
    index = np.broadcast_to(np.arange(n), (k, n))
    # A tie group spans sorted positions [start, end]; its members share the
    # average of the 1-based ranks start+1 .. end+1.
    new_group = np.ones((k, n), dtype=bool)
    new_group[:, 1:] = sorted_scores[:, 1:] != sorted_scores[:, :-1]
    start = np.maximum.accumulate(np.where(new_group, index, 0), axis=1)
    ends_group = np.ones((k, n), dtype=bool)
    ends_group[:, :-1] = new_group[:, 1:]
    end = np.minimum.accumulate(np.where(ends_group, index, n)[:, ::-1], axis=1)[:, ::-1]
    ranks = (start + end) / 2.0 + 1.0  # half-integers: the sums below are exact
    n_pos = sorted_positive.sum(axis=1).astype(np.float64)
    n_neg = n - n_pos
    rank_sum = np.where(sorted_positive, ranks, 0.0).sum(axis=1)
    u = rank_sum - n_pos * (n_pos + 1.0) / 2.0
    with np.errstate(invalid="ignore", divide="ignore"):
        auc = u / (n_pos * n_neg)
    auc[(n_pos == 0) | (n_neg == 0)] = np.nan
    return auc


def average_iou(scores: np.ndarray, positive: np.ndarray, thresholds: np.ndarray = IOU_THRESHOLDS) -> np.ndarray:
    """aIOU per row: mean over ``thresholds`` of ``IoU(scores >= thr, positive)``.

    IoU is ``|A & B| / |A | B|`` with no epsilon, as in the authors'
    evaluation: whenever ``positive`` has a point the union is non-empty, so
    the division is always defined where aIOU is. Rows without a positive
    point give NaN.

    Args:
        scores: ``[K, N]`` float scores.
        positive: ``[K, N]`` bool binary truth.
        thresholds: ``[T]`` thresholds, ``linspace(0, 1, 20)`` by default.

    Returns:
        ``[K]`` float64 aIOU in [0, 1] (NaN where undefined).
    """
    scores = np.asarray(scores, dtype=np.float64)
    positive = np.asarray(positive, dtype=bool)
    if scores.ndim != 2 or scores.shape != positive.shape:
        raise InputError(f"scores and positive must both be [K, N], got {list(scores.shape)} and {list(positive.shape)}")
    n_pos = np.count_nonzero(positive, axis=1)
    iou_sum = np.zeros(scores.shape[0], dtype=np.float64)
    for threshold in np.asarray(thresholds, dtype=np.float64):
        selected = scores >= threshold
        intersection = np.count_nonzero(selected & positive, axis=1)
        union = np.count_nonzero(selected, axis=1) + n_pos - intersection
        with np.errstate(invalid="ignore", divide="ignore"):
            iou_sum += intersection / union
    aiou = iou_sum / len(thresholds)
    aiou[n_pos == 0] = np.nan
    return aiou


def per_sample_metrics(pred, gt) -> dict[str, np.ndarray]:
    """The four metrics of every pair.

    Args:
        pred: ``[K, N]`` predicted heatmaps (``[N]`` for one pair).
        gt: ``[K, N]`` soft ground truth.

    Returns:
        ``{"AUC", "aIOU", "SIM", "MAE"}`` -> ``[K]`` float64 arrays; AUC and
        aIOU in percent and NaN for pairs without a positive point (AUC also
        for pairs whose points are all positive, where no ROC curve exists).
    """
    p, t = _as_pairs(pred, gt)
    positive = t >= POSITIVE_THRESHOLD
    p_norm = p / (p.sum(axis=1, keepdims=True) + SIM_EPS)
    t_norm = t / (t.sum(axis=1, keepdims=True) + SIM_EPS)
    return {
        "AUC": 100.0 * roc_auc(p, positive),
        "aIOU": 100.0 * average_iou(p, positive),
        "SIM": np.minimum(p_norm, t_norm).sum(axis=1),
        "MAE": np.abs(p - t).mean(axis=1),
    }


def _nanmean(values: np.ndarray) -> float:
    """Mean of the non-NaN entries; NaN (without a warning) when there are none."""
    defined = values[~np.isnan(values)]
    return float(defined.mean()) if defined.size else math.nan


def summarize(per_sample: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Dataset figures from per-pair values (see :func:`per_sample_metrics`).

    AUC and aIOU average the pairs where they are defined, SIM and MAE all
    pairs. Also returns ``pairs`` (the number of pairs) and ``defined_pairs``
    (those with a defined aIOU, i.e. a positive point).
    """
    missing = [name for name in METRIC_NAMES if name not in per_sample]
    if missing:
        raise InputError(f"per_sample: missing metric(s) {missing}; expected keys {list(METRIC_NAMES)}")
    values = {name: np.asarray(per_sample[name], dtype=np.float64).reshape(-1) for name in METRIC_NAMES}
    sizes = {v.size for v in values.values()}
    if len(sizes) != 1:
        raise InputError(f"per_sample: metric arrays have different lengths {sorted(sizes)}")
    return {
        "AUC": _nanmean(values["AUC"]),
        "aIOU": _nanmean(values["aIOU"]),
        "SIM": float(values["SIM"].mean()) if values["SIM"].size else math.nan,
        "MAE": float(values["MAE"].mean()) if values["MAE"].size else math.nan,
        "pairs": int(values["SIM"].size),
        "defined_pairs": int(np.count_nonzero(~np.isnan(values["aIOU"]))),
    }


def piad_metrics(pred, gt) -> dict[str, float]:
    """The PIAD dataset figures of ``K`` test pairs.

    Args:
        pred: ``[K, N]`` predicted heatmaps in [0, 1].
        gt: ``[K, N]`` soft ground truth in [0, 1].

    Returns:
        ``{"AUC": %, "aIOU": %, "SIM", "MAE", "pairs", "defined_pairs"}``;
        AUC and aIOU over the pairs with a positive point (NaN if none),
        SIM and MAE over all pairs.
    """
    return summarize(per_sample_metrics(pred, gt))


def grouped_metrics(
    per_sample: Mapping[str, np.ndarray],
    keys: Sequence[str],
    order: Sequence[str] | None = None,
) -> dict[str, dict[str, float]]:
    """Dataset figures per group of pairs (e.g. per affordance or per object).

    Args:
        per_sample: output of :func:`per_sample_metrics`, arrays ``[K]``.
        keys: ``K`` group names, one per pair.
        order: optional group order (e.g. ``AFFORDANCES``); groups without a
            pair are left out, and keys outside ``order`` follow in order of
            first appearance. Default: order of first appearance.

    Returns:
        ``{group: summarize(pairs of that group)}``, same averaging rules as
        :func:`summarize` within each group.
    """
    keys = [str(key) for key in keys]
    size = len(np.asarray(per_sample["SIM"]).reshape(-1)) if "SIM" in per_sample else None
    if size is not None and len(keys) != size:
        raise InputError(f"keys: expected one group name per pair ({size}), got {len(keys)}")
    present = list(dict.fromkeys(keys))
    if order is not None:
        wanted = [name for name in order if name in set(present)]
        present = wanted + [name for name in present if name not in set(wanted)]
    key_array = np.asarray(keys, dtype=object)
    groups = {}
    for name in present:
        mask = key_array == name
        groups[name] = summarize({m: np.asarray(per_sample[m]).reshape(-1)[mask] for m in METRIC_NAMES})
    return groups


def format_metric(metric: str, value: float) -> str:
    """``value`` with the decimals of the paper's tables (:data:`TABLE_DECIMALS`); NaN prints as ``-``."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.{TABLE_DECIMALS.get(metric, 3)}f}"


def format_table(
    columns: Mapping[str, Mapping[str, float]],
    metrics: Sequence[str] = METRIC_NAMES,
    title: str | None = None,
) -> str:
    """A plain-text table like the paper's Tab. 1 / C.2: metric rows, group columns.

    Args:
        columns: ``{column name: {metric: value}}``, e.g. ``{"Seen": piad_metrics(...)}``
            or the output of :func:`grouped_metrics`.
        metrics: the rows, in order.
        title: an optional first line.

    Returns:
        The table as text (no trailing newline); NaN prints as ``-``.
    """
    names = list(columns)
    header = ["Metric", *names]
    rows = [header]
    for metric in metrics:
        rows.append([metric, *(format_metric(metric, columns[name].get(metric, math.nan)) for name in names)])
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    lines = [] if title is None else [title]
    for i, row in enumerate(rows):
        cells = [row[0].ljust(widths[0])] + [cell.rjust(widths[j + 1]) for j, cell in enumerate(row[1:])]
        lines.append(" | ".join(cells))
        if i == 0:
            lines.append("-+-".join("-" * w for w in widths))
    return "\n".join(lines)
