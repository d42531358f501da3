"""Running a study: the groundings of one request on the shared models, and the colours of its copies.
"""

from __future__ import annotations

import time

import numpy as np

from iag.constants import AFFORDANCE_INDEX
from iag.data.corrupt import CORRUPTIONS
from iag.errors import InputError
from iag.inference import PreparedImage
from iag.data.io import BoxPair
from iag.evaluation.studies import StudyCell, model_name, one_cloud_many_images, one_image_many_clouds, robustness

from explorer.catalog import CloudItem
from explorer.colors import heat_colors, mask_colors
from explorer.context import ExplorerContext
from explorer.inputs import CloudData, ImageData
from explorer.state import IMAGE_AFFORDANCE, ExplorerState
from explorer.studies.requests import AllModels, Corruptions, ManyClouds, ManyImages, ShownCell, Study, StudyRequest
from explorer.studies.layout import MAX_CELLS


def prepare_image(context: ExplorerContext, image: ImageData, boxes: BoxPair | None = None) -> PreparedImage:
    """The network inputs of ``image`` with ``boxes`` (default: its own, else the whole image as the object box)."""
    if boxes is None:
        width, height = image.size
        boxes = image.boxes or BoxPair(object=(0.0, 0.0, float(width), float(height)))
    return context.prepare_image(image, boxes, name=f"boxes of {image.name}")


def _has_truth(labels: np.ndarray | None, affordance: str | None) -> bool:
    """True when ``labels [N, 17]`` mark some point for ``affordance`` (PIAD clouds of other classes do not)."""
    return labels is not None and affordance is not None and float(labels[:, AFFORDANCE_INDEX[affordance]].max()) > 0.0


def _truth_affordance(state: ExplorerState, image: ImageData | None) -> str | None:
    """The ground-truth column of a study: the one chosen on the Heatmap tab, else the image's affordance (for the
    tab's own photo, the one its file name gives or the user named)."""
    if state.gt_column != IMAGE_AFFORDANCE:
        return state.gt_column
    if image is not None and image is state.image:
        return state.photo_affordance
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


def _need_image(context: ExplorerContext, image: ImageData | None, boxes: BoxPair | None) -> PreparedImage:
    if image is None:
        raise InputError("no image: choose a dataset image or upload one (Input tab)")
    if boxes is None:
        raise InputError("no object box: draw one on the image (Boxes tab)")
    return prepare_image(context, image, boxes)


def _need_cloud(cloud: CloudData | None) -> CloudData:
    if cloud is None:
        raise InputError("no point cloud: choose a dataset cloud or upload one (Input tab)")
    return cloud


def _many_clouds(context: ExplorerContext, state: ExplorerState, request: ManyClouds) -> Study:
    started = time.perf_counter()
    model, image, boxes, _ = _current(state)
    prepared_image = _need_image(context, image, boxes)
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
    prepared_images = [prepare_image(context, image, boxes) for image, boxes in items]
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
    prepared_image = _need_image(context, image, boxes)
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
    prepared_image = _need_image(context, image, boxes)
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
