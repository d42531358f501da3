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
from explorer.scene import PREDICTION_CENTRE

from test_explorer_browser import SHOTS, choose, drag, open_explorer, screen_position, shown_colours, wait_for, wait_settled
from test_explorer_state import build_small_checkpoint, build_tiny_tree

pytestmark = [pytest.mark.usefixtures("app_threads"), pytest.mark.browser, pytest.mark.slow, pytest.mark.timeout(120)]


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

    # Turn with the mouse: drag the ring about the view axis (the xy plane's quarter arc) a little way round.
    page.get_by_text("Turn with the mouse", exact=True).click()
    wait_for(lambda: _rings(session).visible, what="the rotation rings")
    page.wait_for_timeout(500)
    radius = 0.65 * 1.25  # where the rings' arcs lie (a fraction of the gizmo's scale)
    start, end = (math.radians(40), math.radians(75))
    at = lambda angle: screen_position(page, session, PREDICTION_CENTRE + radius * np.array([math.cos(angle), math.sin(angle), 0.0]))  # noqa: E731
    before_turn = state.cloud.points.copy()
    drag(page, at(start), at(end), moves=15)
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


def _rings(session):
    return session.panel_data["turn_rings"]
