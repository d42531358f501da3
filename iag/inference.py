"""Raw image + boxes + any cloud -> an affordance heatmap on every original point.

The narrow interface the command line, the explorer and the studies use::

    grounder = Grounder(iag.load_model(path), device="cpu")
    cloud = grounder.prepare_cloud(iag.data.io.read_cloud("chair.ply"))   # encoded once
    image = grounder.prepare_image(iag.data.io.load_image("sit.jpg"), "30,80,400,600")
    result = grounder.ground(image, cloud)
    result.heatmap        # [N] for every point of the file, in file order
    result.top            # (("sit", 0.71), ("lay", 0.12), ("support", 0.05))
    result.top_for("Chair")   # (("sit", 0.85), ("move", 0.15)): among what a chair affords

Preprocessing follows the published test pipeline (see :mod:`iag.data.io`): the
image is resized to 224x224 and ImageNet-normalised; boxes are checked
against the image and scaled to 224-pixel coordinates; the cloud is
resampled to 2048 points when it has another size (farthest point sampling
from point 0, or cyclic repeats for smaller clouds), PIAD-normalised (mean
point at the origin, farthest point at distance 1) over those network
points, and the heatmap is spread back to every original point by 3-NN
inverse-distance interpolation, exact on the points the network saw.
"""

from __future__ import annotations

import dataclasses
import threading
import weakref
from concurrent.futures import Future
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
from PIL import Image
from torch import Tensor

from iag.affordances import rank_in_object
from iag.constants import AFFORDANCES, BODY_FEATURES, IMAGE_SIZE, NUM_POINTS, OBJECTS
from iag.errors import InputError
from iag.data.io import (
    BoxPair,
    SpreadWeights,
    boxes_to_network,
    check_boxes,
    check_cloud,
    image_to_tensor,
    normalize_cloud,
    parse_box_string,
    resample_cloud,
    spread_to_points,
    spread_weights,
    tensor_to_pixels,
)
from iag.data.keypoints import NO_KEYPOINTS, BodyReading, KeypointFile, Keypoints, body_feature
from iag.network.model import IAG, ImageEncoding, PointEncoding, photo_crop
from iag.network.image_encoder import OBJECT_ROI_PAD_CELLS

__all__ = ["Grounder", "PreparedImage", "PreparedCloud", "Grounding", "Keypoints", "KeypointFile", "image_tensor",
           "object_regions", "photo_crop_pixels", "FEATURE_GRID", "UNSURE_OBJECT", "GREY"]

FEATURE_GRID = 7  # side of the backbone's feature map for a 224-pixel image (stride 32)
# Below this probability for its first class, an object gate is unsure what the object is (Grounding.object_unsure).
UNSURE_OBJECT = 0.5

GREY = (128, 128, 128)
"""The flat grey that :meth:`Grounder.without_photo` puts in place of a photo."""


class PreparedImage(NamedTuple):
    """An image and its boxes, ready for the network (tensors on the CPU)."""

    tensor: Tensor  # [3, 224, 224] ImageNet-normalised
    sub_box: Tensor  # [4] x1, y1, x2, y2 in 224-pixel coordinates, zeros when absent
    obj_box: Tensor  # [4]
    boxes: BoxPair  # the checked boxes in the image's own pixels
    image_size: tuple[int, int]  # (width, height) of the original image
    # The pose and hand keypoints read from the image (a model with IAGConfig.body_cue only; None: not read), or
    # a Future of them (still being read; grounding waits for it after the image trunk).
    keypoints: Keypoints | Future | None = None

    @property
    def aspect(self) -> float:
        """Width / height of the original image (the photo's proportions, which the 224x224 tensor lost)."""
        return self.image_size[0] / self.image_size[1]

    @property
    def object_regions(self) -> np.ndarray:
        """``[16, 4]`` the image regions the columns of phi stand for (see :func:`object_regions`)."""
        return object_regions(self.boxes.object, self.image_size)


def image_tensor(image: Image.Image) -> Tensor:
    """The network's input ``[3, 224, 224]`` of an RGB image (see :func:`iag.data.io.image_to_tensor`).

    Made once per image, it can be paired with any boxes by
    :meth:`Grounder.prepare_tensor`.
    """
    return image_to_tensor(image)


