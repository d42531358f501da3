"""Export tab, "Export interactive page", in headless Chromium: the main view and a study grid as zips,
each unpacked, served on loopback with ``python -m http.server`` and opened in a second tab.

The app runs in this process on a tiny PIAD tree with a small model
(see test_explorer_browser). Screenshots: /tmp/share_page_shots/.
"""

from __future__ import annotations

import io
import json
import re
import zipfile

import numpy as np
import pytest
from test_explorer_browser import drag, open_explorer, scene_canvas, wait_for
from test_explorer_state import build_small_checkpoint
from test_explorer_studies import build_study_tree
from test_explorer_studies_browser import download, run_and_wait
from test_share_page import (
    StaticServer,
    changed_between,
    choose_step,
    on_paper_map,
    open_page,
    red_and_grey,
    view_pixels,
    wait_for_colours,
)

from explorer.app import create_app
from explorer.studies.controller import study_state
from iag.render import share_page

pytestmark = [pytest.mark.usefixtures("app_threads"), pytest.mark.browser, pytest.mark.timeout(240), pytest.mark.slow]


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    root = tmp_path_factory.mktemp("share")
    tree = build_study_tree(root / "piad")
    explorer = create_app(tree, "Seen", [build_small_checkpoint(root / "small.pt")], host="127.0.0.1", port=0)
    try:
        yield explorer
    finally:
        explorer.stop()


def unpack(content: bytes, into) -> tuple[str, dict]:
    archive = zipfile.ZipFile(io.BytesIO(content))
    [folder] = {name.split("/")[0] for name in archive.namelist()}
    assert sorted(archive.namelist()) == sorted(f"{folder}/{name}" for name in share_page.PAGE_FILES)
    archive.extractall(into)
    return folder, json.loads((into / folder / "page.json").read_text())


def test_main_view_and_study_pages_from_the_export_tab(app, page, browser, tmp_path):
    session = open_explorer(app, page)
    # Turn the camera away from its start, so the page must take the browser's camera to match.
    box = scene_canvas(page)
    middle = (box["x"] + box["width"] * 0.5, box["y"] + box["height"] * 0.8)
    drag(page, middle, (middle[0] + 160, middle[1] - 40))
    wait_for(lambda: session.client.camera.position[0] < -0.5 or session.client.camera.position[0] > 0.5,
             what="the camera to turn")
    page.get_by_role("tab", name="Export").click()
    name, content = download(page, "Export interactive page")
    camera = session.client.camera
    assert re.fullmatch(r"iag_page_\d{8}-\d{6}\.zip", name)
    assert len(content) <= 5 * 1_000_000
    folder, record = unpack(content, tmp_path / "main")
    state = session.state
    assert record["title"].startswith(f"{state.image.name} on {state.cloud.name}")
    assert [s["name"] for s in record["steps"]] == list(share_page.STEPS)  # the sample's cloud has labels
    [cloud] = record["clouds"]
    assert cloud["metrics"]["SIM"] == pytest.approx(state.metrics()["SIM"], abs=1e-6)
    np.testing.assert_allclose(record["camera"]["position"], camera.position, atol=1e-3)
    np.testing.assert_allclose(record["camera"]["look_at"], camera.look_at, atol=1e-3)

    viewer = browser.new_context(viewport={"width": 1200, "height": 800}).new_page()
    server = StaticServer(tmp_path / "main" / folder)
    try:
        refused = open_page(viewer, server)
        choose_step(viewer, "prediction")
        pixels = wait_for_colours(viewer, "explorer_main_prediction", lambda p: red_and_grey(p)[0].sum() > 300)
        choose_step(viewer, "ground truth")
        truth = view_pixels(viewer, "explorer_main_ground_truth")
        changed = changed_between(pixels, truth)
        assert changed.sum() > 100
        assert on_paper_map(pixels)[changed].mean() > 0.9 and on_paper_map(truth)[changed].mean() > 0.9
        assert red_and_grey(truth)[1][changed].sum() > 50  # the truth's grey where the prediction was red
        assert refused == []
    finally:
        server.stop()

    # The study on show: its grid, its labels as the scene shows them.
    studies = study_state(session)
    page.get_by_role("tab", name="Studies").click()
    run_and_wait(page, session, studies, "Ground on these clouds")
    page.get_by_role("tab", name="Export").click()
    _, content = download(page, "Export interactive page")
    folder, record = unpack(content, tmp_path / "study")
    study = studies.study
    assert [c["title"] for c in record["clouds"]] == [n.title.text for n in studies.scene.cells]
    assert [c["caption"] for c in record["clouds"]] == [n.caption.text for n in studies.scene.cells]
    assert len(record["images"]) == 1 and record["images"][0]["title"] == studies.scene.lead_label.text
    np.testing.assert_allclose([c["centre"] for c in record["clouds"]],
                               [n.cloud.position for n in studies.scene.cells], atol=1e-6)
    assert study.title in record["title"]
    viewer.context.close()
