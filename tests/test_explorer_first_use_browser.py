"""A first-time user's explorer in headless Chromium: back to one's own input after opening a pair from Results,
the same file uploaded twice, an upload's affordance unknown then named, and the top-3 with the photo hidden.

The app runs in this process on the tiny PIAD tree of the four real samples with a small seeded model; the
tests drive the page and check the server's per-client state. Screenshots: /tmp/explorer_shots/.
"""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from iag.constants import AFFORDANCE_INDEX
from iag.data.io import BoxPair
from iag.evaluation.metrics import per_sample_metrics

from explorer.app import create_app
from explorer.panels.orientation import cloud_orientation
from explorer.panels.results import results_panel

from test_explorer_browser import SHOTS, camera_known, choose, open_explorer, wait_for, wait_settled
from test_explorer_state import SAMPLES, build_small_checkpoint, build_tiny_tree

pytestmark = [pytest.mark.usefixtures("app_threads"), pytest.mark.browser, pytest.mark.timeout(180)]


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    root = tmp_path_factory.mktemp("first_use")
    tree = build_tiny_tree(root / "piad")
    checkpoint = build_small_checkpoint(root / "small.pt")
    explorer = create_app(tree, "Seen", [checkpoint], host="127.0.0.1", port=0, cache_dir=root / "cache")
    SHOTS.mkdir(parents=True, exist_ok=True)
    try:
        yield explorer
    finally:
        explorer.stop()


def photo(size=(120, 90), seed: int = 5) -> bytes:
    rng = np.random.default_rng(seed)
    buffer = io.BytesIO()
    Image.fromarray(rng.integers(0, 255, size=(size[1], size[0], 3), dtype=np.uint8)).save(buffer, format="PNG")
    return buffer.getvalue()


def upload_input(page, session, label: str):
    """The file input of the upload button labelled ``label`` in this tab's GUI."""
    handles = session.client.gui._gui_input_handle_from_uuid.values()  # noqa: SLF001 (the tab's own controls)
    (handle,) = [h for h in handles if getattr(h, "label", None) == label]
    return page.locator(f"#file_upload_{handle._impl.uuid}")  # noqa: SLF001 (viser names the input by the button)


def upload_photo_and_cloud(page, session):
    state = session.state
    upload_input(page, session, "Upload image").set_input_files(
        files=[{"name": "my photo.png", "mimeType": "image/png", "buffer": photo()}])
    wait_settled(session, lambda: state.image.source == "upload", "the uploaded photo grounded")
    points = (SAMPLES / "Point_Test_Chair_1.txt").read_bytes()
    upload_input(page, session, "Upload point cloud").set_input_files(
        files=[{"name": "chair.txt", "mimeType": "text/plain", "buffer": points}])
    wait_settled(session, lambda: state.cloud.source == "upload", "the uploaded cloud grounded")


def test_back_to_my_input_after_opening_the_worst_pair(app, page):
    session = open_explorer(app, page)
    state = session.state
    upload_photo_and_cloud(page, session)
    choose(page, "Up axis", "z")
    wait_settled(session, lambda: cloud_orientation(session).orientation.up == "z", "the cloud turned z-up")
    state.set_box("object", (20, 15, 100, 80))  # as a drag on the image would
    session.changed("boxes")
    wait_settled(session, lambda: state.boxes["object"] == (20.0, 15.0, 100.0, 80.0), "the drawn box")
    page.get_by_role("tab", name="Heatmap").click()
    choose(page, "Photo's affordance", "sit")
    wait_for(lambda: state.photo_affordance == "sit" and session.wait_idle(0.1), what="the affordance named")
    mine = (state.image, dict(state.boxes), state.cloud.key, cloud_orientation(session).orientation)
    camera = session.client.camera
    wait_for(lambda: camera_known(session), what="the browser's camera")
    camera.position = (1.5, 0.8, 4.5)  # the user's own view, as after an orbit
    wait_for(lambda: np.allclose(camera.position, (1.5, 0.8, 4.5), atol=1e-3), what="the view moved")

    page.get_by_role("tab", name="Results").click()
    page.get_by_role("button", name="Evaluate", exact=True).click()
    panel = results_panel(session)
    wait_for(lambda: panel.shown is not None and not panel.running, timeout=120, what="the evaluation")
    page.get_by_role("button", name="Open worst pair").click()
    wait_settled(session, lambda: state.image.source == "dataset", "the worst pair opened")
    assert state.cloud.source == "dataset" and state.photo_affordance_named
    camera.position = (-2.0, 1.0, 3.0)  # looking around the opened pair
    wait_for(lambda: np.allclose(camera.position, (-2.0, 1.0, 3.0), atol=1e-3), what="the view moved again")
    page.get_by_role("button", name="Back to my input").click()
    wait_settled(session, lambda: state.image is mine[0], "my input back")
    assert (state.image, state.boxes, state.cloud.key, cloud_orientation(session).orientation) == mine
    assert state.photo_affordance == "sit" and state.metrics() is not None
    wait_for(lambda: np.allclose(camera.position, (1.5, 0.8, 4.5), atol=1e-3), what="the user's view back")
    assert not panel.input_button.visible
    page.screenshot(path=str(SHOTS / "back_to_my_input.png"))


