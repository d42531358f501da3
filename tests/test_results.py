"""iag.evaluation.results: a split's figures equal iag-eval's JSON; ranking, filters, confusion, two models; files and cache."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch

import iag
from iag.constants import AFFORDANCES
from iag.data.piad_dataset import PiadDataset
from iag.errors import CheckpointError, FileFormatError, InputError
from iag.evaluation.eval_command import run_evaluation
from iag.evaluation.metrics import METRIC_NAMES
from iag.evaluation.results import (
    ALL,
    CheckpointFile,
    ResultsCache,
    SplitEvaluation,
    SplitResults,
    compare_results,
    default_cache_dir,
    evaluate_split,
    read_eval_results,
    results_key,
)

from test_explorer_state import build_small_checkpoint, build_tiny_tree

from conftest import ASSETS
DATA, MODEL = ASSETS / "synthpiad", ASSETS / "demo_model.pt"

pytestmark = pytest.mark.usefixtures("one_thread")


def close(a: float, b: float | None) -> bool:
    """Equal to float precision; None (iag-eval's JSON for NaN) equals NaN."""
    if b is None:
        return math.isnan(a)
    return math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-12)


@pytest.fixture(scope="module")
def bundled(tmp_path_factory):
    """iag-eval's run on the bundled Seen test split, and the same split in steps."""
    if not (DATA.is_dir() and MODEL.is_file()):
        pytest.skip("the bundled SynthPIAD or demo model is missing")
    out = tmp_path_factory.mktemp("eval") / "seen.json"
    run = run_evaluation(DATA, "Seen", MODEL, out, save_predictions=True, device="cpu", progress=False)
    key = results_key(MODEL, DATA, "Seen")
    stepped = evaluate_split(iag.load_model(MODEL), key, batch_size=8)
    return run, json.loads(out.read_text()), stepped, out, key


def test_figures_equal_iag_eval_json(bundled):
    run, document, results, _, key = bundled
    assert len(results) == len(document["samples"]) == 106
    for name in METRIC_NAMES:
        assert close(results.overall[name], document["overall"][name]), name
    assert list(results.per_affordance) == list(document["per_affordance"])
    for group, figures in document["per_affordance"].items():
        for name in METRIC_NAMES:
            assert close(results.per_affordance[group][name], figures[name]), (group, name)
    assert list(results.per_object) == list(document["per_object"])
    for group, figures in document["per_object"].items():
        for name in METRIC_NAMES:
            assert close(results.per_object[group][name], figures[name]), (group, name)
    for i, sample in enumerate(document["samples"]):
        assert results.images[i] == sample["image"] and results.clouds[i] == sample["cloud"]
        assert results.predicted[i] == sample["predicted_affordance"] and results.affordances[i] == sample["affordance"]
        for name in METRIC_NAMES:
            assert close(results.values[name][i], sample[name]), (i, name)
    # The one line shows the digits iag-eval prints in its overall table.
    printed = run.result.tables("Seen").split("\n\n")[0]
    digits = {m: re.search(rf"^{m}\s*\|\s*(\S+)", printed, re.M).group(1) for m in METRIC_NAMES}
    assert results.overall_line() == " · ".join(f"{m} {digits[m]}" for m in METRIC_NAMES)
    assert results.overall_line() == "AUC 97.01 · aIOU 69.72 · SIM 0.855 · MAE 0.078"  # the model card's figures
    # iag-eval now records what identifies the model and the data.
    assert document["checkpoint_sha256"] == key.checkpoint_sha256
    assert (document["eval"]["setting"], document["eval"]["split"]) == ("Seen", "test")


def test_read_eval_results_equals_evaluated(bundled):
    _, _, evaluated, out, key = bundled
    loaded = read_eval_results(out, key, model="demo")
    assert loaded.key == key and loaded.source == str(out) and loaded.model == "demo"
    assert loaded.pair_keys == evaluated.pair_keys and loaded.predicted == evaluated.predicted
    for name in METRIC_NAMES:
        np.testing.assert_array_equal(loaded.values[name], evaluated.values[name])
    assert loaded.overall_line() == evaluated.overall_line()


def test_confusion_counts_each_pair_once(bundled):
    _, document, results, _, _ = bundled
    confusion = results.confusion
    counted: dict[tuple[str, str], int] = {}
    for s in document["samples"]:
        counted[(s["affordance"], s["predicted_affordance"])] = counted.get((s["affordance"], s["predicted_affordance"]), 0) + 1
    for (true, predicted), n in counted.items():
        assert confusion.counts[confusion.labels.index(true), confusion.labels.index(predicted)] == n
    assert confusion.pairs == 106 and confusion.counts.sum() == sum(counted.values())
    right = sum(1 for s in document["samples"] if s["affordance"] == s["predicted_affordance"])
    assert confusion.accuracy == pytest.approx(right / 106)
    assert list(confusion.labels) == [a for a in AFFORDANCES if a in confusion.labels]


