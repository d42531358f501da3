"""The study panels in headless Chromium: a one-image-many-clouds grid, its exports as downloads,
the robustness view with a live level, the model comparison, and the way back to the main view.

The app runs in this process with two small models on a tiny PIAD tree; the
tests click through the Studies and Export tabs and check the server's scene
handles (what the browser was sent). Screenshots: /tmp/explorer_shots/.
"""

from __future__ import annotations

import io
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from explorer.app import create_app
from explorer.colors import GREY, heat_colors
from explorer.studies import StudyState, choose_clouds, grid_layout, study_state

from test_explorer_browser import SHOTS, choose, drag, open_explorer, screen_position, wait_for
from test_explorer_state import build_small_checkpoint
from test_explorer_studies import build_study_tree

pytestmark = [pytest.mark.usefixtures("app_threads"), pytest.mark.browser, pytest.mark.timeout(90), pytest.mark.slow]


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    root = tmp_path_factory.mktemp("studies")
    tree = build_study_tree(root / "piad")
    checkpoints = [build_small_checkpoint(root / "small.pt", seed=0), build_small_checkpoint(root / "baseline.pt", seed=1)]
    explorer = create_app(tree, "Seen", checkpoints, host="127.0.0.1", port=0)
    SHOTS.mkdir(parents=True, exist_ok=True)
    try:
        yield explorer
    finally:
        explorer.stop()


def run_and_wait(page, session, studies: StudyState, button: str) -> None:
    """Click ``button`` and wait until its study is computed, drawn, and nothing is pending."""
    runs = studies.runs
    page.get_by_role("button", name=button).click()
    wait_for(lambda: studies.runs > runs and session.wait_idle(0.1), what=f"the study of {button!r}")


def textbox_with(page, value: str):
    """The visible text field showing ``value`` (a slider's number box)."""
    boxes = page.get_by_role("textbox")
    return next(boxes.nth(i) for i in range(boxes.count()) if boxes.nth(i).input_value() == value)


def download(page, button: str):
    with page.expect_download(timeout=30_000) as caught:
        page.get_by_role("button", name=button).click()
    found = caught.value
    return found.suggested_filename, Path(found.path()).read_bytes()


def test_many_clouds_grid_then_exports(app, page):
    session = open_explorer(app, page)
    studies, view = study_state(session), session.view
    page.get_by_role("tab", name="Studies").click()
    run_and_wait(page, session, studies, "Ground on these clouds")

    study = studies.study
    expected = choose_clouds(session.context.catalog, "same class", "Bag", 12)
    assert [c.name for c in study.cells] == [c.name for c in expected]
    # (how fast the batched forward passes are: benchmarks/unit_speeds.py)
    # What the browser was sent: one copy per cloud, each coloured by its own heatmap, at the grid's places.
    layout = grid_layout(len(expected), lead=True)
    assert len(studies.scene.cells) == len(expected)
    for nodes, cell, centre in zip(studies.scene.cells, study.cells, layout.positions):
        colours = np.asarray(nodes.cloud.colors)
        np.testing.assert_array_equal(colours, heat_colors(cell.values))
        assert (colours != GREY.astype(np.uint8)).any(axis=1).mean() > 0.5
        np.testing.assert_allclose(nodes.cloud.position, centre)
        assert nodes.title.text.startswith("Bag · ") and nodes.caption.text.startswith(cell.cell.affordance)
        assert "SIM" in nodes.caption.text
    assert studies.scene.lead is not None and not view.prediction.visible and not view.image.visible
    page.get_by_text(re.compile(rf"{len(expected)} clouds in [\d.]+ m?s")).first.wait_for(timeout=10_000)
    page.screenshot(path=str(SHOTS / "study_many_clouds.png"))

    # Fewer clouds: the slider's number decides.
    count = textbox_with(page, "12")
    count.fill("3")
    count.press("Enter")
    page.wait_for_timeout(300)
    run_and_wait(page, session, studies, "Ground on these clouds")
    assert len(studies.study.cells) == 3 and len(studies.scene.cells) == 3

    # Exports of what is shown: a PNG in the paper's style, the browser's view, PLY and NPZ.
    page.get_by_role("tab", name="Export").click()
    name, content = download(page, "Export figure")
    assert re.fullmatch(r"iag_one-image-many-clouds_\d{8}-\d{6}\.png", name)
    figure = np.asarray(Image.open(io.BytesIO(content)).convert("RGB"))
    np.testing.assert_array_equal(figure[0, 0], [255, 255, 255])
    assert ((figure[:, :, 0].astype(int) - figure[:, :, 1]) > 60).mean() > 0.01  # red on the clouds
    # The same figure as SVG, then as PDF at 300 dpi: the file type follows the Format dropdown.
    choose(page, "Format", "SVG")
    name, content = download(page, "Export figure")
    assert name.endswith(".svg") and ET.fromstring(content).tag == "{http://www.w3.org/2000/svg}svg"
    choose(page, "Format", "PDF")
    choose(page, "Resolution", "300 dpi")
    name, content = download(page, "Export figure")
    assert name.endswith(".pdf") and content.startswith(b"%PDF-") and content.rstrip().endswith(b"%%EOF")
    choose(page, "Format", "PNG")

    page.get_by_role("combobox", name="Figure", exact=True).click()
    page.get_by_role("option", name="browser view", exact=True).click()
    _, content = download(page, "Export figure")
    browser = Image.open(io.BytesIO(content))
    camera = session.client.camera
    assert browser.format == "PNG" and 200 < browser.width <= camera.image_width  # cut to the grid
    Image.open(io.BytesIO(content)).save(SHOTS / "study_export_browser.png")

    name, content = download(page, "Export .ply (coloured points)")
    assert name.endswith(".ply")
    points = trimesh.load(io.BytesIO(content), file_type="ply")
    assert len(points.vertices) == sum(c.points.shape[0] for c in studies.study.cells)
    name, content = download(page, "Export .npz (heatmaps)")
    archive = np.load(io.BytesIO(content), allow_pickle=False)
    assert list(archive["names"]) == [c.name for c in studies.study.cells]
    np.testing.assert_array_equal(archive["values_2"], studies.study.cells[2].values)