def test_the_same_file_uploaded_twice_loads_twice(app, page):
    session = open_explorer(app, page)
    state = session.state
    file = {"name": "same.png", "mimeType": "image/png", "buffer": photo(seed=9)}
    loads = []
    for attempt in range(2):
        with page.expect_file_chooser() as chooser:
            page.get_by_role("button", name="Upload image").click()
        chooser.value.set_files(files=[file])
        wait_settled(session, lambda: state.image.name == "same.png" and all(state.image is not seen for seen in loads), f"load {attempt + 1}")
        loads.append(state.image)
        assert state.boxes["object"] == (0.0, 0.0, 120.0, 90.0)  # each load starts on the whole photo again
        page.get_by_text("Image loaded").first.wait_for(timeout=10_000)
        state.set_box("object", (5, 5, 50, 50))  # the user draws, then uploads the same file again
        session.changed("boxes")
        wait_settled(session, lambda: state.boxes["object"] == (5.0, 5.0, 50.0, 50.0), "the box drawn")
    assert loads[0] is not loads[1]
    # Notifications replace each other: one on show, not a pile.
    assert page.get_by_text("Image loaded").count() == 1


def test_an_uploads_affordance_is_unknown_then_named(app, page):
    session = open_explorer(app, page)
    state = session.state
    upload_photo_and_cloud(page, session)
    page.get_by_role("tab", name="Heatmap").click()
    page.get_by_text("No ground truth compared").first.wait_for(timeout=10_000)
    assert state.metrics() is None and state.ground_truth() is None
    page.screenshot(path=str(SHOTS / "affordance_unknown.png"))
    choose(page, "Photo's affordance", "sit")
    page.get_by_text("Against").first.wait_for(timeout=10_000)
    truth = state.cloud.labels[:, AFFORDANCE_INDEX["sit"]]
    expected = per_sample_metrics(state.result.grounding.heatmap, truth)
    assert state.metrics() == pytest.approx({name: float(v[0]) for name, v in expected.items()}, nan_ok=True)
    assert page.get_by_text(f"{expected['SIM'][0]:.3f}").first.is_visible()
    np.testing.assert_array_equal(session.view.compare.colors.shape, (state.prepared.normalised.shape[0], 3))
    page.screenshot(path=str(SHOTS / "affordance_named.png"))


def test_the_top3_with_the_photo_and_with_it_hidden(app, page):
    session = open_explorer(app, page)
    state = session.state
    page.get_by_role("tab", name="Heatmap").click()
    line = page.get_by_text("photo hidden (grey, same boxes)").first
    line.wait_for(timeout=20_000)
    wait_for(lambda: state.without_photo_is_current and session.wait_idle(0.1), what="the photo-hidden grounding")
    grounder = session.context.grounder(state.model)
    grey = Image.new("RGB", state.image.size, (128, 128, 128))
    boxes = BoxPair(object=state.boxes["object"], subject=state.boxes["subject"])
    by_hand = grounder.ground(grounder.prepare_image(grey, boxes), state.prepared)
    hidden = ", ".join(f"{name} {100 * p:.0f}%" for name, p in by_hand.top)
    with_photo = ", ".join(f"{name} {100 * p:.0f}%" for name, p in state.result.grounding.top)
    text = line.inner_text()
    assert f"With the photo: {with_photo}" in text and f"photo hidden (grey, same boxes): {hidden}" in text
    page.screenshot(path=str(SHOTS / "photo_hidden_line.png"))