def photo_crop_pixels(image: PreparedImage) -> np.ndarray:
    """``[224, 224, 3]`` uint8: what the photo's class reading (``IAGConfig.photo_object``) sees of ``image``, the
    square about its object box in the photo's own proportions (:func:`iag.network.model.photo_crop`), as pixels."""
    if not isinstance(image, PreparedImage):
        raise InputError(f"image: expected a PreparedImage from Grounder.prepare_image, got {type(image).__name__}")
    with torch.inference_mode():
        crop = photo_crop(image.tensor[None], image.obj_box[None], torch.tensor([image.aspect], dtype=torch.float32))
    return tensor_to_pixels(crop[0])


def object_regions(object_box: Sequence[float], image_size: tuple[int, int]) -> np.ndarray:
    """``[16, 4]`` the 4x4 ROI-Align bins of the object box, ``x1, y1, x2, y2`` in image pixels.

    Row ``r * 4 + c`` is the bin in row ``r`` (top to bottom) and column ``c``
    (left to right): column ``r * 4 + c`` of the similarity phi. The ROI
    includes the network's half-cell widening on the right
    (:data:`iag.network.image_encoder.OBJECT_ROI_PAD_CELLS` of a feature cell), clipped to the image.
    """
    width, height = image_size
    x1, y1, x2, y2 = (float(v) for v in object_box)
    pad_network_px = OBJECT_ROI_PAD_CELLS * IMAGE_SIZE / FEATURE_GRID
    x2 = min(x2 + pad_network_px * width / IMAGE_SIZE, float(width))
    xs = np.linspace(x1, x2, 5)
    ys = np.linspace(y1, y2, 5)
    regions = np.empty((16, 4), dtype=np.float64)
    for r in range(4):
        for c in range(4):
            regions[r * 4 + c] = (xs[c], ys[r], xs[c + 1], ys[r + 1])
    return regions


@dataclass(frozen=True)
class PreparedCloud:
    """A cloud resampled, normalised and encoded once, to ground any number of images on.

    ``points`` is the cloud as given; ``index`` picks the ``n`` network
    points from it (``sampled = points[index]``); ``centre`` and ``scale`` are
    the PIAD normalisation of those network points
    (``normalised = (points - centre) / scale``).
    """

    points: np.ndarray  # [N, 3] float32, as given
    index: np.ndarray  # [n] int64, the network's points among them
    centre: np.ndarray  # [3] float64
    scale: float
    network_points: Tensor  # [1, 3, n] normalised, on the grounder's device
    encoding: PointEncoding  # model.encode_points(network_points), batch 1
    spread: SpreadWeights | None  # None when the network saw exactly the given points

    @property
    def num_points(self) -> int:
        return int(self.points.shape[0])

    @property
    def sa3_centres(self) -> np.ndarray:
        """``[64, 3]`` float32 the centres of the deepest set-abstraction level (the rows of phi),
        in the network's normalised coordinates (those of :attr:`normalised`)."""
        return self.encoding.levels[2][0][0].detach().cpu().numpy().astype(np.float32)

    @property
    def num_centres(self) -> int:
        """How many sa3 centres (rows of phi) the encoding has."""
        return int(self.encoding.levels[2][0].shape[1])

    @property
    def normalised(self) -> np.ndarray:
        """``[N, 3]`` every given point in the network's normalised coordinates."""
        return ((self.points - self.centre) / self.scale).astype(np.float32)


