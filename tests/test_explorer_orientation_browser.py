"""The explorer's orientation controls in headless Chromium: the up axis, a turn with the mouse, the reset.

Screenshots: /tmp/explorer_shots/.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from explorer.app import create_app
from explorer.colors import heat_colors
from explorer.orientation import ORIENTED, source_key
from explorer.panels.orientation import turn_rings
from explorer.scene import PREDICTION_CENTRE

from test_explorer_browser import SHOTS, choose, drag, open_explorer, screen_position, shown_colours, wait_for, wait_settled
from test_explorer_state import build_small_checkpoint, build_tiny_tree

pytestmark = [pytest.mark.usefixtures("app_threads"), pytest.mark.browser, pytest.mark.timeout(120), pytest.mark.slow]


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    root = tmp_path_factory.mktemp("explorer")
    explorer = create_app(build_tiny_tree(root / "piad"), "Seen", [build_small_checkpoint(root / "small.pt")],
                          host="127.0.0.1", port=0)
    SHOTS.mkdir(parents=True, exist_ok=True)
    try:
        yield explorer
    finally:
        explorer.stop()


def normalised(points: np.ndarray) -> np.ndarray:
    centred = points.astype(np.float64) - points.mean(axis=0, dtype=np.float64)
    return centred / np.sqrt((centred**2).sum(axis=1)).max()


def test_up_axis_and_a_mouse_turn_re_ground(app, page):
    session = open_explorer(app, page)
    state, view = session.state, session.view
    source = state.cloud  # the bag, 2048 points: the network sees them all, in order
    colours_y = shown_colours(session)

    choose(page, "Up axis", "z")
    wait_settled(session, lambda: state.cloud.key[0] == ORIENTED, "the cloud turned y-up")
    assert source_key(state.cloud) == source.key
    turned = np.stack([source.points[:, 0], source.points[:, 2], -source.points[:, 1]], axis=1)
    np.testing.assert_array_equal(state.cloud.points, turned)
    # The browser was sent the turned cloud and the new heatmap's colours.
    np.testing.assert_allclose(np.asarray(view.prediction.points), normalised(turned), atol=2e-3)  # sent as float16
    colours_z = shown_colours(session)
    assert not np.array_equal(colours_z, colours_y)
    np.testing.assert_array_equal(colours_z, heat_colors(state.result.grounding.heatmap))
    page.get_by_text("up axis z", exact=False).first.wait_for(timeout=10_000)
    page.screenshot(path=str(SHOTS / "up_axis_z.png"))

    # Turn with the mouse: drag the ring about the view axis a little way round.
    before_turn = state.cloud.points.copy()
    turn_about_view_axis(page, session)
    wait_settled(session, lambda: state.cloud.key[0] == ORIENTED and not np.array_equal(state.cloud.points, before_turn),
                 "the cloud turned by the drag")
    # A turn about the view axis (z): z coordinates stay, x and y turn by the dragged angle.
    np.testing.assert_allclose(state.cloud.points[:, 2], before_turn[:, 2], atol=1e-5)
    fit = np.linalg.lstsq(before_turn[:, :2], state.cloud.points[:, :2], rcond=None)[0]  # new_xy = old_xy @ R^T
    angle = math.atan2(fit[0, 1], fit[0, 0])
    assert 0.2 < abs(angle) < 1.2, angle
    np.testing.assert_array_equal(shown_colours(session), heat_colors(state.result.grounding.heatmap))
    assert np.asarray(_rings(session).wxyz) == pytest.approx([1.0, 0.0, 0.0, 0.0])  # the rings start again from rest
    page.screenshot(path=str(SHOTS / "turned_with_the_mouse.png"))

    page.get_by_role("button", name="Reset orientation").click()
    wait_settled(session, lambda: state.cloud is source, "the cloud as read")
    np.testing.assert_array_equal(shown_colours(session), colours_y)


def turn_about_view_axis(page, session, degrees=(40.0, 75.0)) -> None:
    """Show the rotation rings and drag the one about z (its quarter arc in the xy plane) between two angles."""
    page.get_by_text("Turn with the mouse", exact=True).click()
    wait_for(lambda: _rings(session).visible, what="the rotation rings")
    page.wait_for_timeout(500)
    radius = 0.65 * 1.25  # where the rings' arcs lie: a fraction of the gizmo's scale (1.25)

    def at(angle: float):
        on_arc = PREDICTION_CENTRE + radius * np.array([math.cos(math.radians(angle)), math.sin(math.radians(angle)), 0.0])
        return screen_position(page, session, on_arc)

    drag(page, at(degrees[0]), at(degrees[1]), moves=15)


def test_a_turn_to_non_finite_points_is_refused_with_a_notification(app, page):
    session = open_explorer(app, page)
    state = session.state
    # Finite as read, but turned off the diagonal |x| or |y| passes float32's largest value.
    far = "\n".join(["3e38 3e38 0", "1 0 0", "0 1 0", "0 0 1", "0.5 0.5 0.5"]) + "\n"
    page.locator("input[type=file]").nth(1).set_input_files(
        files=[{"name": "far away.xyz", "mimeType": "text/plain", "buffer": far.encode()}])
    wait_settled(session, lambda: state.cloud.name == "far away.xyz", "the uploaded cloud grounded")
    cloud, result = state.cloud, state.result
    turn_about_view_axis(page, session)
    page.get_by_text("Turn refused").first.wait_for(timeout=20_000)
    assert page.get_by_text("not a finite float32 point; the rotation is refused", exact=False).first.is_visible()
    session.wait_idle(10.0)
    # Nothing lost: the cloud and its grounding are those of before, the rings back at rest.
    assert state.cloud is cloud and state.result is result and state.is_current
    assert np.asarray(_rings(session).wxyz) == pytest.approx([1.0, 0.0, 0.0, 0.0])
    assert np.asarray(session.view.prediction.wxyz) == pytest.approx([1.0, 0.0, 0.0, 0.0])
    page.screenshot(path=str(SHOTS / "turn_refused.png"))


def _rings(session):
    return turn_rings(session)