def test_ranking_and_filters(bundled):
    _, document, results, _, _ = bundled
    samples = document["samples"]
    for metric in METRIC_NAMES:
        for worst_first in (True, False):
            defined = [i for i, s in enumerate(samples) if s[metric] is not None]
            lower_first = worst_first != (metric == "MAE")
            expected = sorted(defined, key=lambda i: (samples[i][metric] if lower_first else -samples[i][metric], i))
            expected += [i for i, s in enumerate(samples) if s[metric] is None]
            assert results.ranked(metric, worst_first=worst_first).tolist() == expected, (metric, worst_first)
    worst = results.ranked("AUC")[0]
    assert samples[worst]["AUC"] == min(s["AUC"] for s in samples if s["AUC"] is not None)
    # Filters keep exactly the pairs of the object and / or affordance.
    for object_class, affordance in (("Bag", ALL), (ALL, "grasp"), ("Mug", "grasp"), ("Bag", "sit")):
        found = results.ranked("aIOU", object_class=object_class, affordance=affordance).tolist()
        wanted = {i for i, s in enumerate(samples) if object_class in (ALL, s["object"]) and affordance in (ALL, s["affordance"])}
        assert set(found) == wanted and len(found) == len(wanted)
    rows = results.rows(results.ranked("MAE")[:3])
    assert [r["rank"] for r in rows] == [1, 2, 3] and rows[0]["MAE"] >= rows[1]["MAE"] >= rows[2]["MAE"]
    text = results.csv_text(results.ranked("AUC")[:5]).splitlines()
    assert text[0] == "rank,image,cloud,object,affordance,AUC,aIOU,SIM,MAE,predicted" and len(text) == 6
    assert text[1].startswith(f"1,{Path(samples[worst]['image']).stem},")
    with pytest.raises(InputError, match="metric"):
        results.ranked("IoU")


def test_nan_pairs_rank_last_and_stay_out_of_the_means():
    def sample(i, auc, mae):
        return {"index": i, "image": f"/d/Img_Test_Bag_lift_{i}.jpg", "cloud": f"/d/Point_Test_Bag_{i}.txt", "object": "Bag",
                "affordance": "lift", "predicted_affordance": "lift" if i % 2 else "grasp", "AUC": auc, "aIOU": auc,
                "SIM": 0.5, "MAE": mae}

    results = SplitResults.from_samples([sample(0, 80.0, 0.1), sample(1, None, 0.3), sample(2, 60.0, 0.2)])
    assert results.ranked("AUC").tolist() == [2, 0, 1] and results.ranked("AUC", worst_first=False).tolist() == [0, 2, 1]
    assert results.ranked("MAE").tolist() == [1, 2, 0]
    assert results.overall["AUC"] == pytest.approx(70.0) and results.overall["defined_pairs"] == 2
    assert results.confusion.accuracy == pytest.approx(1 / 3)


def test_two_models_pair_by_pair(bundled):
    _, document, results, _, _ = bundled
    samples = document["samples"]
    shuffled = [dict(s, AUC=None if s["AUC"] is None else s["AUC"] - i % 7) for i, s in enumerate(samples)][::-1]
    other = SplitResults.from_samples(shuffled)
    diff = compare_results(results, other, "AUC")
    for i, s in enumerate(samples):
        assert diff.difference[i] == pytest.approx(-(i % 7))
    first = diff.most_different()[0]
    assert abs(diff.difference[first]) == 6
    assert diff.summary()["worse"] == sum(1 for i in range(len(samples)) if i % 7)
    with pytest.raises(InputError, match="same pairs"):
        compare_results(results, SplitResults.from_samples(samples[:10]))


# ---------------------------------------------------------------- files


def test_mismatched_or_damaged_files_are_refused(bundled, tmp_path):
    _, document, _, out, key = bundled
    cases = {
        "dataset": dict(document, eval=dict(document["eval"], data=str(tmp_path / "other"))),
        "setting": dict(document, eval=dict(document["eval"], setting="Unseen")),
        "split": dict(document, eval=dict(document["eval"], split="val")),
        "checkpoint": dict(document, checkpoint_sha256="0" * 64),
    }
    for which, changed in cases.items():
        path = tmp_path / f"{which}.json"
        path.write_text(json.dumps(changed))
        with pytest.raises(FileFormatError, match=rf"^{re.escape(str(path))}: refused.*{which}:"):
            read_eval_results(path, key)
    # Without a recorded hash, the checkpoint path decides.
    old = {k: v for k, v in document.items() if k != "checkpoint_sha256"}
    path = tmp_path / "old.json"
    path.write_text(json.dumps(old))
    assert len(read_eval_results(path, key, checkpoint=MODEL)) == 106
    with pytest.raises(FileFormatError, match="checkpoint: .*no checkpoint hash"):
        read_eval_results(path, key, checkpoint=tmp_path / "other.pt")
    damaged = {
        "truncated.json": out.read_text()[:5000],
        "foreign.json": json.dumps({"hello": 1}),
        "samples.json": json.dumps(dict(document, samples=[{"image": "x"}])),
        "binary.json": b"\xff\xfe\x00",
    }
    for name, content in damaged.items():
        path = tmp_path / name
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
        with pytest.raises(FileFormatError, match=re.escape(str(path))):
            read_eval_results(path, key)
    with pytest.raises(FileFormatError, match="no such results file"):
        read_eval_results(tmp_path / "missing.json", key)