class Grounding(NamedTuple):
    """What grounding one image on one cloud gives, as numpy arrays."""

    heatmap: np.ndarray  # [N] float32 in (0, 1), for every given point, in the given order
    network_heatmap: np.ndarray  # [n] float32, on the network's points (points[index])
    logits: np.ndarray  # [17] float32, in AFFORDANCES order
    probabilities: np.ndarray  # [17] float32, softmax of the logits
    similarity: np.ndarray  # [64, 16] float32, JRA cross-similarity phi before either softmax
    top: tuple[tuple[str, float], ...]  # the top_k affordances as (name, probability), best first
    # With an object gate (IAGConfig.object_gate): the top_k object classes the object head reads in the
    # cloud, as (name, probability), best first; the affordance probabilities are already gated by them.
    object_classes: tuple[tuple[str, float], ...] = ()
    # With an object gate: [17] float32, the softmax of the affordance head's own logits, before the gate.
    head_probabilities: np.ndarray | None = None
    # When the photo names the class too (IAGConfig.photo_object), object_classes is the gate's reading of
    # both; these are the object head's alone (the cloud) and the photo's alone (its object box).
    cloud_classes: tuple[tuple[str, float], ...] = ()
    photo_classes: tuple[tuple[str, float], ...] = ()
    # With a body cue (IAGConfig.body_cue) and a body found in the photo: [17] float32, the softmax of the body
    # head's own logits, and the weight the answer gives them (None: no cue, or no body found).
    body_probabilities: np.ndarray | None = None
    body_weight: float = 0.0

    def top_for(self, object_class: str, k: int | None = None) -> tuple[tuple[str, float], ...]:
        """``object_class``'s affordances as (name, probability), best first, renormalised over them
        (:func:`iag.affordances.rank_in_object`); :attr:`top` is the network's own ranking of all 17.

        With an object gate this is the gated answer given the class: the affordance head's own
        probabilities (:attr:`head_probabilities`) renormalised over the class's affordances, whatever
        class the object head reads in the cloud.
        """
        probabilities = self.probabilities if self.head_probabilities is None else self.head_probabilities
        if self.body_probabilities is not None:
            # Within one class the answer is the head's times the body's to the body weight, renormalised.
            probabilities = probabilities * np.power(np.maximum(self.body_probabilities, 1e-12), self.body_weight)
        return rank_in_object(probabilities, object_class, k)

    def body_top(self, object_class: str | None = None, k: int | None = None) -> tuple[tuple[str, float], ...]:
        """What the body in the photo says alone (IAGConfig.body_cue): ``object_class``'s affordances (default: the
        class the gate reads first) as (name, probability) from the body head, best first; () where no person or
        hand was found, or the model has no body cue."""
        if self.body_probabilities is None:
            return ()
        object_class = object_class or (self.object_classes[0][0] if self.object_classes else None)
        return () if object_class is None else rank_in_object(self.body_probabilities, object_class, k)

    @property
    def object_unsure(self) -> bool:
        """An object gate read the class at below :data:`UNSURE_OBJECT`: the affordances are then spread over
        several classes' and the top-1 is as unsure; naming the class (:meth:`top_for`) answers for it."""
        return bool(self.object_classes) and self.object_classes[0][1] < UNSURE_OBJECT


