"""Studies in the explorer: what a study panel asks for, how it is computed, and how it is shown.

The paper's analyses, on the tab's current inputs:

- one image, many clouds (Fig. 7): the current image and boxes grounded on a
  set of clouds (same class, other classes, or chosen by hand);
- one cloud, many images (Fig. 8): the current cloud through several images;
- robustness (supplement C.8): the current pair with the cloud corrupted
  (rotate, partial, jitter, dropout at a level);
- model comparison: every loaded model on the current pair.

A panel puts a request (:class:`ManyClouds`, :class:`ManyImages`,
:class:`Corruptions`, :class:`AllModels`) with :meth:`StudyState.ask`; the
tab's worker computes it after the grounding and outside the atomic block
(:meth:`explorer.session.ClientSession.on_compute`) through
:mod:`iag.studies`, on the context's cached cloud encodings (each cloud is
encoded once per model), then the scene shows it as a grid of offset copies
in place of the main view, each labelled (:class:`StudyScene`). While a study
is shown it follows the inputs: a new image, box, cloud or model re-runs it.

:func:`run_study` is the computation without any GUI, for tests and scripts.
:func:`build_studies_panel` is the head of the Studies tab: what is shown,
the grid's columns, and the way back to the main view.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Union

import numpy as np
import viser

from iag.constants import AFFORDANCE_INDEX, OBJECTS
from iag.corrupt import CORRUPTIONS
from iag.errors import IagError, InputError
from iag.inference import Grounder, PreparedImage
from iag.io import BoxPair
from iag.studies import StudyCell, model_name, one_cloud_many_images, one_image_many_clouds, robustness

from explorer.catalog import ALL, CloudItem, DatasetCatalog, ImageItem
from explorer.colors import heat_colors, mask_colors
from explorer.drawing import BoxDrawing, box_drawing, plane_pixel_mapping
from explorer.figures import preview_image
from explorer.panels import escape_markdown, user_event
from explorer.session import INPUT_CHANGES, ClientSession
from explorer.state import IMAGE_AFFORDANCE, CloudData, ExplorerContext, ExplorerState, ImageData

__all__ = [
    "follow_study_table",
    "HandPicked",
    "MAX_CELLS",
    "CLOUD_SETS",
    "IMAGE_SETS",
    "ShownCell",
    "Study",
    "ManyClouds",
    "ManyImages",
    "Corruptions",
    "AllModels",
    "StudyRequest",
    "GridLayout",
    "grid_layout",
    "choose_clouds",
    "choose_images",
    "prepare_image",
    "run_study",
    "cell_colours",
    "StudyScene",
    "camera_pose",
    "StudyState",
    "study_state",
    "build_studies_panel",
    "format_seconds",
    "short_title",
    "fit_titles",
    "lead_title",
]

log = logging.getLogger(__name__)

MAX_CELLS = 24  # most copies of a study in the scene
CLOUD_SETS: tuple[str, ...] = ("same class", "other classes", "chosen by hand")
IMAGE_SETS: tuple[str, ...] = ("test images of the class", "all images of the class", "chosen by hand")

# Grid geometry in world units: a normalised cloud fits a sphere of radius 1.
_CELL_WIDTH = 2.5
_CELL_HEIGHT = 2.9  # room for a label above and below
_THUMB_WIDTH = 1.6  # extra width of a cell that shows its image beside the cloud
_THUMB_HEIGHT = 1.8
_LEAD_HEIGHT = 2.0
_LEAD_MAX_WIDTH = 2.4
_PLANE_WXYZ = (0.0, 1.0, 0.0, 0.0)  # as the main view's image plane: faces a camera on +z, upright
_STUDY_ROOT = "/study"
# Characters of a label above a copy that stay clear of its neighbours (wider cells with a thumbnail).
_TITLE_CHARS, _TITLE_CHARS_WIDE = 24, 34


# --------------------------------------------------------------------- what is shown


@dataclass(frozen=True)
class ShownCell:
    """One copy of a cloud in a study's grid."""

    name: str  # the cloud's, image's, model's or condition's name
    title: str  # the label above the copy
    caption: str  # the label below: predicted top-1, SIM
    points: np.ndarray  # [N, 3] float32 as drawn, about the copy's centre (PIAD-normalised)
    values: np.ndarray  # [N] float32 in [0, 1]: what the colours show
    shows: str  # "prediction", "ground truth" or "error"
    cell: StudyCell | None  # the grounding behind a prediction; None for a ground-truth copy
    image: ImageData | None = None  # this copy's own interaction image (one cloud, many images)
    boxes: BoxPair | None = None  # and its boxes


