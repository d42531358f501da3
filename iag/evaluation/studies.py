"""The paper's analysis studies, repeatable on any data.

- :func:`one_image_many_clouds`: one interaction grounded on many clouds, of
  the same class and of others (Fig. 7). The image branch runs once per
  batch of clouds (once for up to ``Grounder.batch_size`` clouds), each
  cloud's point branch once.
- :func:`one_cloud_many_images`: one cloud grounded through many images
  (Fig. 8). The point branch runs once.
- :func:`robustness`: the heatmap under the corruptions of
  :mod:`iag.data.corrupt` (PointCloud-C's seven and our own four), with ground truth
  following the kept points (supplement C.8).
- :func:`compare_models`: several models' heatmaps for one pair (e.g. IAG
  against the Baseline).
- :func:`list_clouds`, :func:`same_class_clouds`, :func:`other_class_clouds`:
  choose clouds from a :class:`~iag.data.piad_dataset.PiadDataset` or a list of files.

Every study returns a list of :class:`StudyCell`, one per grounding, ready
for :mod:`iag.render` or the explorer. Clouds may be given as arrays
``[N, 3]``, files (read with :func:`iag.data.io.read_cloud_with_labels`, labels
kept for PIAD point files) or :class:`~iag.inference.PreparedCloud` (their
cached point encoding is reused, so a caller that keeps them pays for the
point branch once per cloud and session). Images are a
:class:`~iag.inference.PreparedImage`, or a PIL image / image file with
boxes (a :class:`~iag.data.io.BoxPair`, a box string or a LabelMe JSON).

Ground truth: labels ``[N]`` are used as they are; PIAD labels ``[N, 17]``
need the affordance whose column is the truth (``affordance=``, or the
image's PIAD file name ``Img_{Split}_{Object}_{affordance}_{n}``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple, Union

import numpy as np
import torch
from PIL import Image

from iag.constants import AFFORDANCE_INDEX, AFFORDANCES, OBJECTS
from iag.data.corrupt import CORRUPTIONS, DEFAULT_LEVELS, POINTCLOUD_C, Corrupted, corrupt, corruption_rng, labels_after
from iag.errors import FileFormatError, InputError
from iag.inference import Grounder, Grounding, PreparedCloud, PreparedImage
from iag.data.io import (
    BoxPair,
    LoadedCloud,
    PiadCloud,
    load_image,
    normalize_cloud,
    parse_box_string,
    read_cloud_with_labels,
    read_labelme_boxes,
)
from iag.evaluation.metrics import per_sample_metrics
from iag.data.piad_files import cloud_class_in_file, cloud_name_class, image_affordance
from iag.network.model import IAG

__all__ = [
    "StudyCell",
    "CloudEntry",
    "one_image_many_clouds",
    "one_cloud_many_images",
    "robustness",
    "compare_models",
    "model_name",
    "as_grounder",
    "image_affordance",
    "parse_affordance",
    "list_clouds",
    "same_class_clouds",
    "other_class_clouds",
]

log = logging.getLogger(__name__)

CloudInput = Union[np.ndarray, torch.Tensor, PreparedCloud, LoadedCloud, PiadCloud, str, Path]
BoxesInput = Union[BoxPair, str, Path, None]


class StudyCell(NamedTuple):
    """One grounding of a study: what a panel of a figure shows."""

    name: str  # what the cell shows: a cloud or image file's stem, "rotate 0.5", a model's name
    points: np.ndarray  # [N, 3] the cloud as grounded (as given; corrupted in robustness)
    heatmap: np.ndarray  # [N] float32 in (0, 1), one per point of ``points``
    affordance: str  # predicted top-1 affordance
    probability: float  # its softmax probability
    object_class: str | None  # the cloud's class when known (PIAD files, datasets)
    ground_truth: np.ndarray | None  # [N] float32 soft labels of the truth's affordance, when known
    metrics: dict[str, float] | None  # AUC, aIOU (percent, NaN without positives), SIM, MAE vs ground_truth
    grounding: Grounding  # the full result (logits, probabilities, similarity, top-k)
    point_index: np.ndarray | None = None  # [N] int64: original point of each point (robustness), else None

    @property
    def sim(self) -> float | None:
        """SIM against the ground truth, None without one."""
        return None if self.metrics is None else self.metrics["SIM"]


class CloudEntry(NamedTuple):
    """A cloud file and its object class (None when the file does not say)."""

    path: Path
    object_class: str | None


class _Cloud(NamedTuple):
    """A study's cloud input, read and checked."""

    name: str
    points: np.ndarray | None  # [N, 3] raw; None when only a PreparedCloud was given
    prepared: PreparedCloud | None
    labels: np.ndarray | None  # [N] or [N, 17]
    object_class: str | None