class Grounder:
    """Ground images on point clouds with one IAG model.

    Args:
        model: an :class:`~iag.network.model.IAG`, e.g. from :func:`iag.load_model`.
            It is moved to ``device`` and put in eval mode.
        device: where the network runs; the caller chooses, ``"cpu"`` always works.
        top_k: how many affordances :attr:`Grounding.top` lists.
        batch_size: most pairs per forward pass in :meth:`ground_many` and
            :meth:`ground_many_clouds`.

        feature_cache: how many images' trunk feature maps to keep (0: none).
            They are keyed by the :attr:`PreparedImage.tensor` object, so
            images prepared from the same tensor (:meth:`prepare_tensor`, new
            boxes on the same picture) share one; changing the tensor's values
            in place is not noticed.

    Every forward runs under :func:`torch.inference_mode`. A
    :class:`PreparedCloud` is tied to this grounder's model and device.
    """

    def __init__(self, model: IAG, device: str | torch.device = "cpu", *, top_k: int = 3, batch_size: int = 16,
                 feature_cache: int = 8):
        if not isinstance(model, IAG):
            raise InputError(f"model: expected an iag.IAG, got {type(model).__name__}")
        if not 1 <= top_k <= len(AFFORDANCES):
            raise InputError(f"top_k: expected 1..{len(AFFORDANCES)}, got {top_k}")
        if batch_size < 1:
            raise InputError(f"batch_size: expected a positive int, got {batch_size}")
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.top_k = top_k
        self.batch_size = batch_size
        self.num_points = NUM_POINTS
        # The image trunk's feature map of the last few image tensors: a new box on the same
        # image runs only ROI-Align onward.
        self._features = _TensorCache(feature_cache)
        # With photo_object: the photo's class reading of the last few (image tensor, object box, photo's aspect).
        self._photos = _TensorCache(4 * max(0, int(feature_cache)))
        # One grey tensor for every image the photo is hidden from, so its trunk features are cached once.
        self._grey = image_to_tensor(Image.new("RGB", (IMAGE_SIZE, IMAGE_SIZE), GREY))
        self._body = BodyReading("photos")

    # -- preparation ---------------------------------------------------------

    def prepare_image(self, image: Image.Image, boxes: BoxPair | str, *, name: str = "boxes") -> PreparedImage:
        """Check ``boxes`` against ``image`` and build the network inputs.

        Args:
            image: an RGB PIL image (see :func:`iag.data.io.load_image`).
            boxes: a :class:`~iag.data.io.BoxPair` in the image's pixels, or a box
                string ``x1,y1,x2,y2[;x1,y1,x2,y2]`` (object, then subject).
            name: how error messages name the boxes.
        """
        if not isinstance(image, Image.Image):
            raise InputError(f"image: expected a PIL image, got {type(image).__name__}")
        return self.prepare_tensor(image_to_tensor(image), (int(image.width), int(image.height)), boxes, name=name,
                                   keypoints=self.read_keypoints(image))

    @property
    def body_problem(self) -> str | None:
        """Why this grounder reads photos without the body, when its model has a body cue and it cannot."""
        return self._body.problem

    def read_keypoints(self, image: Image.Image) -> Keypoints | None:
        """The pose and hand keypoints of ``image`` when this grounder's model has a body cue (else None).

        Where the keypoint models cannot run (``mediapipe`` missing or damaged) this returns None, logs why
        once and keeps it in :attr:`body_problem`: the photo is then grounded without the body.
        """
        if self.model.body_head is None:
            return None
        return self._body.read(image)

    @staticmethod
    def prepare_tensor(
        tensor: Tensor, image_size: tuple[int, int], boxes: BoxPair | str, *, name: str = "boxes",
        keypoints: Keypoints | None = None,
    ) -> PreparedImage:
        """As :meth:`prepare_image`, for an image whose network tensor was made already.

        Args:
            tensor: ``[3, 224, 224]`` from :func:`image_tensor` of the image.
            image_size: ``(width, height)`` of the original image, which ``boxes`` refer to.
            boxes / name: as for :meth:`prepare_image`.
            keypoints: the image's keypoints (:meth:`read_keypoints`), or a :class:`concurrent.futures.Future`
                of them, for a model with a body cue.

        Needs no model, so the class can call it (``Grounder.prepare_tensor(...)``).
        """
        if not isinstance(tensor, Tensor) or tuple(tensor.shape) != (3, IMAGE_SIZE, IMAGE_SIZE):
            shape = list(tensor.shape) if isinstance(tensor, Tensor) else type(tensor).__name__
            raise InputError(f"tensor: expected an image tensor of shape [3, {IMAGE_SIZE}, {IMAGE_SIZE}], got {shape}")
        if isinstance(boxes, str):
            boxes = parse_box_string(boxes)
        if not isinstance(boxes, BoxPair):
            raise InputError(f"{name}: expected a BoxPair or a box string, got {type(boxes).__name__}")
        size = (int(image_size[0]), int(image_size[1]))
        checked = check_boxes(boxes, size, name)
        sub, obj = boxes_to_network(checked, size)
        if keypoints is not None and not isinstance(keypoints, (Keypoints, Future)):
            raise InputError(f"keypoints: expected Keypoints from Grounder.read_keypoints (or a Future of them), "
                             f"got {type(keypoints).__name__}")
        return PreparedImage(tensor, sub, obj, checked, size, keypoints)

    def prepare_cloud(self, points: np.ndarray) -> PreparedCloud:
        """Resample, normalise and encode a cloud ``[N, 3]`` (raw coordinates, N >= 3).

        The encoding of the point branch is computed here once and reused by
        every :meth:`ground` on this cloud.
        """
        raw = np.ascontiguousarray(check_cloud(points), dtype=np.float32)
        sampled, index = resample_cloud(raw, self.num_points)
        # PIAD normalisation of the points the network sees, as for its training clouds.
        network, centre, scale = normalize_cloud(sampled)
        identity = raw.shape[0] == self.num_points and np.array_equal(index, np.arange(self.num_points))
        spread = None
        if not identity:
            spread = spread_weights(network, ((raw - centre) / scale).astype(np.float32))
        tensor = torch.from_numpy(np.ascontiguousarray(network.T))[None].to(self.device)
        with torch.inference_mode():
            encoding = self.model.encode_points(tensor)
        return PreparedCloud(raw, index, centre, scale, tensor, encoding, spread)

    def without_photo(self, image: PreparedImage) -> PreparedImage:
        """``image``'s boxes (and size) on a flat grey picture (:data:`GREY`).

        Grounding it shows what the cloud and the boxes give alone: beside the
        photo's own grounding, whether the photo decided.
        """
        if not isinstance(image, PreparedImage):
            raise InputError(f"image: expected a PreparedImage, got {type(image).__name__}")
        return image._replace(tensor=self._grey, keypoints=None if image.keypoints is None else NO_KEYPOINTS)

    # -- grounding -----------------------------------------------------------

    def ground(self, image: PreparedImage, cloud: PreparedCloud) -> Grounding:
        """Ground one image on one cloud."""
        return self.ground_many([image], cloud)[0]

    def ground_many(self, images: Sequence[PreparedImage], cloud: PreparedCloud) -> list[Grounding]:
        """Ground several images on one cloud, ``batch_size`` images per forward pass."""
        self._check_cloud(cloud)
        results: list[Grounding] = []
        for start in range(0, len(images), self.batch_size):
            batch = list(images[start : start + self.batch_size])
            with torch.inference_mode():
                out = self.model(self._encode_images(batch), cloud.encoding, None, None)
            results.extend(self._results(out, [cloud] * len(batch)))
        return results

    def ground_many_clouds(self, image: PreparedImage, clouds: Sequence[PreparedCloud]) -> list[Grounding]:
        """Ground one image on several clouds, ``batch_size`` clouds per forward pass.

        The clouds' cached encodings are joined along the batch, so the point
        branch is not run again.
        """
        for cloud in clouds:
            self._check_cloud(cloud)
        results: list[Grounding] = []
        for start in range(0, len(clouds), self.batch_size):
            batch = list(clouds[start : start + self.batch_size])
            with torch.inference_mode():
                encoding = _cat_encodings([c.encoding for c in batch])
                out = self.model(self._encode_images([image]), encoding, None, None)
            results.extend(self._results(out, batch))
        return results

    # -- helpers -------------------------------------------------------------

    def _check_cloud(self, cloud: PreparedCloud) -> None:
        if not isinstance(cloud, PreparedCloud):
            raise InputError(f"cloud: expected a PreparedCloud from Grounder.prepare_cloud, got {type(cloud).__name__}")
        if cloud.network_points.device.type != self.device.type:
            raise InputError(f"cloud: prepared on {cloud.network_points.device}, this grounder runs on {self.device}")

    def _encode_images(self, images: Sequence[PreparedImage]) -> ImageEncoding:
        """The region features of ``images``; trunk feature maps come from the cache where they can,
        and only the images without one are stacked and run through the trunk."""
        if not images:
            raise InputError("images: expected at least one prepared image")
        for image in images:
            if not isinstance(image, PreparedImage):
                raise InputError(f"image: expected a PreparedImage from Grounder.prepare_image, got {type(image).__name__}")
        maps = _cached_rows(self._features, images, lambda image: (), lambda batch: self.model.image_feature_map(
            torch.stack([i.tensor for i in batch]).to(self.device)))
        sub = torch.stack([i.sub_box for i in images]).to(self.device)
        obj = torch.stack([i.obj_box for i in images]).to(self.device)
        photo = None
        if self.model.config.photo_object:
            photo = torch.cat(_cached_rows(
                self._photos, images, lambda image: (*(float(v) for v in image.obj_box), image.aspect),
                lambda batch: self.model.classify_photo(
                    torch.stack([i.tensor for i in batch]).to(self.device),
                    torch.stack([i.obj_box for i in batch]).to(self.device),
                    torch.tensor([i.aspect for i in batch], dtype=torch.float32, device=self.device))))
        body = None
        if self.model.body_head is not None and any(i.keypoints is not None for i in images):
            read = [i.keypoints.result() if isinstance(i.keypoints, Future) else i.keypoints for i in images]
            rows = [None if k is None else body_feature(k, i.boxes.subject, i.boxes.object) for k, i in zip(read, images)]
            nothing = np.full(BODY_FEATURES, np.nan, dtype=np.float32)
            body = self.model.read_body(torch.from_numpy(np.stack([nothing if r is None else r for r in rows])).to(self.device))
        return self.model.encode_regions(torch.cat(maps), sub, obj, images[0].tensor.shape[-1], photo, body)

    def _results(self, out: Any, clouds: Sequence[PreparedCloud]) -> list[Grounding]:
        heatmaps = out.heatmap.float().cpu().numpy()
        logits = out.logits.float().cpu()
        probabilities = torch.softmax(logits, dim=1).numpy()
        logits = logits.numpy()
        similarity = out.similarity.float().cpu().numpy()
        def softmax(t: Tensor | None) -> np.ndarray | None:
            return None if t is None else torch.softmax(t.float().cpu(), dim=1).numpy()

        objects, head = softmax(out.gate_object_logits), softmax(out.head_logits)
        body = softmax(out.body_logits)  # NaN rows where no body was found
        alone = (softmax(out.object_logits), softmax(out.photo_object_logits)) if out.photo_object_logits is not None else ()

        def ranked(p: np.ndarray) -> tuple[tuple[str, float], ...]:
            return tuple((OBJECTS[k], float(p[k])) for k in np.argsort(-p, kind="stable")[: self.top_k])
        results = []
        for b, cloud in enumerate(clouds):
            network_heatmap = heatmaps[b]
            if cloud.spread is None:
                heatmap = network_heatmap.copy()
            else:
                sampled = cloud.points[cloud.index]
                heatmap = spread_to_points(network_heatmap, sampled, cloud.points, weights=cloud.spread)
            order = np.argsort(-probabilities[b], kind="stable")[: self.top_k]
            top = tuple((AFFORDANCES[k], float(probabilities[b, k])) for k in order)
            classes = () if objects is None else ranked(objects[b])
            cloud_classes, photo_classes = (ranked(alone[0][b]), ranked(alone[1][b])) if alone else ((), ())
            results.append(
                Grounding(heatmap, network_heatmap.copy(), logits[b].copy(), probabilities[b].copy(), similarity[b].copy(), top,
                          classes, None if head is None else head[b].copy(), cloud_classes, photo_classes,
                          *((body[b].copy(), float(self.model.config.body_weight))
                            if body is not None and np.isfinite(body[b]).all() else ()))
            )
        return results


