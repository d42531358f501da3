"""Orientation of the current cloud: its up axis, a turn with the mouse, and a reset.

Meshes from robotics and CAD tools usually stand z-up, PIAD's clouds y-up; a
lying object grounds badly. ``Up axis`` says which axis of the cloud as read
is up (z-up is turned y-up by ``(x, y, z) -> (x, z, -y)``, as ``iag-infer
--up z`` does). With ``Turn with the mouse`` on, rotation rings stand on the
prediction: drag one and the cloud turns with it; on release the cloud is
turned for good and grounded again (the robustness question, asked by hand).
``Reset orientation`` brings back the cloud as read. A turn that would give
non-finite points is refused with a notification and the cloud stays as it
was. The logic is :class:`explorer.orientation.CloudOrientation`.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass

import viser

from iag.errors import IagError
from iag.data.orientation import UP_AXES

from explorer.orientation import CloudOrientation, describe
from explorer.panels import user_event
from explorer.scene import PREDICTION_CENTRE
from explorer.session import ClientSession
from explorer.studies.controller import study_state

__all__ = ["build_orientation_panel", "cloud_orientation", "turn_rings", "TurnRings", "TURN_HANDLE"]

log = logging.getLogger(__name__)

TURN_HANDLE = "/turn"  # the scene name of the rotation rings
_IDENTITY = (1.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class TurnRings:
    """The tab's rotation rings (a viser transform control), shared by type through the session."""

    handle: viser.TransformControlsHandle


def cloud_orientation(session: ClientSession) -> CloudOrientation:
    """The tab's :class:`CloudOrientation`, made on first use."""
    return session.shared(CloudOrientation, lambda: CloudOrientation(session.state))[0]


def turn_rings(session: ClientSession) -> viser.TransformControlsHandle | None:
    """The tab's rotation rings, or None before the Orientation panel is built."""
    found = session.panel_data.get(TurnRings)
    return found.handle if isinstance(found, TurnRings) else None


def build_orientation_panel(gui: viser.GuiApi, session: ClientSession) -> None:
    state, view = session.state, session.view
    orientation = cloud_orientation(session)

    with gui.add_folder("Orientation"):
        up = gui.add_dropdown(
            "Up axis", UP_AXES, initial_value="y",
            hint="the cloud file's up axis: y (PIAD) or z (pybullet, MuJoCo, ROS, Blender); z-up turns y-up by (x, y, z) -> (x, z, -y)",
        )
        handle_shown = gui.add_checkbox(
            "Turn with the mouse", False, hint="rotation rings on the prediction; the cloud is grounded again when you let go"
        )
        reset = gui.add_button("Reset orientation", icon=viser.Icon.ROTATE_CLOCKWISE, hint="the cloud as read from its file")
        shown = gui.add_markdown("")

    rings = session.client.scene.add_transform_controls(
        TURN_HANDLE, scale=1.25, disable_axes=True, disable_sliders=True, depth_test=False,
        position=tuple(PREDICTION_CENTRE), visible=False,
    )
    session.shared(TurnRings, lambda: TurnRings(rings))

    def change(action, failure: str) -> None:
        """Run an orientation change; on success re-ground, on failure say why (nothing changed)."""
        try:
            changed = action()
        except IagError as exc:
            session.notify(failure, str(exc), error=True)
            changed = False
        except Exception as exc:  # a bug must not end the tab's session
            log.exception("orientation change failed")
            session.notify(failure, f"{type(exc).__name__}: {exc}", error=True)
            changed = False
        if changed:
            session.changed("cloud")
        else:
            session.changed("orientation")  # puts the controls and the rings back as they are

    @up.on_update
    def _(event) -> None:
        if user_event(event):
            change(lambda: orientation.set_up(up.value), "Up axis not changed")

    @handle_shown.on_update
    def _(event) -> None:
        session.changed("orientation")

    @reset.on_click
    def _(event) -> None:
        change(orientation.reset, "Orientation not reset")

    # viser runs these callbacks in a thread pool, possibly out of order: a pose
    # update that runs after its drag ended must not turn the nodes again.
    dragging = threading.Event()

    @rings.on_update
    def _(event) -> None:
        if event.phase == "start":
            dragging.set()
        elif event.phase == "update" and dragging.is_set():
            # The cloud follows the rings while they turn; its points are turned on release.
            for node in (view.prediction, view.centres):
                node.wxyz = event.target.wxyz
        elif event.phase == "end":
            dragging.clear()
            wxyz = tuple(float(v) for v in event.target.wxyz)
            change(lambda: orientation.turn_quaternion(wxyz), "Turn refused")

    @session.on_redraw
    def _(changes: frozenset[str]) -> None:
        visible = bool(handle_shown.value) and state.prepared is not None and study_state(session).study is None
        if rings.visible != visible:
            rings.visible = visible
        if not changes & {"cloud", "orientation"}:
            return
        # The points now carry the turn: the rings and the nodes that followed them start again from rest.
        rings.wxyz = _IDENTITY
        for node in (view.prediction, view.centres):
            node.wxyz = _IDENTITY
        now = orientation.orientation
        if up.value != now.up:
            up.value = now.up
        shown.content = describe(now) if state.cloud is not None else "No cloud yet."
