"""The Results tab in headless Chromium: Evaluate, read the overall line, open the worst pair.

Runs the bundled SynthPIAD Seen test split with the demo model; the worst
pair by AUC comes from iag-eval's own JSON of the same data and model.
Screenshot: /tmp/explorer_shots/results_tab.png (the README's comes from here).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from iag.evaluation.eval_command import run_evaluation

from explorer.app import create_app
from explorer.panels.results import results_panel

from test_explorer_browser import SHOTS, open_explorer, wait_for

from conftest import ASSETS
DATA, MODEL = ASSETS / "synthpiad", ASSETS / "demo_model.pt"

pytestmark = [pytest.mark.usefixtures("app_threads"), pytest.mark.browser, pytest.mark.timeout(300), pytest.mark.slow]


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    if not (DATA.is_dir() and MODEL.is_file()):
        pytest.skip("the bundled SynthPIAD or demo model is missing")
    root = tmp_path_factory.mktemp("results_browser")
    explorer = create_app(DATA, "Seen", [MODEL], host="127.0.0.1", port=0, cache_dir=root / "cache")
    SHOTS.mkdir(parents=True, exist_ok=True)
    try:
        yield explorer
    finally:
        explorer.stop()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "seen.json"
    run_evaluation(DATA, "Seen", MODEL, out, device="cpu", progress=False)
    return json.loads(out.read_text())


def test_evaluate_and_open_the_worst_pair(app, page, reference):
    session = open_explorer(app, page)
    page.get_by_role("tab", name="Results").click()
    page.get_by_role("button", name="Evaluate", exact=True).click()
    # The overall line, with the digits iag-eval's table shows for the same data and model.
    overall = reference["overall"]
    line = f"AUC {overall['AUC']:.2f} · aIOU {overall['aIOU']:.2f} · SIM {overall['SIM']:.3f} · MAE {overall['MAE']:.3f}"
    page.get_by_text(line, exact=True).wait_for(timeout=240_000)
    assert page.get_by_text(line, exact=True).inner_text() == line
    panel = results_panel(session)
    wait_for(lambda: not panel.running, timeout=30, what="the evaluation to end")
    page.get_by_role("button", name="Open worst pair").click()
    samples = reference["samples"]
    worst = min(samples, key=lambda s: s["AUC"] if s["AUC"] is not None else float("inf"))
    image = Path(worst["image"]).stem
    # The summary line at the top of the sidebar names the opened pair's image once it is grounded.
    page.get_by_text(re.compile(rf"image {re.escape(image)}")).first.wait_for(timeout=60_000)
    wait_for(lambda: session.state.image.name == image and session.state.is_current and session.wait_idle(0.1),
             timeout=60, what="the worst pair's grounding")
    assert session.state.cloud.name == Path(worst["cloud"]).stem
    page.get_by_role("button", name="Back to results").wait_for(timeout=10_000)
    page.get_by_role("button", name="Back to results").click()
    page.get_by_text("per affordance").first.wait_for(timeout=10_000)
    page.screenshot(path=str(SHOTS / "results_tab.png"))