@dataclass(frozen=True)
class Study:
    """A computed study, as the scene and the exports show it."""

    kind: str  # "one image, many clouds", "one cloud, many images", "robustness", "models" or "pair"
    title: str
    model: str  # the model that grounded it ("" for a comparison of models)
    cells: tuple[ShownCell, ...]
    lead: ImageData | None  # the one interaction image of the study, shown left of the grid
    lead_boxes: BoxPair | None
    seconds: float  # server time: reading files, encoding new clouds, grounding
    ground_seconds: float  # of which the batched forward passes
    request: object = None

    @property
    def thumbnails(self) -> bool:
        return any(c.image is not None for c in self.cells)


@dataclass(frozen=True)
class ManyClouds:
    """One image (the current one) against these clouds."""

    clouds: tuple[CloudItem | CloudData, ...]
    how: str = "chosen by hand"


@dataclass(frozen=True)
class ManyImages:
    """The current cloud through these images, each with its boxes (None: the image's own, else the whole image)."""

    images: tuple[tuple[ImageData, BoxPair | None], ...]
    how: str = "chosen by hand"


@dataclass(frozen=True)
class Corruptions:
    """The current pair with the cloud corrupted: one level per kind (None: each kind's default)."""

    kinds: tuple[str, ...]
    levels: tuple[float, ...] | None = None
    seed: int = 0


@dataclass(frozen=True)
class AllModels:
    """Every model of the context on the current pair."""


StudyRequest = Union[ManyClouds, ManyImages, Corruptions, AllModels]


def format_seconds(seconds: float) -> str:
    return f"{1000 * seconds:.0f} ms" if seconds < 1.0 else f"{seconds:.2f} s"


