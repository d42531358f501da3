"""PIAD metrics against scikit-learn and direct per-pair computations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sklearn.metrics import roc_auc_score

from iag.errors import InputError
from iag.evaluation.metrics import format_table, grouped_metrics, per_sample_metrics, piad_metrics, roc_auc


def direct_pair(p: np.ndarray, t: np.ndarray) -> dict[str, float]:
    """One pair, written as plainly as the protocol reads."""
    truth = (t >= 0.5).astype(int)
    sim = float(np.sum(np.minimum(p / (p.sum() + 1e-12), t / (t.sum() + 1e-12))))
    mae = float(np.sum(np.abs(p - t)) / len(p))
    if truth.sum() == 0:
        return {"AUC": math.nan, "aIOU": math.nan, "SIM": sim, "MAE": mae}
    ious = []
    for thr in np.linspace(0, 1, 20):
        mask = (p >= thr).astype(int)
        ious.append((mask & truth).sum() / (mask | truth).sum())
    auc = roc_auc_score(truth, p) if 0 < truth.sum() < len(t) else math.nan
    return {"AUC": 100 * auc, "aIOU": 100 * float(np.mean(ious)), "SIM": sim, "MAE": mae}


def random_pairs(rng, k, n, levels=None):
    p = rng.random((k, n))
    if levels is not None:  # quantised scores: many ties
        p = np.round(p * levels) / levels
    t = rng.random((k, n)) ** 3
    return p, t


@pytest.mark.parametrize("levels", [None, 3, 10, 50])
def test_auc_equals_sklearn_with_ties(levels):
    rng = np.random.default_rng(levels or 1)
    p, t = random_pairs(rng, 60, 500, levels)
    positive = t >= 0.5
    ours = roc_auc(p, positive)
    theirs = np.array([roc_auc_score(positive[i], p[i]) for i in range(len(p))])
    # Same value; only the last bit may differ (sklearn integrates a trapezoid,
    # we divide the exact Mann-Whitney count once).
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-14)


def test_auc_all_equal_scores_is_one_half():
    positive = np.zeros((1, 100), dtype=bool)
    positive[0, :7] = True
    scores = np.full((1, 100), 0.3)
    assert roc_auc(scores, positive)[0] == 0.5 == roc_auc_score(positive[0], scores[0])


def test_auc_single_positive():
    rng = np.random.default_rng(3)
    scores = np.round(rng.random((20, 64)) * 4) / 4
    positive = np.zeros((20, 64), dtype=bool)
    positive[np.arange(20), rng.integers(0, 64, 20)] = True
    expected = [roc_auc_score(positive[i], scores[i]) for i in range(20)]
    np.testing.assert_allclose(roc_auc(scores, positive), expected, rtol=0, atol=1e-14)


def test_auc_known_values():
    # Perfect, reversed and a hand-counted case (3 of 4 pos/neg pairs ordered, one tie).
    positive = np.array([[True, True, False, False]] * 3)
    scores = np.array([[0.9, 0.8, 0.1, 0.2], [0.1, 0.2, 0.9, 0.8], [0.9, 0.5, 0.5, 0.1]])
    np.testing.assert_array_equal(roc_auc(scores, positive), [1.0, 0.0, (3 + 0.5) / 4])


def test_auc_undefined_without_both_classes():
    scores = np.random.default_rng(0).random((2, 10))
    positive = np.array([[False] * 10, [True] * 10])
    assert np.isnan(roc_auc(scores, positive)).all()


@pytest.mark.parametrize("levels", [None, 5])
def test_per_sample_matches_direct_formulas(levels):
    rng = np.random.default_rng(7)
    p, t = random_pairs(rng, 40, 300, levels)
    t[3] = 0.2 * t[3]  # no positive point: AUC and aIOU undefined
    t[5, :] = 0.0
    p[8, :] = 0.0  # an all-zero prediction
    ours = per_sample_metrics(p, t)
    for i in range(len(p)):
        expected = direct_pair(p[i], t[i])
        for name, value in expected.items():
            if math.isnan(value):
                assert math.isnan(ours[name][i]), (name, i)
            else:
                assert ours[name][i] == pytest.approx(value, rel=1e-12, abs=1e-12), (name, i)


def test_aiou_known_value():
    # Truth {0, 1}; prediction 1 at point 0, 0.5 at point 1, 0 at points 2, 3.
    p = np.array([1.0, 0.5, 0.0, 0.0])
    t = np.array([1.0, 0.6, 0.2, 0.0])
    thresholds = np.linspace(0, 1, 20)
    expected = np.mean([2 / 4 if thr == 0 else (2 / 2 if thr <= 0.5 else 1 / 2) for thr in thresholds])
    assert per_sample_metrics(p, t)["aIOU"][0] == pytest.approx(100 * expected, abs=1e-12)


def test_dataset_averaging_skips_undefined_pairs_only_for_auc_and_aiou():
    rng = np.random.default_rng(11)
    p, t = random_pairs(rng, 30, 200)
    t[:10] *= 0.4  # ten pairs without a positive point
    values = per_sample_metrics(p, t)
    figures = piad_metrics(p, t)
    assert figures["pairs"] == 30 and figures["defined_pairs"] == 20
    assert figures["AUC"] == pytest.approx(np.mean(values["AUC"][10:]))
    assert figures["aIOU"] == pytest.approx(np.mean(values["aIOU"][10:]))
    assert figures["SIM"] == pytest.approx(np.mean(values["SIM"]))
    assert figures["MAE"] == pytest.approx(np.mean(values["MAE"]))


def test_no_defined_pair_gives_nan_without_warning(recwarn):
    figures = piad_metrics(np.full((2, 5), 0.5), np.zeros((2, 5)))
    assert math.isnan(figures["AUC"]) and math.isnan(figures["aIOU"])
    assert figures["MAE"] == pytest.approx(0.5)
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


def test_accepts_tensors_and_float32():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(2)
    p, t = random_pairs(rng, 4, 64)
    from_tensor = piad_metrics(torch.tensor(p, dtype=torch.float32), torch.tensor(t))
    from_array = piad_metrics(p.astype(np.float32), t)
    assert from_tensor == from_array


def test_grouped_metrics_average_within_groups():
    rng = np.random.default_rng(5)
    p, t = random_pairs(rng, 12, 100)
    t[0] *= 0.3
    keys = ["sit", "grasp", "sit", "open"] * 3
    values = per_sample_metrics(p, t)
    groups = grouped_metrics(values, keys, order=("grasp", "contain", "open", "sit"))
    assert list(groups) == ["grasp", "open", "sit"]
    sit = np.array(keys) == "sit"
    assert groups["sit"]["pairs"] == 6 and groups["sit"]["defined_pairs"] == 5
    assert groups["sit"]["SIM"] == pytest.approx(values["SIM"][sit].mean())
    assert groups["sit"]["AUC"] == pytest.approx(np.nanmean(values["AUC"][sit]))
    assert groups["grasp"] == piad_metrics(p[1::4], t[1::4])


def test_grouped_metrics_rejects_wrong_key_count():
    values = per_sample_metrics(np.ones((3, 4)) * 0.5, np.ones((3, 4)))
    with pytest.raises(InputError, match="one group name per pair"):
        grouped_metrics(values, ["a", "b"])


def test_format_table_rows_and_decimals():
    text = format_table(
        {"Seen": {"AUC": 84.851, "aIOU": 20.5123, "SIM": 0.5454, "MAE": 0.0981}, "Unseen": {"AUC": math.nan, "aIOU": 7.95, "SIM": 0.3512, "MAE": 0.127}},
        title="Overall",
    )
    lines = text.splitlines()
    assert lines[0] == "Overall"
    assert [cell.strip() for cell in lines[1].split(" | ")] == ["Metric", "Seen", "Unseen"]
    assert len({len(line) for line in lines[1:]}) == 1  # aligned columns
    assert [line.split("|")[0].strip() for line in lines[3:]] == ["AUC", "aIOU", "SIM", "MAE"]
    assert "84.85" in lines[3] and lines[3].rstrip().endswith("-")
    assert "0.545" in lines[5] and "0.098" in lines[6]


@pytest.mark.parametrize(
    "pred, gt, match",
    [
        (np.ones((2, 3)), np.ones((2, 4)), "same shape"),
        (np.ones((2, 3, 1)), np.ones((2, 3, 1)), r"\[K, N\]"),
        (np.full((1, 3), np.nan), np.ones((1, 3)), "NaN"),
        ("abc", np.ones(3), "numeric"),
    ],
)
def test_bad_input(pred, gt, match):
    with pytest.raises(InputError, match=match):
        piad_metrics(pred, gt)
