"""What can change in a tab: the topics of :meth:`explorer.session.ClientSession.changed`.

A :class:`Change` is a ``str`` enum, so a redraw that tests
``"image" in changes`` still works, but a topic is checked where it is
published: ``session.changed("imgae")`` raises at once instead of redrawing
nothing.
"""

from __future__ import annotations

from collections.abc import Iterable
from enum import Enum

__all__ = ["Change", "INPUT_CHANGES", "check_changes"]


class Change(str, Enum):
    """One topic of an update pass."""

    IMAGE = "image"  # the interaction image
    BOXES = "boxes"  # the subject or object box
    CLOUD = "cloud"  # the point cloud
    MODEL = "model"  # the model that grounds
    GROUNDING = "grounding"  # a new grounding (added by the pass after an input changed)
    DISPLAY = "display"  # colours, threshold, point size: never the grounding
    COMPARE = "compare"  # the comparison view and its ground-truth column
    SELECTION = "selection"  # a row or column of phi
    STUDY = "study"  # the study on show
    LAYOUT = "layout"  # the study grid's columns
    ORIENTATION = "orientation"  # the orientation controls (up axis, rotation rings), not the cloud
    OBJECT_CLASS = "object_class"  # the class whose affordances the top line ranks: never the grounding
    PHOTO_AFFORDANCE = "photo_affordance"  # the affordance named for an upload: the ground truth, never the grounding
    WITHOUT_PHOTO = "without_photo"  # the grounding with the photo hidden (asked for once the inputs pause)

    def __str__(self) -> str:
        return self.value


# Changes that need a new grounding; anything else only redraws.
INPUT_CHANGES = frozenset({Change.IMAGE, Change.BOXES, Change.CLOUD, Change.MODEL})


def check_changes(changes: Iterable[str]) -> frozenset[Change]:
    """``changes`` as :class:`Change` members.

    Raises:
        ValueError: a topic that is not a :class:`Change`, named with the known ones.
    """
    checked = set()
    for change in changes:
        try:
            checked.add(Change(change))
        except ValueError:
            known = ", ".join(c.value for c in Change)
            raise ValueError(f"change topic {change!r}: expected one of {known}") from None
    return frozenset(checked)