# ---------------------------------------------------------------- steps, cancel, cache


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    tree = build_tiny_tree(root / "piad")
    checkpoint = build_small_checkpoint(root / "small.pt")
    return tree, checkpoint


def test_steps_corruption_and_cancel(tiny, tmp_path):
    tree, checkpoint = tiny
    model = iag.load_model(checkpoint)
    for corruption in (None, "partial:0.4"):
        run = run_evaluation(tree, "Seen", checkpoint, tmp_path / "r.json", corruption=corruption, seed=3, device="cpu",
                             batch_size=1, progress=False)
        key = results_key(checkpoint, tree, "Seen", corruption=corruption, seed=3)
        steps = SplitEvaluation(model, PiadDataset(tree, "Seen", "test"), key, batch_size=1)
        seen = []
        results = steps.run(progress=lambda done, total: seen.append((done, total)))
        assert seen == [(1, 2), (2, 2)]
        for i, sample in enumerate(run.result.samples):
            for name in METRIC_NAMES:
                assert close(results.values[name][i], None if math.isnan(sample[name]) else sample[name])
    # Cancelled after the first step: nothing returned, nothing cached; a second run completes.
    cache = ResultsCache(tmp_path / "cache")
    key = results_key(checkpoint, tree, "Seen")
    calls = []

    def cancel_after_one() -> bool:
        calls.append(1)
        return len(calls) > 1

    assert evaluate_split(model, key, cache=cache, batch_size=1, cancelled=cancel_after_one) is None
    assert cache.get(key) is None and not (tmp_path / "cache").exists()
    again = evaluate_split(model, key, cache=cache, batch_size=1)
    assert again is not None and len(again) == 2


def test_cache_hit_then_invalidated_by_a_new_checkpoint(tiny, tmp_path, monkeypatch):
    tree, source = tiny
    checkpoint = tmp_path / "model.pt"
    checkpoint.write_bytes(source.read_bytes())
    model = iag.load_model(checkpoint)
    steps = []
    original = SplitEvaluation.step
    monkeypatch.setattr(SplitEvaluation, "step", lambda self: steps.append(1) or original(self))

    first = evaluate_split(model, results_key(checkpoint, tree, "Seen"), cache=ResultsCache(tmp_path / "c"))
    assert steps and first.source == "evaluated"
    steps.clear()
    # A new process (a fresh cache object) finds it on disk, without evaluating.
    fresh = ResultsCache(tmp_path / "c")
    second = evaluate_split(model, results_key(checkpoint, tree, "Seen"), cache=fresh)
    assert not steps and fresh.disk_hits == 1 and second.source == "cache"
    for name in METRIC_NAMES:
        np.testing.assert_array_equal(first.values[name], second.values[name])
    assert second.overall_line() == first.overall_line()
    # Other weights in the same file: another key, evaluated again.
    build_small_checkpoint(checkpoint, seed=1)
    model = iag.load_model(checkpoint)
    third = evaluate_split(model, results_key(checkpoint, tree, "Seen"), cache=fresh)
    assert steps and third.source == "evaluated" and third.key != second.key
    # A damaged cache file is a miss, then replaced.
    path = fresh.path(third.key)
    path.write_text("{ not json")
    assert ResultsCache(tmp_path / "c").get(third.key) is None
    fresh.put(third)
    assert ResultsCache(tmp_path / "c").get(third.key) is not None


def test_checkpoint_file_refuses_a_changed_file(tiny, tmp_path):
    _, source = tiny
    path = tmp_path / "m.pt"
    path.write_bytes(source.read_bytes())
    handle = CheckpointFile(path)
    assert handle.sha256() == results_key(path, tmp_path, "Seen").checkpoint_sha256
    torch.save({"model": {}}, path)
    with pytest.raises(CheckpointError, match="changed on disk"):
        handle.sha256()


def test_default_cache_dir(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert default_cache_dir() == tmp_path / "iag-explore"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert default_cache_dir() == Path.home() / ".cache" / "iag-explore"
