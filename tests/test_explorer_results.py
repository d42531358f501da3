"""The Results tab without a browser: its figures equal iag-eval's JSON; ranking, opening, cancel, files, two models.

The tab's GUI is built on a viser server's global GUI through
:class:`explorer.headless.HeadlessClient` (notifications and downloads recorded); the panel's methods are
what its buttons call. The browser test (test_explorer_results_browser.py)
clicks the same buttons.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from iag.evaluation.eval_command import run_evaluation
from iag.evaluation.metrics import METRIC_NAMES

from explorer.app import open_context
from explorer.headless import headless_session
from explorer.panels.results import CHARTS, ResultsPanel, results_panel

from test_explorer_state import build_small_checkpoint

from conftest import ASSETS
DATA, MODEL = ASSETS / "synthpiad", ASSETS / "demo_model.pt"

pytestmark = [pytest.mark.usefixtures("app_threads"), pytest.mark.timeout(300)]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """iag-eval's JSON for the bundled Seen test split and demo model."""
    if not (DATA.is_dir() and MODEL.is_file()):
        pytest.skip("the bundled SynthPIAD or demo model is missing")
    out = tmp_path_factory.mktemp("eval") / "seen.json"
    run_evaluation(DATA, "Seen", MODEL, out, device="cpu", progress=False)
    return out, json.loads(out.read_text())


@pytest.fixture(scope="module")
def tab(reference, tmp_path_factory):
    root = tmp_path_factory.mktemp("results")
    small = build_small_checkpoint(root / "small.pt")
    # Started in the folder iag-eval wrote to, as a local user would: the path field may read files there.
    with pytest.MonkeyPatch.context() as patch:
        patch.chdir(reference[0].parent)
        context = open_context(DATA, "Seen", [MODEL, small], "cpu", warm_up=False, cache_dir=root / "cache")
    with headless_session(context) as session:
        yield session, results_panel(session), session.client


def digits(metric: str, value: float | None) -> str:
    return "-" if value is None else f"{value:.{2 if metric in ('AUC', 'aIOU') else 3}f}"


def evaluate(panel: ResultsPanel) -> None:
    before = panel.evaluations
    job = panel.start_evaluation()
    assert job is not None
    assert panel.wait(240) and panel.evaluations == before + 1


def test_evaluate_shows_iag_eval_figures(tab, reference):
    _, panel, _ = tab
    _, document = reference
    evaluate(panel)
    results = panel.shown.results
    line = " · ".join(f"{m} {digits(m, document['overall'][m])}" for m in METRIC_NAMES)
    assert line == "AUC 97.01 · aIOU 69.72 · SIM 0.855 · MAE 0.078"
    assert panel.overall.content.startswith(f"**{line}**") and "106 pairs" in panel.overall.content
    for table, groups in (("per_affordance", results.per_affordance), ("per_object", results.per_object)):
        assert list(groups) == list(document[table])
        for name, figures in document[table].items():
            for m in METRIC_NAMES:
                assert figures[m] is None and math.isnan(groups[name][m]) or groups[name][m] == pytest.approx(figures[m], rel=1e-12)
    for i, sample in enumerate(document["samples"]):
        for m in METRIC_NAMES:
            assert results.values[m][i] == pytest.approx(sample[m], rel=1e-12)
    # The ranked table's first rows are the JSON's lowest AUC pairs, in order.
    samples = document["samples"]
    lowest = sorted(range(len(samples)), key=lambda i: (samples[i]["AUC"], i))[:3]
    rows = [line for line in panel.table.content.splitlines() if line.startswith(("| 1 |", "| 2 |", "| 3 |"))]
    for row, i in zip(rows, lowest):
        assert Path(samples[i]["image"]).stem.replace("_", "\\_") in row.replace("\u200b", "")
        assert row.split(" | ")[1] == digits("AUC", samples[i]["AUC"])  # AUC first, right after the rank
    assert panel.confusion.label.endswith(f"{100 * results.confusion.accuracy:.1f}%")
    assert panel.bars_object.image.shape[0] > 200  # drawn (23 objects a row each), not the blank placeholder
    # A second Evaluate comes from the cache (nothing evaluated), with the same figures.
    evaluate(panel)
    assert panel.shown.results.source == "cache" and "From the cache" in panel.progress_text.content
    assert panel.overall.content.startswith(f"**{line}**")