# --------------------------------------------------------------------- inputs


def as_grounder(grounder_or_model: Grounder | IAG) -> Grounder:
    """A :class:`~iag.inference.Grounder` for an IAG model (on the model's device), or the grounder itself."""
    if isinstance(grounder_or_model, Grounder):
        return grounder_or_model
    if isinstance(grounder_or_model, IAG):
        parameter = next(grounder_or_model.parameters(), None)
        device = parameter.device if parameter is not None else torch.device("cpu")
        return Grounder(grounder_or_model, device)
    raise InputError(f"grounder_or_model: expected an iag.inference.Grounder or an iag.IAG, got {type(grounder_or_model).__name__}")


def _read_boxes(boxes: BoxesInput, name: str) -> BoxPair:
    if isinstance(boxes, BoxPair):
        return boxes
    if isinstance(boxes, Path) or (isinstance(boxes, str) and (boxes.lower().endswith(".json") or Path(boxes).is_file())):
        return read_labelme_boxes(boxes)
    if isinstance(boxes, str):
        return parse_box_string(boxes)
    raise InputError(f"{name}: expected a BoxPair, a box string 'x1,y1,x2,y2[;x1,y1,x2,y2]' or a LabelMe JSON, got {type(boxes).__name__}")


def _prepare_image(grounder: Grounder, image: Any, boxes: BoxesInput, name: str = "image") -> tuple[PreparedImage, str | None]:
    """A prepared image and the affordance its PIAD file name states (if any)."""
    if isinstance(image, PreparedImage):
        if boxes is not None:
            raise InputError(f"{name}: a PreparedImage carries its boxes; pass boxes=None")
        return image, None
    affordance = None
    if isinstance(image, (str, Path)):
        affordance = image_affordance(image)
        image = load_image(image)
    if not isinstance(image, Image.Image):
        raise InputError(f"{name}: expected a PreparedImage, a PIL image or an image file, got {type(image).__name__}")
    if boxes is None:
        raise InputError(f"{name}: boxes are needed (a BoxPair, a box string or a LabelMe JSON)")
    return grounder.prepare_image(image, _read_boxes(boxes, f"{name} boxes"), name=f"{name} boxes"), affordance


def _read_cloud(cloud: CloudInput, index: int) -> _Cloud:
    default = f"cloud {index}"
    if isinstance(cloud, PreparedCloud):
        return _Cloud(default, cloud.points, cloud, None, None)
    if isinstance(cloud, PiadCloud):
        return _Cloud(cloud.shape_id or default, cloud.points, None, cloud.labels, cloud.object_class)
    if isinstance(cloud, LoadedCloud):
        return _Cloud(default, cloud.points, None, cloud.labels, cloud.object_class)
    if isinstance(cloud, (str, Path)):
        loaded = read_cloud_with_labels(cloud)
        return _Cloud(Path(cloud).stem, loaded.points, None, loaded.labels, loaded.object_class)
    if isinstance(cloud, torch.Tensor):
        cloud = cloud.detach().cpu().numpy()
    if isinstance(cloud, np.ndarray):
        if cloud.ndim != 2 or cloud.shape[1] != 3:
            raise InputError(f"clouds[{index}]: expected an array [N, 3], got {list(cloud.shape)}")
        return _Cloud(default, cloud, None, None, None)
    raise InputError(
        f"clouds[{index}]: expected an array [N, 3], a cloud file, a PreparedCloud or a PiadCloud, got {type(cloud).__name__}"
    )


