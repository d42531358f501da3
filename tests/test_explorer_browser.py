"""The explorer in headless Chromium: connect, choose a sample, draw a box, see colours, upload.

The app runs in this process on a free loopback port; the tests drive the
page with Playwright and check the server's per-client state and scene
handles (what the browser was sent). Screenshots: /tmp/explorer_shots/.
"""

from __future__ import annotations

import io
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import viser.transforms as vtf
from PIL import Image

from explorer.app import ExplorerApp, create_app
from explorer.colors import heat_colors, mask_colors
from explorer.figures import object_regions
from explorer.scene import PREDICTION_CENTRE
from explorer.session import ClientSession
from explorer.uploads import MAX_UPLOAD_BYTES

from test_explorer_state import SAMPLES, build_small_checkpoint, build_tiny_tree

pytestmark = [pytest.mark.usefixtures("app_threads"), pytest.mark.browser, pytest.mark.timeout(90)]
SHOTS = Path("/tmp/explorer_shots")


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    root = tmp_path_factory.mktemp("explorer")
    tree = build_tiny_tree(root / "piad")
    checkpoint = build_small_checkpoint(root / "small.pt")
    explorer = create_app(tree, "Seen", [checkpoint], host="127.0.0.1", port=0)
    SHOTS.mkdir(parents=True, exist_ok=True)
    try:
        yield explorer
    finally:
        explorer.stop()


def wait_for(condition: Callable[[], object], timeout: float = 20.0, what: str | Callable[[], str] = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what() if callable(what) else what}")


def wait_settled(session: ClientSession, condition: Callable[[], object], what: str) -> None:
    """Wait until ``condition()`` holds, the grounding is of the current inputs and no update is pending."""
    wait_for(lambda: condition() and session.state.is_current and session.wait_idle(0.1), what=what)


def camera_known(session: ClientSession) -> bool:
    """True once the browser has reported its camera (viser asserts before that)."""
    try:
        return session.client.camera.update_timestamp > 0
    except AssertionError:
        return False


def open_explorer(app: ExplorerApp, page) -> ClientSession:
    """Load the page; the new client's session once it has grounded its first sample."""
    before = set(app.sessions)
    page.goto(f"http://127.0.0.1:{app.port}/")
    new = wait_for(lambda: sorted(set(app.sessions) - before), what="the page to connect")  # client ids start at 0
    session = app.session(new[0])
    wait_settled(session, lambda: True, "the first grounding")
    return session


