"""What the explorer knows, without any GUI: shared resources and per-client state.

Split by what each part is:
:mod:`explorer.inputs` (an image and a cloud as read), :mod:`explorer.uploads`
(checking and reading uploaded files), :mod:`explorer.cache` (the LRU cache),
:mod:`explorer.context` (:class:`ExplorerContext`); this module keeps one
client's :class:`ExplorerState`.

- :class:`ExplorerContext` is shared by every client: the models (each a
  :class:`iag.inference.Grounder`), the dataset index, and small caches of
  files read and clouds encoded. It is made once by the app.
- :class:`ExplorerState` is one client's: the image and its two boxes, the
  cloud, the display settings, and the last grounding. Its methods are the
  explorer's logic (box clamping, grounding on a change, ground truth and
  metrics), so they are tested without a browser.

A cloud is encoded once per model (``Grounder.prepare_cloud``, cached) and
every image or box change re-grounds on that encoding; the image's network
tensor is made once per image.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Hashable
from dataclasses import dataclass

import numpy as np

from iag.affordances import object_mask
from iag.constants import AFFORDANCE_INDEX, AFFORDANCES, OBJECT_AFFORDANCES
from iag.errors import IagError, InputError
from iag.inference import Grounder, Grounding, PreparedCloud, PreparedImage
from iag.data.io import BoxPair
from iag.evaluation.metrics import per_sample_metrics

from explorer.colors import COLORMAPS
from explorer.context import ExplorerContext
from explorer.inputs import CloudData, ImageData, source_key

__all__ = [
    "Box",
    "GroundingResult",
    "ExplorerState",
    "clamp_box",
    "BOX_NAMES",
    "DRAW_MODES",
    "COMPARE_VIEWS",
    "IMAGE_AFFORDANCE",
    "UNKNOWN_AFFORDANCE",
    "whole_image_box",
]


Box = tuple[float, float, float, float]  # x1, y1, x2, y2 in the image's pixels

BOX_NAMES: tuple[str, ...] = ("subject", "object")
DRAW_MODES: tuple[str, ...] = ("off", "subject", "object")
COMPARE_VIEWS: tuple[str, ...] = ("ground truth", "error |pred - gt|", "hidden")
IMAGE_AFFORDANCE = "image's affordance"  # the GT column that follows the image
UNKNOWN_AFFORDANCE = "unknown"  # a photo whose affordance neither its file name nor the user gives
MIN_BOX_PX = 2.0  # smallest box side; keeps a dragged click from making a degenerate box


@dataclass(frozen=True)
class GroundingResult:
    """One grounding and how long it took (server time, the forward pass and the spread to all points)."""

    grounding: Grounding
    seconds: float
    model: str
    version: int  # ExplorerState.version of the inputs it was computed from
    cloud_key: Hashable  # CloudData.key of the cloud it was computed on


def clamp_box(box: Box, image_size: tuple[int, int], min_size: float = MIN_BOX_PX) -> Box:
    """``box`` with its corners ordered, inside the image, and at least ``min_size`` on each side.

    Raises:
        InputError: a coordinate that is not a finite number.
    """
    try:
        x1, y1, x2, y2 = (float(v) for v in box)
    except (TypeError, ValueError):
        raise InputError(f"box: expected 4 numbers x1, y1, x2, y2, got {box!r}") from None
    if not all(math.isfinite(v) for v in (x1, y1, x2, y2)):
        raise InputError(f"box: ({x1:g}, {y1:g}, {x2:g}, {y2:g}) has a NaN or infinite coordinate")
    width, height = image_size

    def axis(a: float, b: float, limit: float) -> tuple[float, float]:
        lo, hi = min(a, b), max(a, b)
        lo, hi = min(max(lo, 0.0), limit), min(max(hi, 0.0), limit)
        side = min(min_size, limit)
        if hi - lo < side:
            # Grow around the middle, then slide back inside the image.
            middle = (lo + hi) / 2.0
            lo, hi = middle - side / 2.0, middle + side / 2.0
            if lo < 0.0:
                lo, hi = 0.0, side
            if hi > limit:
                lo, hi = limit - side, limit
        return lo, hi

    x1, x2 = axis(x1, x2, float(width))
    y1, y2 = axis(y1, y2, float(height))
    return (x1, y1, x2, y2)


def whole_image_box(image_size: tuple[int, int]) -> Box:
    """The box of the whole image: where an upload's boxes start (nothing else about the photo is known)."""
    width, height = image_size
    return (0.0, 0.0, float(width), float(height))