def short_title(title: str, limit: int) -> str:
    """``title`` in at most ``limit`` characters: the part before " · " (a class), else cut in the middle."""
    title = str(title)
    if len(title) <= limit:
        return title
    head = title.split(" · ")[0]
    if " · " in title and len(head) <= limit:
        return head
    keep = max(1, limit - 1)
    return head[: (keep + 1) // 2] + "…" + head[len(head) - keep // 2 :] if keep > 1 else head[:limit]


def fit_titles(titles: Sequence[str], limit: int) -> list[str]:
    """Titles of one grid, each in at most ``limit`` characters, alike: when one is too long,
    every ``"Class · name"`` title is cut to its class (the others through :func:`short_title`)."""
    titles = [str(t) for t in titles]
    if all(len(t) <= limit for t in titles):
        return titles
    return [short_title(t.split(" · ")[0] if " · " in t else t, limit) for t in titles]


def lead_title(lead: ImageData, limit: int) -> str:
    """An image's name in at most ``limit`` characters; a long dataset name becomes ``Class · affordance``."""
    if len(lead.name) > limit and lead.object_class and lead.affordance:
        return short_title(f"{lead.object_class} · {lead.affordance}", limit)
    return short_title(lead.name, limit)


# --------------------------------------------------------------------- layout


@dataclass(frozen=True)
class GridLayout:
    """Where a study's copies go: row-major from the top left, centred on the origin."""

    positions: np.ndarray  # [C, 3] the copies' centres
    lead: np.ndarray | None  # [3] the centre of the lead image, left of the first column
    thumb_offset: np.ndarray  # [3] a thumbnail's centre relative to its copy
    thumb_size: tuple[float, float]  # its largest width and height
    size: tuple[float, float]  # width and height of everything, world units
    columns: int


def grid_layout(count: int, *, columns: int | None = None, thumbnails: bool = False, lead: bool = False) -> GridLayout:
    """Positions of ``count`` copies in a grid.

    Args:
        count: copies, 1..:data:`MAX_CELLS`.
        columns: copies per row; None: one row up to 4, else about 4:3.
        thumbnails: each copy has its image on its left (wider cells).
        lead: room for one image left of the grid.

    Raises:
        InputError: a count or column number out of range.
    """
    if not 1 <= count <= MAX_CELLS:
        raise InputError(f"study: {count} copies, expected 1..{MAX_CELLS}")
    if columns is None or columns == 0:
        columns = count if count <= 4 else math.ceil(math.sqrt(count * 4.0 / 3.0))
    if not 1 <= columns <= MAX_CELLS:
        raise InputError(f"columns: {columns}, expected 1..{MAX_CELLS} (0: automatic)")
    columns = min(columns, count)
    rows = math.ceil(count / columns)
    width = _CELL_WIDTH + (_THUMB_WIDTH if thumbnails else 0.0)
    index = np.arange(count)
    # The cloud sits right of its thumbnail, so a cell's centre is shifted by half the thumbnail.
    shift = _THUMB_WIDTH / 2.0 if thumbnails else 0.0
    x = (index % columns) * width + shift
    y = -(index // columns) * _CELL_HEIGHT
    total_w = columns * width
    total_h = rows * _CELL_HEIGHT
    left = -width / 2.0
    lead_width = _LEAD_MAX_WIDTH + 0.3 if lead else 0.0
    # Centre everything (lead included) on the origin.
    x0 = (left - lead_width + left + total_w) / 2.0
    y0 = -(rows - 1) * _CELL_HEIGHT / 2.0
    positions = np.stack([x - x0, y - y0, np.zeros(count)], axis=1)
    lead_position = np.array([left - lead_width / 2.0 - x0, 0.0, 0.0]) if lead else None
    thumb = np.array([-(_CELL_WIDTH + _THUMB_WIDTH) / 2.0 + 0.1, 0.0, 0.0])
    return GridLayout(positions, lead_position, thumb, (_THUMB_WIDTH - 0.15, _THUMB_HEIGHT),
                      (total_w + lead_width, total_h), columns)


# --------------------------------------------------------------------- choosing sets


def _test_first(catalog: DatasetCatalog, object_class: str) -> list[CloudItem]:
    return catalog.clouds_for(object_class, "Test") + [c for c in catalog.clouds_for(object_class) if c.split != "Test"]


def choose_clouds(
    catalog: DatasetCatalog, how: str, object_class: str | None, count: int, *, first: CloudItem | None = None
) -> list[CloudItem]:
    """Clouds of the dataset index for a one-image study, in a fixed order.

    ``"same class"``: clouds of ``object_class``, ``first`` (e.g. the image's
    test pair) first, then test clouds, then the others. ``"other classes"``:
    clouds of every other class, the classes taking turns in :data:`OBJECTS`
    order (one of each before a second of any), test clouds first within a class.

    Raises:
        InputError: an unknown set, no class to start from, or no cloud found.
    """
    if how not in CLOUD_SETS[:2]:
        raise InputError(f"clouds: {how!r}, expected one of {', '.join(CLOUD_SETS[:2])}")
    if object_class is None:
        raise InputError("clouds: the image's object class is unknown (an upload); choose the clouds by hand")
    count = max(1, min(int(count), MAX_CELLS))
    if how == "same class":
        pool = _test_first(catalog, object_class)
        if first is not None and first.object_class == object_class:
            pool = [first] + [c for c in pool if c.path != first.path]
        chosen = pool[:count]
    else:
        queues = {name: _test_first(catalog, name) for name in OBJECTS if name != object_class}
        queues = {name: queue for name, queue in queues.items() if queue}
        chosen = []
        while len(chosen) < count and any(queues.values()):
            for queue in queues.values():
                if queue and len(chosen) < count:
                    chosen.append(queue.pop(0))
    if not chosen:
        wanted = f"class {object_class}" if how == "same class" else "another class"
        raise InputError(f"clouds: the dataset has no cloud of {wanted}")
    return chosen


def choose_images(catalog: DatasetCatalog, how: str, object_class: str | None, count: int) -> list[ImageItem]:
    """Images of the dataset index for a one-cloud study: the test (or all) images of ``object_class``, index order.

    Raises:
        InputError: an unknown set, no class, or no image found.
    """
    if how not in IMAGE_SETS[:2]:
        raise InputError(f"images: {how!r}, expected one of {', '.join(IMAGE_SETS[:2])}")
    if object_class is None:
        raise InputError("images: the cloud's object class is unknown; choose the images by hand")
    split = "Test" if how == IMAGE_SETS[0] else ALL
    found = catalog.filter_images(split, object_class)
    if not found:
        raise InputError(f"images: the dataset has no {'test ' if split == 'Test' else ''}image of class {object_class}")
    return found[: max(1, min(int(count), MAX_CELLS))]


# --------------------------------------------------------------------- computing


def prepare_image(image: ImageData, boxes: BoxPair | None = None) -> PreparedImage:
    """The network inputs of ``image`` with ``boxes`` (default: its own, else the whole image as the object box)."""
    if boxes is None:
        width, height = image.size
        boxes = image.boxes or BoxPair(object=(0.0, 0.0, float(width), float(height)))
    return Grounder.prepare_tensor(image.tensor, image.size, boxes, name=f"boxes of {image.name}")


def _has_truth(labels: np.ndarray | None, affordance: str | None) -> bool:
    """True when ``labels [N, 17]`` mark some point for ``affordance`` (PIAD clouds of other classes do not)."""
    return labels is not None and affordance is not None and float(labels[:, AFFORDANCE_INDEX[affordance]].max()) > 0.0


def _truth_affordance(state: ExplorerState, image: ImageData | None) -> str | None:
    """The ground-truth column of a study: the one chosen on the Heatmap tab, else the image's affordance."""
    if state.gt_column != IMAGE_AFFORDANCE:
        return state.gt_column
    return image.affordance if image is not None else None


def _caption(cell: StudyCell) -> str:
    text = f"{cell.affordance} {100 * cell.probability:.0f}%"
    if cell.sim is not None:
        text += f" · SIM {cell.sim:.2f}"
    return text


def _current(state: ExplorerState) -> tuple[str, ImageData | None, BoxPair | None, CloudData | None]:
    with state.lock:
        subject, obj = state.boxes["subject"], state.boxes["object"]
        boxes = BoxPair(object=obj, subject=subject) if obj is not None else None
        return state.model, state.image, boxes, state.cloud


def _need_image(image: ImageData | None, boxes: BoxPair | None) -> PreparedImage:
    if image is None:
        raise InputError("no image: choose a dataset image or upload one (Input tab)")
    if boxes is None:
        raise InputError("no object box: draw one on the image (Boxes tab)")
    return prepare_image(image, boxes)


def _need_cloud(cloud: CloudData | None) -> CloudData:
    if cloud is None:
        raise InputError("no point cloud: choose a dataset cloud or upload one (Input tab)")
    return cloud


def _many_clouds(context: ExplorerContext, state: ExplorerState, request: ManyClouds) -> Study:
    started = time.perf_counter()
    model, image, boxes, _ = _current(state)
    prepared_image = _need_image(image, boxes)
    if not request.clouds:
        raise InputError("clouds: the set is empty; add clouds first")
    clouds = [context.dataset_cloud(c) if isinstance(c, CloudItem) else c for c in request.clouds[:MAX_CELLS]]
    prepared = [context.prepared_cloud(c, model) for c in clouds]  # cached per cloud and model
    affordance = _truth_affordance(state, image)
    labels = [c.labels if _has_truth(c.labels, affordance) else None for c in clouds]
    grounder = context.grounder(model)
    with context.networks():
        ground_started = time.perf_counter()
        cells = one_image_many_clouds(
            grounder, prepared_image, None, prepared,
            labels=labels, affordance=affordance if any(x is not None for x in labels) else None,
            names=[c.name for c in clouds],
        )
        ground_seconds = time.perf_counter() - ground_started
    # A prepared cloud does not know its class; the file did.
    cells = [cell._replace(object_class=cloud.object_class) for cloud, cell in zip(clouds, cells)]
    shown = tuple(
        ShownCell(
            cloud.name, f"{cloud.object_class or 'class unknown'} · {cloud.name}", _caption(cell),
            ready.normalised, cell.heatmap, "prediction", cell,
        )
        for cloud, ready, cell in zip(clouds, prepared, cells)
    )
    title = f"{image.name} on {len(shown)} clouds ({request.how})"
    return Study("one image, many clouds", title, model, shown, image, prepared_image.boxes,
                 time.perf_counter() - started, ground_seconds, request)


def _many_images(context: ExplorerContext, state: ExplorerState, request: ManyImages) -> Study:
    started = time.perf_counter()
    model, _, _, cloud = _current(state)
    cloud = _need_cloud(cloud)
    if not request.images:
        raise InputError("images: the set is empty; add images first")
    items = request.images[:MAX_CELLS]
    prepared_images = [prepare_image(image, boxes) for image, boxes in items]
    prepared = context.prepared_cloud(cloud, model)
    chosen_column = state.gt_column if state.gt_column != IMAGE_AFFORDANCE else None
    affordances = [chosen_column or image.affordance for image, _ in items]
    affordances = [a if _has_truth(cloud.labels, a) else None for a in affordances]
    grounder = context.grounder(model)
    with context.networks():
        ground_started = time.perf_counter()
        cells = one_cloud_many_images(
            grounder, prepared, prepared_images,
            labels=cloud.labels if any(a is not None for a in affordances) else None,
            affordances=affordances, names=[image.name for image, _ in items],
        )
        ground_seconds = time.perf_counter() - ground_started
    points = prepared.normalised
    shown = tuple(
        ShownCell(image.name, image.name, _caption(cell), points, cell.heatmap, "prediction", cell, image, ready.boxes)
        for (image, _), ready, cell in zip(items, prepared_images, cells)
    )
    title = f"{cloud.name} through {len(shown)} images ({request.how})"
    return Study("one cloud, many images", title, model, shown, None, None,
                 time.perf_counter() - started, ground_seconds, request)


def _corruptions(context: ExplorerContext, state: ExplorerState, request: Corruptions) -> Study:
    started = time.perf_counter()
    model, image, boxes, cloud = _current(state)
    prepared_image = _need_image(image, boxes)
    cloud = _need_cloud(cloud)
    prepared = context.prepared_cloud(cloud, model)
    affordance = _truth_affordance(state, image)
    truth = _has_truth(cloud.labels, affordance)
    levels = None if request.levels is None else dict(zip(request.kinds, request.levels))
    grounder = context.grounder(model)
    with context.networks():
        ground_started = time.perf_counter()
        cells = robustness(
            grounder, prepared_image, None, prepared, request.kinds, levels,
            labels=cloud.labels if truth else None, affordance=affordance if truth else None, seed=request.seed,
        )
        ground_seconds = time.perf_counter() - ground_started

    def shown_points(points: np.ndarray) -> np.ndarray:
        # The clean cloud's frame, so a cut or a rotation shows as such.
        return ((np.asarray(points, dtype=np.float64) - prepared.centre) / prepared.scale).astype(np.float32)

    shown = [
        ShownCell(cell.name, cell.name, _caption(cell), shown_points(cell.points), cell.heatmap, "prediction", cell)
        for cell in cells
    ]
    last = cells[-1]
    if len(cells) == 2 and last.ground_truth is not None:
        shown.append(ShownCell(
            f"ground truth {last.name}", f"ground truth: {affordance} ({last.name})", "",
            shown_points(last.points), last.ground_truth, "ground truth", None,
        ))
    what = ", ".join(c.name for c in cells[1:])
    title = f"{image.name} on {cloud.name}: clean and {what}"
    return Study("robustness", title, model, tuple(shown), image, prepared_image.boxes,
                 time.perf_counter() - started, ground_seconds, request)


def _models(context: ExplorerContext, state: ExplorerState, request: AllModels) -> Study:
    started = time.perf_counter()
    _, image, boxes, cloud = _current(state)
    prepared_image = _need_image(image, boxes)
    cloud = _need_cloud(cloud)
    affordance = _truth_affordance(state, image)
    truth = _has_truth(cloud.labels, affordance)
    prepared = {name: context.prepared_cloud(cloud, name) for name in context.model_names}
    shown: list[ShownCell] = []
    ground_seconds = 0.0
    for name, ready in prepared.items():
        grounder = context.grounder(name)
        with context.networks():
            ground_started = time.perf_counter()
            (cell,) = one_image_many_clouds(
                grounder, prepared_image, None, [ready],
                labels=[cloud.labels if truth else None], affordance=affordance if truth else None, names=[name],
            )
            ground_seconds += time.perf_counter() - ground_started
        variant = model_name(grounder.model)
        shown.append(ShownCell(name, f"{name} ({variant})", _caption(cell), ready.normalised, cell.heatmap, "prediction", cell))
    if truth:
        first = next(iter(prepared.values()))
        values = cloud.labels[:, AFFORDANCE_INDEX[affordance]].astype(np.float32)
        shown.append(ShownCell("ground truth", f"ground truth: {affordance}", "", first.normalised, values,
                               "ground truth", None))
    title = f"{image.name} on {cloud.name}: {len(prepared)} models"
    return Study("models", title, "", tuple(shown), image, prepared_image.boxes,
                 time.perf_counter() - started, ground_seconds, request)


def run_study(request: StudyRequest, context: ExplorerContext, state: ExplorerState) -> Study:
    """Compute ``request`` on the current inputs of ``state`` (its image, boxes, cloud and model).

    Raises:
        InputError: an input the study needs is missing, or an empty set.
        IagError: a file of the set cannot be read.
    """
    if isinstance(request, ManyClouds):
        return _many_clouds(context, state, request)
    if isinstance(request, ManyImages):
        return _many_images(context, state, request)
    if isinstance(request, Corruptions):
        for kind in request.kinds:
            if kind not in CORRUPTIONS:
                raise InputError(f"corruption: {kind!r}, expected one of {', '.join(CORRUPTIONS)}")
        return _corruptions(context, state, request)
    if isinstance(request, AllModels):
        return _models(context, state, request)
    raise InputError(f"study: unknown request {type(request).__name__}")


def cell_colours(cell: ShownCell, state: ExplorerState) -> np.ndarray:
    """``[N, 3]`` uint8 colours of a copy under the tab's display settings (the mask for predictions only)."""
    if cell.shows == "prediction" and state.show_mask:
        return mask_colors(cell.values, state.threshold, state.colormap)
    return heat_colors(cell.values, state.colormap)


# --------------------------------------------------------------------- the scene


def _texture(image: ImageData, boxes: BoxPair | None, size: int) -> np.ndarray:
    subject = boxes.subject if boxes is not None else None
    obj = boxes.object if boxes is not None else None
    return preview_image(image.image, subject, obj, max_size=size)


def _plane_size(image: ImageData, height: float, max_width: float) -> tuple[float, float]:
    width, pixels_high = image.size
    render_w = height * width / pixels_high
    if render_w > max_width:
        return max_width, max_width * pixels_high / width
    return render_w, height


@dataclass
class _CellNodes:
    cloud: viser.PointCloudHandle
    title: viser.LabelHandle
    caption: viser.LabelHandle
    thumb: viser.ImageHandle | None = None


class StudyScene:
    """The scene nodes of a study's grid, under ``/study``: a cloud, two labels and an optional thumbnail per copy."""

    def __init__(self, scene: viser.SceneApi, drawing: BoxDrawing | None = None):
        self.scene = scene
        self.drawing = drawing  # boxes can be drawn on the lead image, as on the main view's
        self.cells: list[_CellNodes] = []
        self.lead: viser.ImageHandle | None = None
        self.lead_label: viser.LabelHandle | None = None
        self.layout: GridLayout | None = None

    def clear(self) -> None:
        for nodes in self.cells:
            for handle in (nodes.cloud, nodes.title, nodes.caption, nodes.thumb):
                if handle is not None:
                    handle.remove()
        if self.lead is not None and self.drawing is not None:
            self.drawing.detach(self.lead)
        for handle in (self.lead, self.lead_label):
            if handle is not None:
                handle.remove()
        self.cells, self.lead, self.lead_label, self.layout = [], None, None, None

    def show(self, study: Study, colours: Sequence[np.ndarray], point_size: float, *, columns: int | None = None,
             new_images: bool = True) -> GridLayout:
        """Draw ``study`` (replacing what was drawn); ``new_images=False`` keeps the textures of the last draw."""
        layout = grid_layout(len(study.cells), columns=columns, thumbnails=study.thumbnails, lead=study.lead is not None)
        same_shape = (
            self.layout is not None and len(self.cells) == len(study.cells)
            and all(n.cloud.points.shape == c.points.shape for n, c in zip(self.cells, study.cells))
            and all((n.thumb is not None) == (c.image is not None) for n, c in zip(self.cells, study.cells))
            and (self.lead is not None) == (study.lead is not None)
        )
        if not same_shape:
            self.clear()
            new_images = True
        titles = fit_titles([c.title for c in study.cells], _TITLE_CHARS_WIDE if study.thumbnails else _TITLE_CHARS)
        for i, (cell, colour, title) in enumerate(zip(study.cells, colours, titles)):
            centre = layout.positions[i]
            title_at = tuple(centre + (0.0, 1.12, 0.0))
            caption_at = tuple(centre + (0.0, -1.08, 0.0))
            if same_shape:
                nodes = self.cells[i]
                nodes.cloud.points = cell.points
                nodes.cloud.colors = colour
                nodes.cloud.point_size = point_size
                nodes.cloud.position = tuple(centre)
                nodes.title.text, nodes.title.position = title, title_at
                nodes.caption.text, nodes.caption.position = cell.caption, caption_at
            else:
                base = f"{_STUDY_ROOT}/cell_{i:02d}"
                nodes = _CellNodes(
                    self.scene.add_point_cloud(f"{base}/cloud", cell.points, colour, point_size=point_size,
                                               point_shape="circle", position=tuple(centre)),
                    self.scene.add_label(f"{base}/title", title, position=title_at, anchor="bottom-center"),
                    self.scene.add_label(f"{base}/caption", cell.caption, position=caption_at, anchor="top-center"),
                )
                self.cells.append(nodes)
            if cell.image is not None:
                width, height = _plane_size(cell.image, layout.thumb_size[1], layout.thumb_size[0])
                at = tuple(centre + layout.thumb_offset)
                if nodes.thumb is None:
                    nodes.thumb = self.scene.add_image(
                        f"{_STUDY_ROOT}/cell_{i:02d}/thumb", _texture(cell.image, cell.boxes, 200), width, height,
                        wxyz=_PLANE_WXYZ, position=at, cast_shadow=False, receive_shadow=False,
                    )
                else:
                    if new_images:
                        nodes.thumb.image = _texture(cell.image, cell.boxes, 200)
                    nodes.thumb.render_width, nodes.thumb.render_height, nodes.thumb.position = width, height, at
        if study.lead is not None:
            name = lead_title(study.lead, _TITLE_CHARS)
            width, height = _plane_size(study.lead, _LEAD_HEIGHT, _LEAD_MAX_WIDTH)
            at = tuple(layout.lead)
            label_at = tuple(layout.lead + (0.0, height / 2.0 + 0.12, 0.0))
            if self.lead is None:
                self.lead = self.scene.add_image(
                    f"{_STUDY_ROOT}/lead", _texture(study.lead, study.lead_boxes, 512), width, height,
                    wxyz=_PLANE_WXYZ, position=at, cast_shadow=False, receive_shadow=False,
                )
                self.lead_label = self.scene.add_label(f"{_STUDY_ROOT}/lead_label", name, position=label_at,
                                                       anchor="bottom-center")
            else:
                if new_images:
                    self.lead.image = _texture(study.lead, study.lead_boxes, 512)
                self.lead.render_width, self.lead.render_height, self.lead.position = width, height, at
                self.lead_label.text, self.lead_label.position = name, label_at
            if self.drawing is not None:
                self.drawing.attach(self.lead, plane_pixel_mapping(at, (width, height), study.lead.size), depth=at[2])
        self.layout = layout
        return layout


def _main_nodes(session: ClientSession) -> list:
    """The main view's nodes (the boxes are children of the image plane)."""
    view = session.view
    return [view.image, view.prediction, view.compare, view.centres, view.centre, *view.labels.values()]


def camera_pose(layout: GridLayout, fov: float, aspect: float) -> tuple[np.ndarray, np.ndarray]:
    """``(position, look_at)`` of a camera on +z that sees the whole grid (vertical ``fov`` in radians)."""
    width, height = layout.size
    half = math.tan(fov / 2.0)
    distance = max(height / 2.0 / half, width / 2.0 / (half * max(aspect, 0.1))) * 1.05 + 1.0
    look_at = np.zeros(3)
    return np.array([0.0, 0.04 * distance, distance]), look_at


# --------------------------------------------------------------------- per-tab state


class StudyState:
    """One tab's study: the request, the computed study, and its drawing.

    Panels call :meth:`ask` or :meth:`close`; the session's worker calls
    :meth:`compute` and :meth:`redraw` (registered when made by :func:`study_state`).
    """

    def __init__(self, session: ClientSession):
        self.session = session
        self.scene = StudyScene(session.client.scene, box_drawing(session))
        self.lock = threading.Lock()
        self.request: StudyRequest | None = None
        self.study: Study | None = None
        self.version = 0  # bumped for every new study (or its removal)
        self.problem: str | None = None
        self.columns: int | None = None
        self.follow = True  # re-run the shown study when an input changes
        self.runs = 0  # studies computed (tests wait on it)
        self._drawn = 0
        self._framed: tuple[float, float] | None = None
        self._saved_camera: tuple | None = None
        self._main_hidden = False

    # -- asked by panels ---------------------------------------------------

    def ask(self, request: StudyRequest) -> None:
        """Compute and show ``request`` (in the worker)."""
        with self.lock:
            self.request = request
        self.session.changed("study")

    def close(self) -> None:
        """Back to the main view."""
        with self.lock:
            self.request = None
        self.session.changed("study")

    def set_columns(self, columns: int | None) -> None:
        with self.lock:
            self.columns = columns or None
        self.session.changed("layout")

    # -- in the worker -----------------------------------------------------

    def compute(self, changes: frozenset[str]) -> None:
        with self.lock:
            request = self.request
            wanted = "study" in changes or (self.follow and request is not None and bool(changes & INPUT_CHANGES))
        if not wanted:
            return
        if request is None:
            with self.lock:
                if self.study is not None:
                    self.study, self.problem = None, None
                    self.version += 1
            return
        try:
            study = run_study(request, self.session.context, self.session.state)
        except IagError as exc:
            with self.lock:
                self.problem = str(exc)
            if "study" in changes:
                self.session.notify("Study not run", str(exc), error=True)
            return
        log.info("%s: %d copies in %.0f ms", study.kind, len(study.cells), 1000 * study.seconds)
        with self.lock:
            if self.request is request:  # else a newer request came in meanwhile; its pass follows
                self.study, self.problem = study, None
                self.version += 1
                self.runs += 1

    def redraw(self, changes: frozenset[str]) -> None:
        state = self.session.state
        with self.lock:
            study, version, columns = self.study, self.version, self.columns
        if study is None:
            if self._main_hidden:
                self.scene.clear()
                self._show_main()
            return
        if not self._main_hidden:
            self._saved_camera = self._camera_now()
        if version != self._drawn or changes & {"display", "compare", "layout"}:
            colours = [cell_colours(cell, state) for cell in study.cells]
            layout = self.scene.show(study, colours, state.point_size, columns=columns, new_images=version != self._drawn)
            self._drawn = version
            if self._framed != layout.size:
                self._frame(layout)
        self._hide_main()

    # -- main view and camera ---------------------------------------------

    def _hide_main(self) -> None:
        # The main panels' redraws ran first in this pass and may have shown their nodes again.
        for node in _main_nodes(self.session):
            node.visible = False
        self._main_hidden = True

    def _show_main(self) -> None:
        view = self.session.view
        view.image.visible = True
        view.labels["image"].visible = True
        view.labels["prediction"].visible = True
        self._main_hidden = False
        self._framed = None
        if self._saved_camera is not None:
            self._move_camera(*self._saved_camera)
        # The other nodes' visibility is their panels' to decide.
        self.session.changed("grounding", "display", "compare", "selection")

    def _camera_now(self) -> tuple | None:
        try:
            camera = self.session.client.camera
            if camera.update_timestamp <= 0:
                return None
            return (np.asarray(camera.position), np.asarray(camera.look_at), np.asarray(camera.up_direction))
        except Exception:  # no camera reported yet (a tab that just opened)
            return None

    def _move_camera(self, position, look_at, up=None) -> None:
        try:
            camera = self.session.client.camera
            if up is not None:
                camera.up_direction = tuple(float(v) for v in up)
            camera.look_at = tuple(float(v) for v in look_at)
            camera.position = tuple(float(v) for v in position)
        except Exception:  # a closed tab
            log.debug("camera not moved", exc_info=True)

    def _frame(self, layout: GridLayout) -> None:
        fov, aspect = math.radians(50.0), 1.2
        try:
            camera = self.session.client.camera
            if camera.update_timestamp > 0:
                fov, aspect = float(camera.fov), camera.image_width / max(1, camera.image_height)
        except Exception:
            pass
        position, look_at = camera_pose(layout, fov, aspect)
        self._move_camera(position, look_at, (0.0, 1.0, 0.0))
        self._framed = layout.size


def study_state(session: ClientSession) -> StudyState:
    """The tab's :class:`StudyState`, made (and wired to the session's passes) on first use."""
    found = session.panel_data.get("studies")
    if found is None:
        found = StudyState(session)
        session.panel_data["studies"] = found
        session.on_compute(found.compute)
        session.on_redraw(found.redraw)
    return found


# --------------------------------------------------------------------- the tab's head


def follow_study_table(session: ClientSession, kind: str, show: Callable[[Study], None]) -> None:
    """Call ``show(study)`` on each redraw that brings a new study of ``kind``."""
    studies = study_state(session)
    shown_version = [-1]

    @session.on_redraw
    def _(changes: frozenset[str]) -> None:
        study, version = studies.study, studies.version
        if version == shown_version[0]:
            return
        shown_version[0] = version
        if study is not None and study.kind == kind:
            show(study)


class HandPicked:
    """The "chosen by hand" list of a study panel: items added one by one, shown in a markdown line.

    ``key(item)`` tells items apart (``None``: every addition counts) and
    ``name(item)`` labels one; names never hold a backtick (``safe_name``).
    """

    def __init__(self, session: ClientSession, listed: viser.GuiMarkdownHandle, noun: str,
                 name: Callable[[object], str], key: Callable[[object], object] | None = None) -> None:
        self.items: list = []
        self._session, self._listed, self._noun = session, listed, noun
        self._name, self._key = name, key
        self.show()

    def show(self) -> None:
        names = ", ".join(f"`{self._name(item)}`" for item in self.items)
        self._listed.content = f"{len(self.items)} chosen: {names}" if self.items else f"No {self._noun} chosen yet."

    def add(self, item) -> None:
        if self._key is not None and any(self._key(old) == self._key(item) for old in self.items):
            return
        if len(self.items) >= MAX_CELLS:
            self._session.notify("List full", f"at most {MAX_CELLS} {self._noun}s in a study")
            return
        self.items.append(item)
        self.show()

    def clear(self) -> None:
        self.items.clear()
        self.show()

    def wire(self, how: viser.GuiDropdownHandle, count: viser.GuiSliderHandle, clear: viser.GuiButtonHandle) -> None:
        """Clear on the clear button; the count slider is off while the set is chosen by hand."""
        clear.on_click(lambda event: self.clear())

        @how.on_update
        def _(event) -> None:
            if user_event(event):
                count.disabled = how.value == "chosen by hand"


def _status(studies: StudyState) -> str:
    study, problem = studies.study, studies.problem
    lines = []
    if study is None:
        lines.append("Showing the **main view**. Run a study below: its copies replace the main view in the scene.")
    else:
        model = f" · model `{study.model}`" if study.model else ""
        lines.append(
            f"Showing **{study.kind}**: {escape_markdown(study.title)}  \n"
            f"{len(study.cells)} copies · server **{format_seconds(study.seconds)}** "
            f"(grounding {format_seconds(study.ground_seconds)}){model}"
        )
    if problem:
        lines.append(f"**Not run:** {escape_markdown(problem)}")
    return "\n\n".join(lines)


def build_studies_panel(gui: viser.GuiApi, session: ClientSession) -> None:
    """What the scene shows, the grid's columns, following the inputs, and the way back to the main view."""
    studies = study_state(session)
    status = gui.add_markdown(_status(studies))
    back = gui.add_button("Back to the main view", icon=viser.Icon.ARROW_BACK_UP, disabled=True)
    with gui.add_folder("Grid", expand_by_default=False):
        columns = gui.add_slider("Columns", 0, 8, 1, 0, hint="copies per row; 0: automatic")
        follow = gui.add_checkbox("Follow the inputs", True, hint="re-run the study when the image, boxes, cloud or model change")

    @back.on_click
    def _(event) -> None:
        studies.close()

    @columns.on_update
    def _(event) -> None:
        studies.set_columns(int(columns.value))

    @follow.on_update
    def _(event) -> None:
        studies.follow = bool(follow.value)

    @session.on_redraw
    def _(changes: frozenset[str]) -> None:
        if not changes & ({"study", "layout"} | INPUT_CHANGES):
            return
        status.content = _status(studies)
        back.disabled = studies.study is None