def test_ranking_filters_and_csv(tab, reference):
    _, panel, client = tab
    _, document = reference
    samples = document["samples"]
    if panel.shown is None:
        evaluate(panel)
    panel.metric.value, panel.order.value = "MAE", "worst first"
    panel.object_filter.value, panel.affordance_filter.value = "Bag", "all"
    panel._redraw()
    bags = [i for i, s in enumerate(samples) if s["object"] == "Bag"]
    expected = sorted(bags, key=lambda i: (-samples[i]["MAE"], i))
    assert panel.ranked().tolist() == expected
    assert f"{len(bags)} pair(s), worst first by MAE" in panel.table.content
    assert panel.rank.max == len(bags)
    assert panel.download_csv()
    name, content = client.downloads[-1]
    rows = list(csv.DictReader(io.StringIO(content.decode())))
    assert name.endswith(".csv") and [r["image"] for r in rows] == [Path(samples[i]["image"]).stem for i in expected]
    assert float(rows[0]["MAE"]) == pytest.approx(samples[expected[0]]["MAE"])
    panel.order.value = "best first"
    panel.object_filter.value = "all"
    panel.affordance_filter.value = "grasp"
    panel._redraw()
    grasp = [i for i, s in enumerate(samples) if s["affordance"] == "grasp"]
    assert panel.ranked().tolist() == sorted(grasp, key=lambda i: (samples[i]["MAE"], i))
    panel.affordance_filter.value = "all"
    panel.metric.value = "AUC"
    panel.order.value = "worst first"
    panel._redraw(charts=True)


def test_open_worst_pair_as_the_input_tab_does(tab, reference):
    session, panel, client = tab
    _, document = reference
    samples = document["samples"]
    if panel.shown is None:
        evaluate(panel)
    panel.metric.value = "AUC"
    panel._redraw()
    worst = min(range(len(samples)), key=lambda i: (samples[i]["AUC"], i))
    assert panel.open_worst()
    state = session.state
    assert session.wait_idle(60)
    assert state.image.name == Path(samples[worst]["image"]).stem and state.cloud.name == Path(samples[worst]["cloud"]).stem
    assert state.is_current and state.result is not None
    # The live grounding of the opened pair gives the figures the evaluation recorded.
    live = state.metrics()
    for m in METRIC_NAMES:
        assert live[m] == pytest.approx(samples[worst][m], rel=1e-3, abs=1e-3), m
    assert state.image.name in panel.opened_text.content and panel.back_button.visible
    assert not panel.charts_folder.visible
    panel.back()
    assert panel.charts_folder.visible and not panel.back_button.visible
    # Rank 2 of the same list is the second-lowest AUC.
    second = sorted(range(len(samples)), key=lambda i: (samples[i]["AUC"], i))[1]
    assert panel.open_rank(2)
    assert session.wait_idle(60) and state.image.name == Path(samples[second]["image"]).stem
    assert not panel.open_rank(10_000) and client.notes[-1][0] == "No such rank"


def test_cancel_keeps_the_panel_consistent_and_a_second_evaluate_works(tab):
    session, panel, _ = tab
    if panel.shown is None:
        evaluate(panel)
    shown, overall = panel.shown, panel.overall.content
    panel.corruption.value = "jitter_relative"
    panel.level.value = 0.02
    assert panel.start_evaluation() is not None
    deadline = time.monotonic() + 120
    while panel.progress.value <= 0 and time.monotonic() < deadline:  # the corrupted run has begun
        time.sleep(0.05)
    # The tab keeps grounding meanwhile: a new pair is grounded while the evaluation runs.
    state = session.state
    assert panel.open_rank(3)
    wait = time.monotonic() + 60
    while not (state.is_current and session.wait_idle(0.05)) and time.monotonic() < wait:
        time.sleep(0.05)
    assert state.is_current and panel.running
    panel.cancel()
    assert panel.wait(120)
    assert panel.shown is shown and panel.overall.content == overall
    assert "Cancelled" in panel.progress_text.content
    assert not panel.evaluate_button.disabled and not panel.cancel_button.visible and not panel.progress.visible
    evaluate(panel)
    results = panel.shown.results
    assert results.key.corruption == "jitter_relative:0.02" and panel.shown.clean is not None
    clean = panel.shown.clean.overall
    assert f"(-{abs(results.overall['AUC'] - clean['AUC']):.2f})" in panel.overall.content or "(+" in panel.overall.content
    panel.corruption.value = "none (clean)"
    evaluate(panel)
    assert panel.shown.results.key.corruption is None