class _TensorCache:
    """The last ``size`` values computed from image tensors, keyed by the tensor object (held weakly, so a
    freed tensor's id reused by another never hits) and an extra key; least recently used first out."""

    def __init__(self, size: int):
        self.size = max(0, int(size))
        self._entries: OrderedDict[tuple[int, Any], tuple[weakref.ref, Tensor]] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._entries)

    def get(self, tensor: Tensor, extra: Any = ()) -> Tensor | None:
        with self._lock:
            entry = self._entries.get((id(tensor), extra))
            if entry is None or entry[0]() is not tensor:
                return None
            self._entries.move_to_end((id(tensor), extra))
            return entry[1]

    def put(self, tensor: Tensor, value: Tensor, extra: Any = ()) -> None:
        if self.size == 0:
            return
        with self._lock:
            self._entries[(id(tensor), extra)] = (weakref.ref(tensor), value)
            self._entries.move_to_end((id(tensor), extra))
            while len(self._entries) > self.size:
                self._entries.popitem(last=False)


def _cached_rows(cache: _TensorCache, images: Sequence[PreparedImage], extra: Callable[[PreparedImage], Any],
                 compute: Callable[[list[PreparedImage]], Tensor]) -> list[Tensor]:
    """One ``[1, ...]`` row per image: from ``cache`` where it has one, the rest by one ``compute`` over those images."""
    rows: list[Tensor | None] = [cache.get(image.tensor, extra(image)) for image in images]
    missing = [k for k, row in enumerate(rows) if row is None]
    if missing:
        computed = compute([images[k] for k in missing])
        for index, k in enumerate(missing):
            rows[k] = computed[index : index + 1]
            cache.put(images[k].tensor, rows[k], extra(images[k]))
    return rows


def _cat_encodings(encodings: Sequence[PointEncoding]) -> PointEncoding:
    """Join encodings of single clouds along the batch (every tensor in them is batch-first)."""
    if len(encodings) == 1:
        return encodings[0]

    def join(parts: Sequence[Any]) -> Any:
        first = parts[0]
        if isinstance(first, Tensor):
            return torch.cat(list(parts), dim=0)
        if isinstance(first, tuple) and hasattr(first, "_fields"):  # named tuples
            return type(first)(*(join([p[i] for p in parts]) for i in range(len(first))))
        if isinstance(first, (list, tuple)):
            return type(first)(join([p[i] for p in parts]) for i in range(len(first)))
        if any(p != first for p in parts):
            raise InputError("clouds: prepared in different model modes; prepare them with the same grounder")
        return first

    fields = dataclasses.fields(encodings[0])
    return type(encodings[0])(**{f.name: join([getattr(e, f.name) for e in encodings]) for f in fields})