def _truth(labels: Any, affordance: str | None, n: int, where: str, *, required: bool) -> np.ndarray | None:
    """``[n]`` ground truth from labels ``[n]`` or ``[n, 17]``; None when it cannot be known."""
    if labels is None:
        return None
    array = np.asarray(labels.detach().cpu().numpy() if isinstance(labels, torch.Tensor) else labels, dtype=np.float32)
    if array.shape == (n,):
        return array
    if array.shape == (n, len(AFFORDANCES)):
        if affordance is None:
            if required:
                raise InputError(f"{where}: labels [N, 17] need the affordance of the truth (pass affordance=)")
            return None
        return np.ascontiguousarray(array[:, AFFORDANCE_INDEX[affordance]])
    raise InputError(f"{where}: expected labels [{n}] or [{n}, {len(AFFORDANCES)}], got {list(array.shape)}")


def parse_affordance(affordance: str | int | None, name: str = "affordance") -> str | None:
    """An affordance name (any case) or index 0..16 as its name; None stays None."""
    if affordance is None:
        return None
    if isinstance(affordance, (int, np.integer)) and not isinstance(affordance, bool):
        if 0 <= affordance < len(AFFORDANCES):
            return AFFORDANCES[int(affordance)]
    elif isinstance(affordance, str) and affordance.lower() in AFFORDANCE_INDEX:
        return affordance.lower()
    raise InputError(f"{name}: {affordance!r}, expected one of {', '.join(AFFORDANCES)} or an index 0..16")


def _per_cell_labels(labels: Any, count: int, name: str) -> list[Any]:
    if labels is None:
        return [None] * count
    if isinstance(labels, (np.ndarray, torch.Tensor)):
        raise InputError(f"{name}: expected a sequence of {count} label arrays (one per cloud; None entries allowed)")
    labels = list(labels)
    if len(labels) != count:
        raise InputError(f"{name}: {len(labels)} label arrays for {count} clouds")
    return labels


def _metrics(heatmap: np.ndarray, truth: np.ndarray | None) -> dict[str, float] | None:
    if truth is None:
        return None
    values = per_sample_metrics(heatmap[None].astype(np.float64), truth[None].astype(np.float64))
    return {key: float(value[0]) for key, value in values.items()}


def _cell(name: str, points: np.ndarray, result: Grounding, object_class: str | None, truth: np.ndarray | None,
          point_index: np.ndarray | None = None) -> StudyCell:
    affordance, probability = result.top[0]
    return StudyCell(
        name=name,
        points=np.asarray(points, dtype=np.float32),
        heatmap=result.heatmap,
        affordance=affordance,
        probability=float(probability),
        object_class=object_class,
        ground_truth=truth,
        metrics=_metrics(result.heatmap, truth),
        grounding=result,
        point_index=point_index,
    )


def _names(names: Sequence[str] | None, defaults: list[str], what: str) -> list[str]:
    if names is None:
        return defaults
    names = [str(n) for n in names]
    if len(names) != len(defaults):
        raise InputError(f"names: {len(names)} names for {len(defaults)} {what}")
    return names


# --------------------------------------------------------------------- studies