def test_robustness_live_level_models_and_back(app, page):
    session = open_explorer(app, page)
    studies, view, state = study_state(session), session.view, session.state
    page.get_by_role("tab", name="Studies").click()
    page.get_by_text("Robustness", exact=True).click()
    run_and_wait(page, session, studies, "Corrupt the cloud")
    assert [c.name for c in studies.study.cells] == ["clean", "partial 0.5", "ground truth partial 0.5"]
    assert len(studies.scene.cells) == 3
    page.get_by_text("AUC").first.wait_for(timeout=10_000)

    # The level moves the heatmap at once.
    runs = studies.runs
    level = textbox_with(page, "0.5")
    level.fill("0.2")
    level.press("Enter")
    wait_for(lambda: studies.runs > runs and studies.study.cells[1].name == "partial 0.2" and session.wait_idle(0.1),
             what="the study at level 0.2")
    broken = studies.study.cells[1]
    assert len(np.unique(broken.cell.point_index)) == round(0.8 * state.cloud.num_points)
    np.testing.assert_array_equal(np.asarray(studies.scene.cells[1].cloud.colors), heat_colors(broken.values))
    page.screenshot(path=str(SHOTS / "study_robustness.png"))

    # Two models side by side, labelled with their names.
    page.get_by_text("Compare models", exact=True).click()
    run_and_wait(page, session, studies, "Compare the 2 models")
    assert [n.title.text for n in studies.scene.cells] == ["small (IAG)", "baseline (IAG)", "ground truth: lift"]
    page.screenshot(path=str(SHOTS / "study_models.png"))

    # Back to the main view: the grid goes, the main nodes return.
    page.get_by_role("button", name="Back to the main view").click()
    wait_for(lambda: studies.study is None and session.wait_idle(0.1), what="the main view")
    assert studies.scene.cells == [] and view.prediction.visible and view.image.visible
    np.testing.assert_array_equal(np.asarray(view.prediction.colors), heat_colors(state.result.grounding.heatmap))


def test_boxes_drawn_on_a_studys_lead_image(app, page):
    """While a grid replaces the main view, a drag on its lead image draws the box, and the study follows."""
    session = open_explorer(app, page)
    studies, state = study_state(session), session.state
    page.get_by_role("tab", name="Studies").click()
    run_and_wait(page, session, studies, "Ground on these clouds")
    lead = studies.scene.lead
    assert lead is not None and not session.view.image.visible
    framed = np.asarray(session.client.camera.position)
    runs = studies.runs

    page.get_by_role("tab", name="Boxes").click()
    choose(page, "Draw", "object")
    wait_for(lambda: state.draw_mode == "object", what="draw mode")
    # The browser has taken the study's framing before we project onto the screen.
    wait_for(lambda: np.allclose(session.client.camera.position, framed, atol=1e-3), what="the framed camera")

    width, height = state.image.size
    centre, (w, h) = np.asarray(lead.position, dtype=np.float64), (lead.render_width, lead.render_height)

    def world(px: float, py: float) -> np.ndarray:
        return centre + np.array([(px / width - 0.5) * w, -(py / height - 0.5) * h, 0.0])

    start, end = (0.1 * width, 0.15 * height), (0.6 * width, 0.7 * height)
    drag(page, screen_position(page, session, world(*start)), screen_position(page, session, world(*end)))

    expected = (*start, *end)
    # The lead image is smaller on screen than the main view's: within 4% of the image.
    tolerance = 0.04 * max(width, height)
    wait_for(lambda: np.allclose(state.boxes["object"], expected, atol=tolerance), what=f"object box {expected}")
    wait_for(lambda: studies.runs > runs and session.wait_idle(0.1)
             and np.allclose(studies.study.lead_boxes.object, state.boxes["object"]), what="the study to follow the box")
    assert studies.scene.lead is not None and not session.view.image.visible  # still the grid
    page.screenshot(path=str(SHOTS / "study_box_drawn.png"))