# --------------------------------------------------------------------- state


class ExplorerState:
    """One client's explorer: inputs, display settings and the last grounding.

    Mutators take the state's lock and bump :attr:`version` when an input of
    the network changes; :meth:`ground` grounds the current inputs. Views read
    the attributes (the GUI layer redraws after each change).
    """

    def __init__(self, context: ExplorerContext):
        self.context = context
        self.lock = threading.RLock()
        self.version = 0
        self.model: str = context.default_model
        self.image: ImageData | None = None
        self.boxes: dict[str, Box | None] = {"subject": None, "object": None}
        self.cloud: CloudData | None = None
        self.prepared: PreparedCloud | None = None
        self.result: GroundingResult | None = None
        self.without_photo: GroundingResult | None = None  # the same inputs with the photo hidden (grey, same boxes)
        self.problem: str | None = None  # why the current inputs could not be grounded
        # Display settings: they change colours, never the grounding.
        self.colormap: str = COLORMAPS[0]
        self.show_mask = False
        self.threshold = 0.5
        self.point_size = 0.03
        self.gt_column: str = IMAGE_AFFORDANCE
        self.compare_view: str = COMPARE_VIEWS[0]
        self.draw_mode: str = "off"
        self.show_regions = True
        self.selected_row: int | None = None  # a row of phi: an sa3 centre
        self.selected_column: int | None = None  # a column of phi: an object-box region
        # The class the user named for a cloud (its source_key, so that turning it keeps the name; class or None),
        # over the one its file names.
        self._object_class: tuple[Hashable, str | None] | None = None
        # The affordance the user named for the current photo (the image it was named for, the affordance).
        self._photo_affordance: tuple[ImageData, str] | None = None
        self._boxes_before_reset: dict[str, Box | None] | None = None  # what "Undo reset" puts back

    # -- inputs ------------------------------------------------------------

    def _changed(self) -> None:
        self.version += 1

    def set_image(self, image: ImageData) -> None:
        """Use ``image``; its own boxes when it has them, else both boxes are the whole image."""
        self.context.keypoints(image)  # a model that reads the body starts reading it now, beside what follows
        with self.lock:
            self.image = image
            self.boxes = self.image_boxes(image)
            self._boxes_before_reset = None
            self._changed()

    @staticmethod
    def image_boxes(image: ImageData) -> dict[str, Box | None]:
        """The boxes ``image`` starts with: its own (a dataset image, or boxes uploaded for it), else the whole
        image for both (the network then reads the whole photo as the person acting and as the object)."""
        if image.boxes is not None:
            return {"subject": image.boxes.subject, "object": image.boxes.object}
        whole = whole_image_box(image.size)
        return {"subject": whole, "object": whole}

    def use_boxes(self, boxes: BoxPair) -> None:
        """Take ``boxes`` (already checked against the current image, e.g. an uploaded LabelMe file) as the
        image's own: they are set now, and Reset goes back to them.

        Raises:
            InputError: no image yet.
        """
        with self.lock:
            if self.image is None:
                raise InputError("boxes: choose or upload an image first")
            before, self.image = self.image, dataclasses.replace(self.image, boxes=boxes)
            if self._photo_affordance is not None and self._photo_affordance[0] is before:
                self._photo_affordance = (self.image, self._photo_affordance[1])  # the same photo, named as before
            self.boxes = self.image_boxes(self.image)
            self._boxes_before_reset = None
            self._changed()

    def reset_boxes(self) -> bool:
        """Back to the image's own boxes (or the whole image); :meth:`undo_reset` puts the boxes back. True if
        they changed."""
        with self.lock:
            if self.image is None:
                return False
            wanted = self.image_boxes(self.image)
            if wanted == self.boxes:
                return False
            self._boxes_before_reset = dict(self.boxes)
            self.boxes = wanted
            self._changed()
            return True

    @property
    def can_undo_reset(self) -> bool:
        with self.lock:
            return self._boxes_before_reset is not None

    def undo_reset(self) -> bool:
        """The boxes as they were before the last :meth:`reset_boxes` (until another box or image change)."""
        with self.lock:
            if self._boxes_before_reset is None:
                return False
            self.boxes, self._boxes_before_reset = self._boxes_before_reset, None
            self._changed()
            return True

    def set_box(self, which: str, box: Box | None) -> Box | None:
        """Set the subject or object box (image pixels), clamped into the image; the value kept.

        ``None`` removes the subject box (the object box cannot be removed).

        Raises:
            InputError: an unknown box name, no image yet, a non-finite coordinate,
                or ``None`` for the object box.
        """
        if which not in BOX_NAMES:
            raise InputError(f"box: {which!r}, expected one of {', '.join(BOX_NAMES)}")
        with self.lock:
            if self.image is None:
                raise InputError("box: choose or upload an image first")
            if box is None:
                if which == "object":
                    raise InputError("object box: the network needs one; it cannot be removed")
                kept = None
            else:
                kept = clamp_box(box, self.image.size)
            if self.boxes[which] != kept:
                self.boxes[which] = kept
                self._boxes_before_reset = None  # an edit after a reset: the reset is no longer the last change
                self._changed()
            return kept

    def set_cloud(self, cloud: CloudData) -> None:
        """Use ``cloud``; it is encoded by the current model here (once, cached)."""
        prepared = self.context.prepared_cloud(cloud, self.model)
        with self.lock:
            self.cloud = cloud
            self.prepared = prepared
            if self.selected_row is not None and self.selected_row >= prepared.num_centres:
                self.selected_row = None
            self._changed()

    @property
    def object_class(self) -> str | None:
        """The current cloud's PIAD class: the one the user named for it, else the one its file names."""
        with self.lock:
            cloud, named = self.cloud, self._object_class
        if cloud is None:
            return None
        if named is not None and named[0] == source_key(cloud):
            return named[1]
        return cloud.object_class if cloud.object_class in OBJECT_AFFORDANCES else None

    def set_object_class(self, object_class: str | None) -> None:
        """Name the current cloud's class (None: not known); it only changes how the affordances are ranked.

        Raises:
            InputError: no cloud yet, or not one of PIAD's 23 classes.
        """
        if object_class is not None:
            object_mask(object_class)  # names the 23 classes when it is not one
        with self.lock:
            if self.cloud is None:
                raise InputError("object class: choose or upload a cloud first")
            self._object_class = (source_key(self.cloud), object_class)

    @property
    def object_class_record(self) -> tuple[Hashable, str | None] | None:
        """The class the user named and for which cloud (its source key): kept and put back whole by
        :mod:`explorer.saved_input`."""
        with self.lock:
            return self._object_class

    def restore_object_class(self, record: tuple[Hashable, str | None] | None) -> None:
        with self.lock:
            self._object_class = record

    def restore_boxes(self, boxes: dict[str, Box | None]) -> None:
        """Put back boxes this state had for its current image (as :mod:`explorer.saved_input` kept them)."""
        with self.lock:
            self.boxes = {"subject": boxes["subject"], "object": boxes["object"]}
            self._boxes_before_reset = None
            self._changed()

    def set_model(self, model: str) -> None:
        """Ground with another of the context's models; the cloud is re-encoded by it."""
        self.context.grounder(model)  # checks the name
        with self.lock:
            self.model = model
            cloud = self.cloud
        if cloud is not None:
            self.set_cloud(cloud)
        else:
            with self.lock:
                self._changed()

    # -- grounding ---------------------------------------------------------

    def prepared_image(self) -> PreparedImage:
        """The network inputs of the current image and boxes.

        Raises:
            InputError: no image, or boxes the network cannot take.
        """
        with self.lock:
            image, subject, obj = self.image, self.boxes["subject"], self.boxes["object"]
        if image is None:
            raise InputError("no image: choose a dataset image or upload one")
        if obj is None:
            raise InputError("no object box: draw one on the image")
        return self.context.prepare_image(image, BoxPair(object=obj, subject=subject))

    def ground(self) -> GroundingResult | None:
        """Ground the current image and boxes on the current cloud; None (and :attr:`problem`) when not possible.

        A result for inputs that changed while it was computed is still kept
        (the caller grounds again for the newer inputs).
        """
        with self.lock:
            version, prepared, model = self.version, self.prepared, self.model
            cloud_key = self.cloud.key if self.cloud is not None else None
        if prepared is None:
            with self.lock:
                self.problem = "no point cloud: choose a dataset cloud or upload one"
            return None
        try:
            image = self.prepared_image()
            grounding, seconds = self.context.ground(image, prepared, model)
        except IagError as exc:
            with self.lock:
                self.problem = str(exc)
            return None
        result = GroundingResult(grounding, seconds, model, version, cloud_key)
        with self.lock:
            if self.result is None or self.result.version <= version:
                self.result = result
                self.problem = None
        return result

    def ground_without_photo(self) -> GroundingResult | None:
        """Ground the current boxes on a flat grey picture (:meth:`iag.inference.Grounder.without_photo`) on the
        current cloud: what the cloud and the boxes give alone. Kept in :attr:`without_photo`; None (nothing
        kept) when the inputs cannot be grounded."""
        with self.lock:
            version, prepared, model = self.version, self.prepared, self.model
            cloud_key = self.cloud.key if self.cloud is not None else None
        if prepared is None:
            return None
        try:
            grey = self.context.grounder(model).without_photo(self.prepared_image())
            grounding, seconds = self.context.ground(grey, prepared, model)
        except IagError:
            return None
        result = GroundingResult(grounding, seconds, model, version, cloud_key)
        with self.lock:
            if self.without_photo is None or self.without_photo.version <= version:
                self.without_photo = result
        return result

    @property
    def without_photo_is_current(self) -> bool:
        """True when :attr:`without_photo` is of the current inputs."""
        with self.lock:
            return self.without_photo is not None and self.without_photo.version == self.version

    @property
    def is_current(self) -> bool:
        """True when the last grounding is of the current inputs."""
        with self.lock:
            return self.result is not None and self.result.version == self.version

    # -- ground truth and metrics -----------------------------------------

    @property
    def photo_affordance(self) -> str | None:
        """The current image's affordance: from its file name (a dataset image, a PIAD-named upload), else the
        one the user named for it; None while unknown (never the model's own guess)."""
        with self.lock:
            image, named = self.image, self._photo_affordance
        if image is None:
            return None
        if image.affordance is not None:
            return image.affordance
        if named is not None and named[0] is image:
            return named[1]
        return None

    @property
    def photo_affordance_named(self) -> bool:
        """True when the current image's affordance comes from its file name (so the user cannot change it)."""
        with self.lock:
            return self.image is not None and self.image.affordance is not None

    def set_photo_affordance(self, affordance: str | None) -> None:
        """Name the current photo's affordance (None or :data:`UNKNOWN_AFFORDANCE`: not known); it picks the
        ground truth compared, never the grounding.

        Raises:
            InputError: no image, an image whose file name gives its affordance, or not one of the 17.
        """
        if affordance == UNKNOWN_AFFORDANCE:
            affordance = None
        if affordance is not None and affordance not in AFFORDANCE_INDEX:
            raise InputError(f"photo's affordance: {affordance!r}, expected {UNKNOWN_AFFORDANCE!r} or one of {', '.join(AFFORDANCES)}")
        with self.lock:
            if self.image is None:
                raise InputError("photo's affordance: choose or upload an image first")
            if self.image.affordance is not None:
                raise InputError(f"photo's affordance: {self.image.name} is {self.image.affordance} by its file name")
            self._photo_affordance = (self.image, affordance) if affordance is not None else None

    def gt_affordance(self) -> str | None:
        """The affordance whose ground-truth column is compared: the one chosen, else the photo's; None while the
        photo's affordance is unknown (a ground truth is never made up from the prediction)."""
        with self.lock:
            if self.gt_column != IMAGE_AFFORDANCE:
                return self.gt_column
        return self.photo_affordance

    def ground_truth(self) -> np.ndarray | None:
        """``[N]`` the current cloud's soft ground truth of :meth:`gt_affordance`; None without labels."""
        with self.lock:
            cloud = self.cloud
        affordance = self.gt_affordance()
        if cloud is None or cloud.labels is None or affordance is None:
            return None
        return cloud.labels[:, AFFORDANCE_INDEX[affordance]]

    def current_result(self) -> GroundingResult | None:
        """The last grounding if it was made on the current cloud (perhaps for an older box), else None."""
        with self.lock:
            result, cloud = self.result, self.cloud
        if result is None or cloud is None or result.cloud_key != cloud.key:
            return None
        return result

    def metrics(self) -> dict[str, float] | None:
        """This pair's AUC, aIOU (percent), SIM and MAE against :meth:`ground_truth`; None without both."""
        result = self.current_result()
        truth = self.ground_truth()
        if result is None or truth is None or truth.shape[0] != result.grounding.heatmap.shape[0]:
            return None
        values = per_sample_metrics(result.grounding.heatmap, truth)
        return {name: float(array[0]) for name, array in values.items()}

    # -- display settings --------------------------------------------------

    def set_colormap(self, colormap: str) -> None:
        if colormap not in COLORMAPS:
            raise InputError(f"colour map: {colormap!r}, expected one of {', '.join(COLORMAPS)}")
        self.colormap = colormap

    def set_gt_column(self, column: str) -> None:
        if column != IMAGE_AFFORDANCE and column not in AFFORDANCES:
            raise InputError(f"ground-truth column: {column!r}, expected {IMAGE_AFFORDANCE!r} or an affordance")
        self.gt_column = column

    def set_compare_view(self, view: str) -> None:
        if view not in COMPARE_VIEWS:
            raise InputError(f"comparison view: {view!r}, expected one of {', '.join(COMPARE_VIEWS)}")
        self.compare_view = view

    def set_draw_mode(self, mode: str) -> None:
        if mode not in DRAW_MODES:
            raise InputError(f"draw mode: {mode!r}, expected one of {', '.join(DRAW_MODES)}")
        self.draw_mode = mode

    def select(self, row: int | None = None, column: int | None = None) -> None:
        """Choose a row (sa3 centre, 0..63) and / or column (image region, 0..15) of phi; None clears."""
        if row is not None and not 0 <= row < 64:
            raise InputError(f"phi row: {row}, expected 0..63")
        if column is not None and not 0 <= column < 16:
            raise InputError(f"phi column: {column}, expected 0..15")
        self.selected_row, self.selected_column = row, column

    def sa3_centres(self) -> np.ndarray | None:
        """``[64, 3]`` the cloud's sa3 centres in the displayed (normalised) coordinates."""
        with self.lock:
            prepared = self.prepared
        if prepared is None:
            return None
        return prepared.sa3_centres