def one_image_many_clouds(
    grounder_or_model: Grounder | IAG,
    image: Any,
    boxes: BoxesInput,
    clouds: Sequence[CloudInput],
    *,
    labels: Sequence[Any] | None = None,
    affordance: str | int | None = None,
    names: Sequence[str] | None = None,
) -> list[StudyCell]:
    """Ground one image (and its boxes) on each of ``clouds``.

    Args:
        grounder_or_model: a :class:`~iag.inference.Grounder` or an IAG model.
        image: a PreparedImage (then ``boxes=None``), a PIL image or an image file.
        boxes: a BoxPair, box string or LabelMe JSON in the image's pixels.
        clouds: arrays ``[N_i, 3]``, cloud files, PreparedClouds or PiadClouds.
        labels: optional ground truth per cloud (``[N_i]`` or ``[N_i, 17]``,
            None entries allowed); PIAD files bring their own.
        affordance: the truth's affordance for 17-column labels; by default
            the one in the image's PIAD file name.
        names: a name per cell; by default file stems or ``"cloud i"``.

    Returns:
        One :class:`StudyCell` per cloud, in order. The clouds are grounded
        ``grounder.batch_size`` at a time in one forward pass each, the image
        branch computed once per pass and each cloud's point branch once.
    """
    grounder = as_grounder(grounder_or_model)
    if isinstance(clouds, (np.ndarray, torch.Tensor, str, Path)):
        raise InputError("clouds: expected a sequence of clouds (wrap a single cloud in a list)")
    clouds = list(clouds)
    if not clouds:
        raise InputError("clouds: expected at least one cloud")
    prepared_image, named_affordance = _prepare_image(grounder, image, boxes)
    affordance = parse_affordance(affordance) or named_affordance
    given_labels = _per_cell_labels(labels, len(clouds), "labels")
    read = [_read_cloud(cloud, i) for i, cloud in enumerate(clouds)]
    prepared = [c.prepared if c.prepared is not None else grounder.prepare_cloud(c.points) for c in read]
    results = grounder.ground_many_clouds(prepared_image, prepared)
    cell_names = _names(names, [c.name for c in read], "clouds")
    cells = []
    for i, (cloud, ready, result) in enumerate(zip(read, prepared, results)):
        explicit = given_labels[i]
        truth = _truth(explicit if explicit is not None else cloud.labels, affordance, ready.num_points,
                       f"labels[{i}]", required=explicit is not None)
        cells.append(_cell(cell_names[i], ready.points, result, cloud.object_class, truth))
    return cells


def one_cloud_many_images(
    grounder_or_model: Grounder | IAG,
    cloud: CloudInput,
    images_with_boxes: Sequence[Any],
    *,
    labels: Any = None,
    affordances: Sequence[str | int | None] | None = None,
    names: Sequence[str] | None = None,
) -> list[StudyCell]:
    """Ground one cloud through each of several images.

    Args:
        grounder_or_model: a :class:`~iag.inference.Grounder` or an IAG model.
        cloud: an array ``[N, 3]``, a cloud file, a PreparedCloud or a PiadCloud.
        images_with_boxes: PreparedImages, or ``(image, boxes)`` pairs (a PIL
            image or image file, and a BoxPair, box string or LabelMe JSON).
        labels: the cloud's ground truth, ``[N]`` (one truth for every image)
            or ``[N, 17]`` (each image's affordance picks its column); a PIAD
            file brings its own.
        affordances: the truth's affordance per image; by default from the
            images' PIAD file names. With 17-column labels, an image whose
            affordance is unknown gets no ground truth.
        names: a name per cell; by default the image file stems or ``"image i"``.

    Returns:
        One :class:`StudyCell` per image, in order. The cloud is encoded once;
        the images go ``grounder.batch_size`` to a forward pass.
    """
    grounder = as_grounder(grounder_or_model)
    items = list(images_with_boxes)
    if not items:
        raise InputError("images_with_boxes: expected at least one image")
    if affordances is not None and len(affordances) != len(items):
        raise InputError(f"affordances: {len(affordances)} for {len(items)} images")
    prepared_images, truth_affordances, defaults = [], [], []
    for i, item in enumerate(items):
        if isinstance(item, PreparedImage):
            image, boxes = item, None
        elif isinstance(item, (tuple, list)) and len(item) == 2:
            image, boxes = item
        else:
            raise InputError(f"images_with_boxes[{i}]: expected a PreparedImage or an (image, boxes) pair, got {type(item).__name__}")
        ready, named = _prepare_image(grounder, image, boxes, name=f"images_with_boxes[{i}]")
        prepared_images.append(ready)
        given = parse_affordance(affordances[i], f"affordances[{i}]") if affordances is not None else None
        truth_affordances.append(given or named)
        defaults.append(Path(image).stem if isinstance(image, (str, Path)) else f"image {i}")
    source = _read_cloud(cloud, 0)
    ready_cloud = source.prepared if source.prepared is not None else grounder.prepare_cloud(source.points)
    results = grounder.ground_many(prepared_images, ready_cloud)
    cell_names = _names(names, defaults, "images")
    explicit = labels is not None
    cells = []
    for i, result in enumerate(results):
        truth = _truth(labels if explicit else source.labels, truth_affordances[i], ready_cloud.num_points,
                       "labels", required=False)
        cells.append(_cell(cell_names[i], ready_cloud.points, result, source.object_class, truth))
    return cells