def choose(page, label: str, option: str) -> None:
    """Pick ``option`` in the dropdown labelled ``label``."""
    page.get_by_role("combobox", name=label, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()


def shown_colours(session: ClientSession) -> np.ndarray:
    return np.asarray(session.view.prediction.colors).copy()


def scene_canvas(page) -> dict:
    """The bounding box of the 3D view's canvas (the largest canvas on the page)."""
    boxes = [c.bounding_box() for c in page.locator("canvas").all()]
    return max((b for b in boxes if b), key=lambda b: b["width"] * b["height"])


def screen_position(page, session: ClientSession, world: np.ndarray) -> tuple[float, float]:
    """Page coordinates of a world point, from the camera the browser reported (OpenCV convention).

    Waits until the reported camera has the canvas's current size: the sidebar
    docks after the first frames, and the browser reports the new size shortly after.
    """
    camera = session.client.camera
    wait_for(
        lambda: camera_known(session) and abs(camera.image_width - scene_canvas(page)["width"]) < 2,
        what="the camera to report the canvas size",
    )
    box = scene_canvas(page)
    rotation = vtf.SO3(np.asarray(camera.wxyz)).as_matrix()
    local = rotation.T @ (np.asarray(world, dtype=np.float64) - np.asarray(camera.position))
    width, height = camera.image_width, camera.image_height
    focal = (height / 2.0) / np.tan(camera.fov / 2.0)
    u = focal * local[0] / local[2] + width / 2.0
    v = focal * local[1] / local[2] + height / 2.0
    return box["x"] + u * box["width"] / width, box["y"] + v * box["height"] / height


def drag(page, start: tuple[float, float], end: tuple[float, float], moves: int = 11) -> None:
    """A left-drag from ``start`` to ``end`` (page coordinates) in ``moves`` pointer moves."""
    (x0, y0), (x1, y1) = start, end
    page.mouse.move(x0, y0)
    page.mouse.down()
    for t in np.linspace(0.0, 1.0, moves + 1)[1:]:
        page.mouse.move(x0 + t * (x1 - x0), y0 + t * (y1 - y0))
        page.wait_for_timeout(40)
    page.mouse.up()


def test_page_connects_and_each_tab_keeps_its_sample(app, page, browser):
    session = open_explorer(app, page)
    state = session.state
    assert state.image.name == "Img_Test_Bag_lift_1" and state.cloud.name == "Point_Test_Bag_1"
    # What the browser was sent: the paper's grey-red of this grounding's heatmap.
    np.testing.assert_array_equal(shown_colours(session), heat_colors(state.result.grounding.heatmap))

    choose(page, "Image", "Img_Test_Chair_sit_1")
    wait_settled(session, lambda: state.image.name == "Img_Test_Chair_sit_1", "the chosen sample")
    assert state.cloud.name == "Point_Test_Chair_1"  # its test pair came with it
    assert state.boxes["object"] == pytest.approx(state.image.boxes.object)
    np.testing.assert_array_equal(shown_colours(session), heat_colors(state.result.grounding.heatmap))
    page.screenshot(path=str(SHOTS / "chosen_sample.png"))

    # A second tab starts on its own sample and does not see the first one's choice.
    other_context = browser.new_context(viewport={"width": 1200, "height": 800})
    try:
        other = open_explorer(app, other_context.new_page())
        assert other is not session and other.state.image.name == "Img_Test_Bag_lift_1"
        assert state.image.name == "Img_Test_Chair_sit_1"
    finally:
        other_context.close()


def test_box_drawn_with_the_mouse(app, page):
    session = open_explorer(app, page)
    state, view = session.state, session.view
    before = shown_colours(session)
    page.get_by_role("tab", name="Boxes").click()
    choose(page, "Draw", "object")
    wait_for(lambda: state.draw_mode == "object", what="draw mode")
    wait_for(lambda: camera_known(session), what="the camera state")

    width, height = state.image.size
    start, end = (0.15 * width, 0.2 * height), (0.7 * width, 0.55 * height)
    drag(page, screen_position(page, session, view.pixel_to_world(*start)),
         screen_position(page, session, view.pixel_to_world(*end)))

    expected = (*start, *end)
    # Within 2% of the image: a screen pixel here is about 0.4% of its height.
    tolerance = 0.02 * max(width, height)
    wait_for(
        lambda: np.allclose(state.boxes["object"], expected, atol=tolerance) and state.is_current and session.wait_idle(0.1),
        what=f"object box {expected} (have {state.boxes['object']})",
    )
    after = shown_colours(session)
    assert not np.array_equal(after, before)  # the heatmap moved with the box
    np.testing.assert_array_equal(after, heat_colors(state.result.grounding.heatmap))
    page.screenshot(path=str(SHOTS / "box_drawn.png"))


def _png(size=(96, 64)) -> bytes:
    buffer = io.BytesIO()
    gradient = np.linspace(0, 255, size[0], dtype=np.uint8)[None, :, None].repeat(size[1], 0).repeat(3, 2)
    Image.fromarray(gradient).save(buffer, format="PNG")
    return buffer.getvalue()


def test_image_upload_and_a_bad_upload(app, page):
    session = open_explorer(app, page)
    state = session.state
    image_input = page.locator("input[type=file]").first
    image_input.set_input_files(files=[{"name": "my photo.png", "mimeType": "image/png", "buffer": _png()}])
    wait_settled(session, lambda: state.image.source == "upload", "the uploaded image grounded")
    assert state.image.name == "my photo.png" and state.image.size == (96, 64)
    assert state.boxes["object"] == (0.0, 0.0, 96.0, 64.0)
    page.get_by_text("Image loaded").first.wait_for(timeout=10_000)

    updates = session.updates
    text = b"plain text, not an image\n" * 40
    image_input.set_input_files(files=[{"name": "notes.jpg", "mimeType": "image/jpeg", "buffer": text}])
    page.get_by_text("Image not loaded").first.wait_for(timeout=10_000)
    assert page.get_by_text("notes.jpg").first.is_visible()
    page.screenshot(path=str(SHOTS / "bad_upload.png"))
    assert state.image.name == "my photo.png" and session.updates == updates

    # Over 20 MB: refused as it starts, before the server buffers it; the app carries on.
    huge = _png() + b"\0" * MAX_UPLOAD_BYTES
    image_input.set_input_files(files=[{"name": "huge.png", "mimeType": "image/png", "buffer": huge}])
    page.get_by_text("Upload refused").first.wait_for(timeout=20_000)
    assert page.get_by_text(f"huge.png: {len(huge):,} bytes, more than the 20 MB accepted").first.is_visible()
    assert app.upload_guard.in_flight() == 0 and state.image.name == "my photo.png"

    # Still working: a dataset image grounds as before.
    choose(page, "Image", "Img_Test_Chair_sit_1")
    wait_settled(session, lambda: state.image.name == "Img_Test_Chair_sit_1", "grounding after the bad upload")
    np.testing.assert_array_equal(shown_colours(session), heat_colors(state.result.grounding.heatmap))

    # A PIAD point file uploaded as a cloud keeps its labels: the comparison has a ground truth.
    cloud_input = page.locator("input[type=file]").nth(1)
    points = (SAMPLES / "Point_Test_Bag_1.txt").read_bytes()
    cloud_input.set_input_files(files=[{"name": "bag.txt", "mimeType": "text/plain", "buffer": points}])
    wait_settled(session, lambda: state.cloud.source == "upload", "the uploaded cloud grounded")
    assert state.cloud.name == "bag.txt" and state.metrics() is not None
    np.testing.assert_array_equal(shown_colours(session), heat_colors(state.result.grounding.heatmap))


def test_object_class_ranks_the_affordances_of_the_class_named(app, page):
    """The top line ranks the cloud file's class; naming another in the Heatmap tab re-ranks without re-grounding."""
    session = open_explorer(app, page)
    state = session.state
    page.get_by_text("as a Bag:").first.wait_for(timeout=10_000)
    grounded = state.result
    page.get_by_role("tab", name="Heatmap").click()
    choose(page, "Object class", "Chair")
    wait_for(lambda: state.object_class == "Chair" and session.wait_idle(0.1), what="the class named")
    best = grounded.grounding.top_for("Chair")[0][0]
    page.get_by_text(f"as a Chair: {best}").first.wait_for(timeout=10_000)
    assert state.result is grounded  # ranking again is not grounding again


def test_phi_selection_and_the_binary_mask(app, page):
    session = open_explorer(app, page)
    state, view = session.state, session.view

    # A click on a cell of the object box (drawing off) picks that column of phi.
    wait_for(lambda: camera_known(session), what="the camera state")
    regions = object_regions(state.boxes["object"], state.image.size)
    x1, y1, x2, y2 = regions[9]  # row 2, column 1 of the 4x4 grid
    target = screen_position(page, session, view.pixel_to_world((x1 + x2) / 2, (y1 + y2) / 2))
    page.mouse.move(*target)
    page.wait_for_timeout(300)  # the scene picks what lies under the pointer from its last move
    page.mouse.down()
    page.mouse.up()
    wait_for(lambda: state.selected_column == 9 and session.wait_idle(0.1), what=lambda: f"column 9 picked by a click at {target} (have {state.selected_column})")

    # A row chosen on the phi tab marks its sa3 centre in the cloud.
    page.get_by_role("tab", name="phi").click()
    row = page.locator("input[value='-1']:not([type=hidden])").first.element_handle()  # the row slider's number
    row.fill("17")
    row.press("Enter")
    wait_for(lambda: state.selected_row == 17 and session.wait_idle(0.1), what="row 17")
    centre = state.sa3_centres()[17] + PREDICTION_CENTRE
    assert view.centre.visible
    np.testing.assert_allclose(view.centre.position, centre, atol=1e-5)
    page.screenshot(path=str(SHOTS / "phi_selection.png"))

    # The binary mask colours the points at or above the threshold only.
    page.get_by_role("tab", name="Heatmap").click()
    page.get_by_role("checkbox").first.check()
    wait_for(lambda: state.show_mask and session.wait_idle(0.1), what="the mask")
    np.testing.assert_array_equal(shown_colours(session), mask_colors(state.result.grounding.heatmap, state.threshold))