def test_damaged_or_mismatched_files_notify_and_change_nothing(tab, reference, tmp_path):
    _, panel, client = tab
    out, document = reference
    if panel.shown is None:
        evaluate(panel)
    shown, overall = panel.shown, panel.overall.content
    bad = {
        "damaged.json": out.read_text()[:3000],
        "dataset.json": json.dumps(dict(document, eval=dict(document["eval"], data=str(tmp_path)))),
        "checkpoint.json": json.dumps(dict(document, checkpoint_sha256="f" * 64)),
        "setting.json": json.dumps(dict(document, eval=dict(document["eval"], setting="Unseen"))),
    }
    for name, text in bad.items():
        path = out.parent / name  # where the path field may read
        path.write_text(text)
        assert not panel.load_path(str(path))
        title, body = client.notes[-1]
        assert title == "Results not loaded" and str(path) in body, body
        which = name.split(".")[0]
        if which != "damaged":
            assert f"{which}:" in body
        assert panel.shown is shown and panel.overall.content == overall
    assert not panel.load_upload(b"\xff\x00", "x.json") and client.notes[-1][0] == "Results not loaded"
    # The good file loads, with the same figures as the evaluation.
    assert panel.load_path(str(out))
    assert panel.shown.results.source == str(out) and panel.overall.content.split("**")[1] == overall.split("**")[1]
    assert panel.load_upload(out.read_bytes(), "seen.json")


def test_two_models_and_chart_downloads(tab, reference):
    session, panel, client = tab
    if panel.shown is None or panel.shown.results.key.corruption is not None:
        evaluate(panel)
    job = panel.start_comparison("small")
    assert job is not None and panel.wait(240)
    shown = panel.shown
    assert shown.other is not None and shown.other.model == "small"
    metric = panel.metric.value
    first, second = shown.results.values[metric], shown.other.values[metric]
    gap = np.abs(second - first)
    largest = int(np.nanargmax(gap))
    assert panel.differences.most_different()[0] == largest
    assert panel.scatter.visible and "differ most" in panel.different.content
    assert panel.open_different(1)
    assert session.wait_idle(60) and session.state.image.name == shown.results.image_names[largest]
    for name in CHARTS:
        content = panel.chart_png(name)
        with Image.open(io.BytesIO(content)) as image:
            assert image.format == "PNG" and image.width >= 800, name
    assert panel.download_chart("confusion matrix") and client.downloads[-1][0].endswith(".png")


def test_the_path_field_reads_only_under_the_data_cache_and_starting_folders(tab, reference, tmp_path):
    _, panel, client = tab
    out, _ = reference
    shown = panel.shown
    elsewhere = tmp_path / "seen.json"
    elsewhere.write_bytes(out.read_bytes())  # a valid results file, but outside the folders the field may read
    link = out.parent / "link.json"
    link.unlink(missing_ok=True)
    link.symlink_to(elsewhere)  # a link out of them counts as outside
    for typed in (str(elsewhere), str(link), str(out.parent / ".." / tmp_path.name / "seen.json"), "/etc/passwd"):
        assert not panel.load_path(typed), typed
        title, body = client.notes[-1]
        assert title == "Results not loaded" and "upload the file instead" in body, body
        # It says which folders, in words: no server path is shown in the page.
        assert "the data folder, the results cache or the folder iag-explore started in" in body
        assert str(out.parent.resolve()) not in body and str(panel.sources.cache.folder.resolve()) not in body
        assert panel.shown is shown
    # A relative path is taken from the folder iag-explore started in, whatever the process's folder is now.
    assert panel.load_path(out.name)
    assert Path(panel.shown.results.source) == out.resolve()
    # The same file as an upload loads from anywhere.
    assert panel.load_upload(elsewhere.read_bytes(), "seen.json")