def corrupt_in_own_frame(points, kind: str, level: float | None = None, rng: np.random.Generator | int | None = None) -> Corrupted:
    """:func:`corrupt` for a cloud in any frame (raw file or upload coordinates).

    PointCloud-C kinds run in the cloud's PIAD-normalised frame (the unit
    sphere their parameters are for) and the result is mapped back to the
    cloud's frame; our own kinds are scale-free and run as they are.
    """
    if kind not in POINTCLOUD_C:
        return corrupt(points, kind, level, rng)
    array = np.asarray(points.detach().cpu().numpy() if hasattr(points, "detach") else points, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3 or array.shape[0] == 0:
        raise InputError(f"corrupt: points must be [N, 3] with N >= 1, got {list(array.shape)}")
    _, centre, scale = normalize_cloud(array)
    moved, index = corrupt((array - centre) / scale, kind, level, rng)
    return Corrupted(moved * scale + centre, index)


def _levels(kinds: Sequence[str], levels: Any) -> list[tuple[str, float]]:
    """The (kind, level) conditions of a robustness study, in order."""
    kinds = [kinds] if isinstance(kinds, str) else list(kinds)
    for kind in kinds:
        if kind not in CORRUPTIONS:
            raise InputError(f"kinds: unknown corruption {kind!r}; expected some of {', '.join(CORRUPTIONS)}")
    conditions = []
    for kind in kinds:
        if levels is None:
            chosen: Any = DEFAULT_LEVELS[kind]
        elif isinstance(levels, Mapping):
            chosen = levels.get(kind, DEFAULT_LEVELS[kind])
        else:
            chosen = levels
        values = [chosen] if isinstance(chosen, (int, float, np.number)) else list(chosen)
        if not values:
            raise InputError(f"levels: no level for {kind}")
        for value in values:
            try:
                level = float(value)
            except (TypeError, ValueError):
                raise InputError(f"levels: {value!r} for {kind} is not a number") from None
            if not math.isfinite(level):
                raise InputError(f"levels: {value!r} for {kind} is not finite")
            conditions.append((kind, level))
    return conditions


def robustness(
    grounder_or_model: Grounder | IAG,
    image: Any,
    boxes: BoxesInput,
    cloud: CloudInput,
    kinds: Sequence[str] = CORRUPTIONS,
    levels: Any = None,
    *,
    labels: Any = None,
    affordance: str | int | None = None,
    seed: int = 0,
    include_clean: bool = True,
) -> list[StudyCell]:
    """The heatmap of one pair under each corruption of the cloud.

    Args:
        grounder_or_model, image, boxes: as in :func:`one_image_many_clouds`.
        cloud: an array ``[N, 3]``, a cloud file, a PreparedCloud or a PiadCloud.
        kinds: corruptions of :mod:`iag.data.corrupt` (PointCloud-C's seven at
            integer levels 0..4, and rotate_so3, partial, jitter_relative,
            dropout).
        levels: None (each kind's default level); a number or a list of
            numbers used for every kind; or a mapping ``kind -> level(s)``.
        labels: ground truth ``[N]`` or ``[N, 17]`` (a PIAD file brings its own).
        affordance: the truth's affordance for 17-column labels (default: the
            image's PIAD file name).
        seed: condition ``j`` corrupts with ``corruption_rng(seed, j)``, so a
            study is reproducible.
        include_clean: start with the uncorrupted cloud (named ``"clean"``).

    Returns:
        ``include_clean + len(conditions)`` cells named ``"KIND LEVEL"``; each
        cell's ``points`` are the corrupted points, ``point_index`` says which
        original point each is (``-1``: added), and ``ground_truth`` is the
        truth at those points (:func:`iag.data.corrupt.labels_after`: 0 at added
        points). The network sees each cloud resampled to 2048 points, as any
        cloud of another size; the heatmap is spread back to every point.
    """
    grounder = as_grounder(grounder_or_model)
    conditions = _levels(kinds, levels)
    prepared_image, named_affordance = _prepare_image(grounder, image, boxes)
    affordance = parse_affordance(affordance) or named_affordance
    source = _read_cloud(cloud, 0)
    points = np.asarray(source.points, dtype=np.float64)
    truth = _truth(labels if labels is not None else source.labels, affordance, len(points), "labels",
                   required=labels is not None)

    variants: list[tuple[str, np.ndarray, np.ndarray]] = []
    if include_clean:
        variants.append(("clean", points, np.arange(len(points), dtype=np.int64)))
    for j, (kind, level) in enumerate(conditions):
        corrupted, index = corrupt_in_own_frame(points, kind, level, corruption_rng(seed, j))
        variants.append((f"{kind} {level:g}", corrupted, index))
    prepared = []
    for name, corrupted, _ in variants:
        if name == "clean" and source.prepared is not None:
            prepared.append(source.prepared)
        else:
            prepared.append(grounder.prepare_cloud(corrupted.astype(np.float32)))
    results = grounder.ground_many_clouds(prepared_image, prepared)
    cells = []
    for (name, corrupted, index), result in zip(variants, results):
        cell_truth = None if truth is None else np.ascontiguousarray(labels_after(truth, index))
        cells.append(_cell(name, corrupted, result, source.object_class, cell_truth, point_index=index))
    return cells


def model_name(model: IAG) -> str:
    """A short name of a model's variant: ``IAG``, ``Baseline``, ``IAG w/o JRA``, ``IAG w/o ARM``."""
    config = model.config
    if config.use_jra and config.use_arm:
        return "IAG"
    if not config.use_jra and not config.use_arm:
        return "Baseline"
    return "IAG w/o JRA" if not config.use_jra else "IAG w/o ARM"


def compare_models(
    models: Sequence[Grounder | IAG] | Mapping[str, Grounder | IAG],
    image: Any,
    boxes: BoxesInput,
    cloud: CloudInput,
    labels: Any = None,
    *,
    affordance: str | int | None = None,
) -> list[StudyCell]:
    """Each model's heatmap for the same image and cloud.

    Args:
        models: grounders or IAG models, or a mapping ``name -> model``
            (by default each is named by :func:`model_name`, numbered when
            names repeat).
        image, boxes, cloud, labels, affordance: as in :func:`robustness`.

    Returns:
        One cell per model, in order.
    """
    if isinstance(models, Mapping):
        named = [(str(k), v) for k, v in models.items()]
    else:
        named = [(None, m) for m in models]
    if not named:
        raise InputError("models: expected at least one model")
    grounders = [(name, as_grounder(model)) for name, model in named]
    defaults = [model_name(g.model) for _, g in grounders]
    names = []
    for (name, _), default in zip(grounders, defaults):
        if name is None and defaults.count(default) > 1:
            name = f"{default} {sum(1 for n in names if n.startswith(default)) + 1}"
        names.append(name or default)
    source = _read_cloud(cloud, 0)
    if source.prepared is not None and len(grounders) > 1:
        # A PreparedCloud belongs to one model; the others encode the raw points.
        source = source._replace(prepared=None)
    cells = []
    for name, (_, grounder) in zip(names, grounders):
        prepared_image, named_affordance = _prepare_image(grounder, image, boxes)
        wanted = parse_affordance(affordance) or named_affordance
        ready = source.prepared if source.prepared is not None else grounder.prepare_cloud(source.points)
        result = grounder.ground(prepared_image, ready)
        truth = _truth(labels if labels is not None else source.labels, wanted, ready.num_points, "labels",
                       required=labels is not None)
        cells.append(_cell(name, ready.points, result, source.object_class, truth))
    return cells


# --------------------------------------------------------------------- choosing clouds


def _class_of_file(path: Path) -> str | None:
    """The object class a cloud file states: its PIAD name, else its first line's CLASS token."""
    named = cloud_name_class(path)
    if named is not None or path.suffix.lower() != ".txt":
        return named
    try:
        return cloud_class_in_file(path)
    except OSError as exc:
        raise FileFormatError(path, f"cannot be read ({exc.strerror or exc})") from None


def list_clouds(source: Any) -> list[CloudEntry]:
    """The clouds of a :class:`~iag.data.piad_dataset.PiadDataset` or a list of files, with their classes, sorted by path.

    A file's class comes from its PIAD name (``Point_Test_Bag_1.txt``) or,
    for a ``.txt`` point file, its first line; otherwise it is None. A
    dataset gives the clouds of its split (test: the paired clouds; train:
    the pool).
    """
    from iag.data.piad_dataset import PiadDataset

    if isinstance(source, PiadDataset):
        # The dataset parsed and checked every cloud of its split when built.
        clouds = source._clouds  # noqa: SLF001
        return sorted((CloudEntry(Path(p), c.object_class) for p, c in clouds.items()), key=lambda e: str(e.path))
    if isinstance(source, (str, Path)):
        raise InputError("source: expected a PiadDataset or a list of cloud files, got a single path")
    entries = []
    for item in source:
        path = Path(item)
        if not path.is_file():
            raise FileFormatError(path, "no such cloud file")
        entries.append(CloudEntry(path, _class_of_file(path)))
    return sorted(entries, key=lambda e: str(e.path))


def _pick(entries: list[CloudEntry], count: int | None, seed: int) -> list[CloudEntry]:
    if count is None or count >= len(entries):
        return entries
    if count < 0:
        raise InputError(f"count: expected >= 0, got {count}")
    chosen = np.random.default_rng(seed).choice(len(entries), size=count, replace=False)
    return [entries[i] for i in sorted(chosen)]


def _excluded(exclude: Sequence[str | Path]) -> set[Path]:
    return {Path(p).resolve() for p in exclude}


def same_class_clouds(
    source: Any, object_class: str, *, count: int | None = None, exclude: Sequence[str | Path] = (), seed: int = 0
) -> list[Path]:
    """Clouds of ``object_class`` from a dataset or file list (Fig. 7a).

    ``count`` picks that many at random (seeded, kept in path order);
    ``exclude`` leaves files out (e.g. the image's own test cloud).
    """
    if object_class not in OBJECTS:
        raise InputError(f"object_class: {object_class!r}, expected one of {', '.join(OBJECTS)}")
    skip = _excluded(exclude)
    entries = [e for e in list_clouds(source) if e.object_class == object_class and e.path.resolve() not in skip]
    return [e.path for e in _pick(entries, count, seed)]


def other_class_clouds(
    source: Any, object_class: str, *, count: int | None = None, exclude: Sequence[str | Path] = (), seed: int = 0
) -> list[Path]:
    """Clouds of every class but ``object_class`` (Fig. 7b, c).

    With ``count``, the classes take turns (one cloud of each class before a
    second of any), so the choice spans as many classes as it can; the
    clouds within a class are drawn at random with ``seed``.
    """
    if object_class not in OBJECTS:
        raise InputError(f"object_class: {object_class!r}, expected one of {', '.join(OBJECTS)}")
    skip = _excluded(exclude)
    entries = [
        e for e in list_clouds(source)
        if e.object_class is not None and e.object_class != object_class and e.path.resolve() not in skip
    ]
    if count is None or count >= len(entries):
        return [e.path for e in entries]
    if count < 0:
        raise InputError(f"count: expected >= 0, got {count}")
    rng = np.random.default_rng(seed)
    by_class: dict[str, list[CloudEntry]] = {}
    for entry in entries:
        by_class.setdefault(entry.object_class, []).append(entry)
    queues = {name: [group[i] for i in rng.permutation(len(group))] for name, group in by_class.items()}
    order = [name for name in OBJECTS if name in queues]
    chosen: list[CloudEntry] = []
    while len(chosen) < count:
        for name in order:
            if queues[name] and len(chosen) < count:
                chosen.append(queues[name].pop(0))
    return [e.path for e in sorted(chosen, key=lambda e: str(e.path))]
