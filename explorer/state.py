"""What the explorer knows, without any GUI: shared resources and per-client state.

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

import contextlib
import itertools
import logging
import math
import threading
import time
import unicodedata
from collections import OrderedDict
from collections.abc import Callable, Hashable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import PurePath
from typing import Any

import numpy as np
import torch
from PIL import Image

from iag.constants import AFFORDANCE_INDEX, AFFORDANCES
from iag.errors import IagError, InputError
from iag.inference import Grounder, Grounding, PreparedCloud, PreparedImage, image_tensor
from iag.io import (
    BoxPair,
    check_boxes,
    load_image,
    read_cloud_with_labels,
    read_labelme_boxes,
    read_piad_points,
)
from iag.metrics import per_sample_metrics

from explorer.catalog import CloudItem, DatasetCatalog, ImageItem
from explorer.colors import COLORMAPS

__all__ = [
    "Box",
    "ImageData",
    "CloudData",
    "GroundingResult",
    "ExplorerContext",
    "ExplorerState",
    "clamp_box",
    "safe_name",
    "read_image_upload",
    "read_cloud_upload",
    "BOX_NAMES",
    "DRAW_MODES",
    "COMPARE_VIEWS",
    "IMAGE_AFFORDANCE",
    "MAX_UPLOAD_BYTES",
    "MAX_UPLOAD_PIXELS",
    "MAX_UPLOAD_POINTS",
]

log = logging.getLogger(__name__)

Box = tuple[float, float, float, float]  # x1, y1, x2, y2 in the image's pixels

BOX_NAMES: tuple[str, ...] = ("subject", "object")
DRAW_MODES: tuple[str, ...] = ("off", "subject", "object")
COMPARE_VIEWS: tuple[str, ...] = ("ground truth", "error |pred - gt|", "hidden")
IMAGE_AFFORDANCE = "image's affordance"  # the GT column that follows the image
MIN_BOX_PX = 2.0  # smallest box side; keeps a dragged click from making a degenerate box

MAX_UPLOAD_BYTES = 20_000_000
MAX_UPLOAD_PIXELS = 20_000_000
MAX_UPLOAD_POINTS = 500_000
UPLOAD_IMAGE_SUFFIXES: tuple[str, ...] = (".jpg", ".jpeg", ".png", ".webp")
MESH_SAMPLES = 8192  # points sampled from an uploaded mesh (denser than the network's 2048, for display)


# --------------------------------------------------------------------- inputs


@dataclass(frozen=True)
class ImageData:
    """An interaction image, with its network tensor made once."""

    name: str
    image: Image.Image  # RGB
    tensor: torch.Tensor  # [3, 224, 224] ImageNet-normalised
    source: str  # "dataset" or "upload"
    affordance: str | None = None  # known for dataset images (from the file name)
    object_class: str | None = None
    boxes: BoxPair | None = None  # the dataset's own boxes, checked against the image

    @property
    def size(self) -> tuple[int, int]:
        return (int(self.image.width), int(self.image.height))


@dataclass(frozen=True)
class CloudData:
    """A point cloud as read (model independent); ``key`` names it in the caches."""

    key: Hashable
    name: str
    points: np.ndarray  # [N, 3] float32 as in the file
    labels: np.ndarray | None  # [N, 17] float32 soft ground truth (PIAD point files only)
    object_class: str | None
    source: str  # "dataset" or "upload"

    @property
    def num_points(self) -> int:
        return int(self.points.shape[0])


@dataclass(frozen=True)
class GroundingResult:
    """One grounding and how long it took (server time, the forward pass and the spread to all points)."""

    grounding: Grounding
    seconds: float
    model: str
    version: int  # ExplorerState.version of the inputs it was computed from
    cloud_key: Hashable  # CloudData.key of the cloud it was computed on


def safe_name(filename: str, limit: int = 60) -> str:
    """A display name for an uploaded file: its last path part, printable, at most ``limit`` characters.

    Upload names come from the browser; they only ever label things, they are
    never opened as paths.
    """
    name = PurePath(str(filename).replace("\\", "/")).name or "upload"
    name = "".join(ch for ch in name if unicodedata.category(ch)[0] not in ("C",))
    name = name.replace("`", "'")
    if len(name) > limit:
        suffix = PurePath(name).suffix  # kept: it picks the upload's format
        suffix = suffix if len(suffix) <= 10 else ""
        name = name[: limit - 3 - len(suffix)] + "..." + suffix
    return name or "upload"


def _check_upload_size(content: bytes, name: str) -> None:
    if not isinstance(content, (bytes, bytearray)):
        raise InputError(f"{name}: expected the uploaded bytes, got {type(content).__name__}")
    if len(content) == 0:
        raise InputError(f"{name}: the file is empty")
    if len(content) > MAX_UPLOAD_BYTES:
        raise InputError(f"{name}: {len(content):,} bytes, more than the {MAX_UPLOAD_BYTES // 1_000_000} MB accepted")


def read_image_upload(content: bytes, filename: str) -> ImageData:
    """Check and decode an uploaded image (JPEG, PNG or WebP; at most 20 MB and 20 megapixels).

    Raises:
        InputError / FileFormatError: naming the file and what is wrong.
    """
    name = safe_name(filename)
    _check_upload_size(content, name)
    suffix = PurePath(name).suffix.lower()
    if suffix not in UPLOAD_IMAGE_SUFFIXES:
        accepted = ", ".join(UPLOAD_IMAGE_SUFFIXES)
        raise InputError(f"{name}: expected a JPEG, PNG or WebP image ({accepted}), got {suffix or 'no suffix'}")
    image = load_image((bytes(content), name), max_bytes=MAX_UPLOAD_BYTES, max_pixels=MAX_UPLOAD_PIXELS, name=name)
    return ImageData(name=name, image=image, tensor=image_tensor(image), source="upload")


def read_cloud_upload(content: bytes, filename: str, key: Hashable) -> CloudData:
    """Check and read an uploaded cloud (any format ``iag-infer`` reads; at most 20 MB and 500k points).

    A PIAD point file keeps its labels, so ground truth can be compared.
    """
    name = safe_name(filename)
    _check_upload_size(content, name)
    loaded = read_cloud_with_labels(
        (bytes(content), name), max_points=MAX_UPLOAD_POINTS, mesh_samples=MESH_SAMPLES, name=name, max_bytes=MAX_UPLOAD_BYTES
    )
    return CloudData(key, name, loaded.points, loaded.labels, loaded.object_class, "upload")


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


# ------------------------------------------------------------------- context


class _Cache:
    """A small thread-safe LRU of values computed on demand."""

    def __init__(self, size: int):
        self.size = size
        self._items: OrderedDict[Hashable, Any] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: Hashable, make: Callable[[], Any]) -> Any:
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
        value = make()  # outside the lock: reading or encoding may take a while
        with self._lock:
            self._items[key] = value
            self._items.move_to_end(key)
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return value


class ExplorerContext:
    """Resources every client shares: models, the dataset index, caches.

    Args:
        grounders: model name -> :class:`Grounder` (the first is the default).
        catalog: the dataset index, or None to work from uploads only.
        cache_size: files and encodings kept in memory.

    The networks run one at a time (a lock), so grounding times are those of
    one request and concurrent clients queue rather than thrash the CPU.
    """

    def __init__(self, grounders: Mapping[str, Grounder], catalog: DatasetCatalog | None, *, cache_size: int = 48):
        if not grounders:
            raise InputError("grounders: expected at least one model")
        self.grounders: dict[str, Grounder] = dict(grounders)
        self.catalog = catalog
        self._model_lock = threading.Lock()
        self._files = _Cache(cache_size)
        self._encodings = _Cache(cache_size)
        self._upload_ids = itertools.count(1)

    @property
    def model_names(self) -> tuple[str, ...]:
        return tuple(self.grounders)

    @property
    def default_model(self) -> str:
        return next(iter(self.grounders))

    def upload_key(self, name: str) -> tuple[str, int, str]:
        """A cache key no other upload shares."""
        return ("upload", next(self._upload_ids), name)

    # -- files -------------------------------------------------------------

    def dataset_image(self, item: ImageItem) -> ImageData:
        """Read (once, cached) a dataset image and its boxes.

        Raises:
            IagError: the image or its box file cannot be read, or the boxes do not fit it.
        """

        def read() -> ImageData:
            image = load_image(item.path)
            boxes = None
            if item.box_path is not None:
                boxes = check_boxes(read_labelme_boxes(item.box_path), image.size, name=f"boxes of {item.path.name}")
            return ImageData(item.name, image, image_tensor(image), "dataset", item.affordance, item.object_class, boxes)

        return self._files.get(("image", item.path), read)

    def dataset_cloud(self, item: CloudItem) -> CloudData:
        """Read (once, cached) a dataset point file with its labels."""

        def read() -> CloudData:
            piad = read_piad_points(item.path)
            return CloudData(("cloud", item.path), item.name, piad.points, piad.labels, piad.object_class, "dataset")

        return self._files.get(("cloud", item.path), read)

    # -- network -----------------------------------------------------------

    def grounder(self, model: str) -> Grounder:
        try:
            return self.grounders[model]
        except KeyError:
            raise InputError(f"model {model!r}: expected one of {', '.join(self.grounders)}") from None

    def prepared_cloud(self, cloud: CloudData, model: str) -> PreparedCloud:
        """``cloud`` resampled, normalised and encoded by ``model`` (cached per cloud and model)."""
        grounder = self.grounder(model)

        def encode() -> PreparedCloud:
            started = time.perf_counter()
            with self._model_lock:
                prepared = grounder.prepare_cloud(cloud.points)
            log.info("encoded %s with %s in %.0f ms", cloud.name, model, 1000 * (time.perf_counter() - started))
            return prepared

        return self._encodings.get((model, cloud.key), encode)

    @contextlib.contextmanager
    def networks(self) -> Iterator[None]:
        """Hold the networks for a batch of groundings (a study): other clients queue as for one grounding."""
        with self._model_lock:
            yield

    def ground(self, image: PreparedImage, cloud: PreparedCloud, model: str) -> tuple[Grounding, float]:
        """Ground one image on one prepared cloud; also the seconds it took (lock wait excluded)."""
        grounder = self.grounder(model)
        with self._model_lock:
            started = time.perf_counter()
            result = grounder.ground(image, cloud)
            seconds = time.perf_counter() - started
        return result, seconds

    def warm_up(self, image: ImageData | None = None, cloud: CloudData | None = None) -> None:
        """Run every model twice, so that a client's first grounding is as fast as the rest.

        With a dataset sample given, its cloud is encoded (and cached) for every
        model on the way; otherwise a random cloud and image are used.
        """
        rng = np.random.default_rng(0)
        if image is None:
            picture = Image.fromarray(rng.integers(0, 255, size=(64, 64, 3), dtype=np.uint8))
            boxes = BoxPair(object=(8.0, 8.0, 56.0, 56.0))
            image = ImageData("warm-up", picture, image_tensor(picture), "warm-up", boxes=boxes)
        boxes = image.boxes or BoxPair(object=(0.0, 0.0, float(image.size[0]), float(image.size[1])))
        prepared_image = Grounder.prepare_tensor(image.tensor, image.size, boxes)
        for name in self.grounders:
            if cloud is None:
                with self._model_lock:
                    prepared = self.grounders[name].prepare_cloud(rng.normal(size=(2048, 3)).astype(np.float32))
            else:
                prepared = self.prepared_cloud(cloud, name)
            for _ in range(2):
                self.ground(prepared_image, prepared, name)
            log.info("warmed up %s", name)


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

    # -- inputs ------------------------------------------------------------

    def _changed(self) -> None:
        self.version += 1

    def set_image(self, image: ImageData) -> None:
        """Use ``image``; its own boxes when it has them, else the whole image as the object box."""
        with self.lock:
            self.image = image
            if image.boxes is not None:
                self.boxes = {"subject": image.boxes.subject, "object": image.boxes.object}
            else:
                width, height = image.size
                self.boxes = {"subject": None, "object": (0.0, 0.0, float(width), float(height))}
            self._changed()

    def reset_boxes(self) -> None:
        """Back to the image's own boxes (or the whole image)."""
        with self.lock:
            if self.image is not None:
                self.set_image(self.image)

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
        return Grounder.prepare_tensor(image.tensor, image.size, BoxPair(object=obj, subject=subject))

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

    @property
    def is_current(self) -> bool:
        """True when the last grounding is of the current inputs."""
        with self.lock:
            return self.result is not None and self.result.version == self.version

    # -- ground truth and metrics -----------------------------------------

    def gt_affordance(self) -> str | None:
        """The affordance whose ground-truth column is compared: chosen, the image's, or the predicted one."""
        with self.lock:
            if self.gt_column != IMAGE_AFFORDANCE:
                return self.gt_column
            if self.image is not None and self.image.affordance is not None:
                return self.image.affordance
            if self.result is not None:
                return self.result.grounding.top[0][0]
            return None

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
