"""The IAG network (Yang et al., ICCV 2023) and its configurable variants.

``IAG(IAGConfig())`` is the published network: its state dict has the keys
and shapes of the authors' ``IAG_Seen.pt`` / ``IAG_Unseen.pt``. The module
knows nothing about files; :mod:`iag.network.checkpoint` loads and saves weights.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from iag.affordances import affordance_table
from iag.constants import AFFORDANCES, BODY_FEATURES, IMAGE_SIZE, OBJECTS
from iag.errors import InputError
from iag.network.imagenet_classes import photo_class_matrix
from iag.network.image_encoder import IMAGE_BACKBONES, ImageEncoder, region_features
from iag.network.arm import AffordanceRevealedModule
from iag.network.body_head import BODY_HIDDEN, BodyHead
from iag.network.decoder import Decoder
from iag.network.jra import JointRegionAlignment
from iag.network.layers import RowLinear
from iag.network.point_branch import PointEncoder
from iag.network.ops import NearestNeighbours, three_nn

__all__ = ["IAG", "IAGConfig", "IAGOutput", "ImageEncoding", "PointEncoding", "PHOTO_CROP_MARGIN", "photo_crop"]

# The photo's object crop (photo_crop, read by IAG.classify_photo): a square of this many times the object box's longer side.
PHOTO_CROP_MARGIN = 1.1


# Fields of experiments that were not kept (git tag experiments-archive), with the value that meant "off".
# A saved config holding one at that value reads as if it did not; any other value is refused.
REMOVED_FIELDS = {"photo_views": 1, "object_temperature": 1.0}


def without_removed_fields(data: Mapping[str, Any], removed: Mapping[str, Any], where: str) -> dict[str, Any]:
    """``data`` less the ``removed`` fields it holds at their "off" value; one at another value raises
    :class:`InputError` naming it (``where``: the config, or its file)."""
    for name, off in removed.items():
        if name in data and (data[name] != off or isinstance(data[name], bool)):
            raise InputError(f"{where}: {name} = {data[name]!r} belongs to an experiment that was not kept (git tag "
                             f"experiments-archive); this version reads only {off!r} there")
    return {k: v for k, v in data.items() if k not in removed}


@dataclass(frozen=True)
class IAGConfig:
    """Architecture of an IAG model. The defaults are the published network.

    Attributes:
        image_backbone: ``"resnet18"`` (published), ``"mobilenet_v3_small"`` or
            ``"efficientnet_lite0"`` (see :mod:`iag.network.backbones`).
        dim: C, the common feature width (512 published).
        point_width: multiplier on the point branch's MLP widths (1.0 published).
        group_scale: multiplier on the neighbours grouped per ball (1.0 published:
            32/64/128, 64/128, 16/32).
        use_jra: Joint Region Alignment; without it F_j is the plain
            concatenation of the point and image region features.
        use_arm: Affordance Revealed Module; without it F_alpha = F_j.
        heads: attention heads in JRA.
        object_gate: an object head on the cloud alone (``IAG.object_head``, not in
            the published network) names the cloud's class, and the affordance
            probabilities are read among what that class affords (:meth:`IAG.gate`).
        photo_object: with the object gate, the photo names the class too: the image
            trunk's ImageNet classifier reads a crop of the object box
            (:meth:`IAG.classify_photo`) and the gate takes the product of both readings.
            It needs the trunk and its classifier as ImageNet trained them (a frozen
            trunk; ``iag-train --photo-object`` and ``scripts/make_assets.py --photo-object`` load the classifier).
        body_cue: with the object gate, the hands and the body in the photo speak too: a body head
            (:class:`~iag.network.body_head.BodyHead`) reads the photo's pose and hand keypoints about the
            object box (``body`` of :meth:`IAG.encode_image`), its affordance logits are read through the
            gate, and ``body_weight`` times them is added to the affordance head's (:meth:`IAG.forward`).
            A photo where no person or hand was found is read as without the cue.
        body_weight: the body head's weight against the affordance head's (``body_cue`` only).
        body_hidden: the body head's hidden width (``body_cue`` only).
    """

    image_backbone: str = "resnet18"
    dim: int = 512
    point_width: float = 1.0
    group_scale: float = 1.0
    use_jra: bool = True
    use_arm: bool = True
    heads: int = 4
    object_gate: bool = False
    photo_object: bool = False
    body_cue: bool = False
    body_weight: float = 1.0
    body_hidden: int = BODY_HIDDEN

    def __post_init__(self) -> None:
        if self.image_backbone not in IMAGE_BACKBONES:
            raise InputError(f"image_backbone: expected one of {IMAGE_BACKBONES}, got {self.image_backbone!r}")
        # Whole numbers, bounded: a config read from a file must not divide by zero or ask for terabytes.
        if isinstance(self.heads, bool) or not isinstance(self.heads, int) or not 1 <= self.heads <= 64:
            raise InputError(f"heads: expected a whole number in 1..64, got {self.heads!r}")
        if isinstance(self.dim, bool) or not isinstance(self.dim, int) or not 8 <= self.dim <= 8192 or self.dim % self.heads:
            raise InputError(f"dim: expected a multiple of heads={self.heads}, at least 8 and at most 8192, got {self.dim!r}")
        if not 0.05 <= self.point_width <= 4:
            raise InputError(f"point_width: expected a multiplier in [0.05, 4], got {self.point_width}")
        if not 0.03 <= self.group_scale <= 1:
            raise InputError(f"group_scale: expected a multiplier in [0.03, 1], got {self.group_scale}")
        if not isinstance(self.object_gate, bool):
            raise InputError(f"object_gate: expected true or false, got {self.object_gate!r}")
        if not isinstance(self.photo_object, bool):
            raise InputError(f"photo_object: expected true or false, got {self.photo_object!r}")
        if self.photo_object and not self.object_gate:
            raise InputError("photo_object: needs object_gate (the photo's reading joins the object head's)")
        if not isinstance(self.body_cue, bool):
            raise InputError(f"body_cue: expected true or false, got {self.body_cue!r}")
        if self.body_cue and not self.object_gate:
            raise InputError("body_cue: needs object_gate (the body head's logits are read among what the object affords)")
        if isinstance(self.body_weight, bool) or not isinstance(self.body_weight, (int, float)) or not 0 <= self.body_weight <= 10:
            raise InputError(f"body_weight: expected a number in [0, 10], got {self.body_weight!r}")
        if isinstance(self.body_hidden, bool) or not isinstance(self.body_hidden, int) or not 4 <= self.body_hidden <= 1024:
            raise InputError(f"body_hidden: expected a whole number in 4..1024, got {self.body_hidden!r}")

    @property
    def is_published(self) -> bool:
        return self == IAGConfig()

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> IAGConfig:
        data = without_removed_fields(data, REMOVED_FIELDS, "model config")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise InputError(f"model config: unknown fields {unknown}; expected some of {sorted(known)}")
        return cls(**data)

    @classmethod
    def baseline(cls, **kwargs: Any) -> IAGConfig:
        """The paper's Baseline: extractors' features concatenated, no JRA, no ARM."""
        return cls(use_jra=False, use_arm=False, **kwargs)


class IAGOutput(NamedTuple):
    """What one grounding returns."""

    heatmap: Tensor  # [B, N] affordance probability per input point, in input order
    logits: Tensor  # [B, 17] affordance class logits (with an object gate, log-probabilities: IAG.gate)
    similarity: Tensor  # [B, 64, 16] JRA cross-similarity phi before either softmax
    f_ia: Tensor  # [B, C, 16] image part of F_alpha (KL loss)
    i_align: Tensor  # [B, C, 16] image part of F_j (KL loss)
    object_logits: Tensor | None = None  # [B, 23] the cloud's class, in OBJECTS order (object_gate only)
    # [B, 17] the affordance head's own logits before the gate (object_gate only): given that the cloud is of
    # class c, the gated model's answer is their softmax over c's affordances alone.
    head_logits: Tensor | None = None
    # [B, 23] log p(class | photo) from the object box (photo_object only); the gate used
    # object_logits + photo_object_logits (gate_object_logits).
    photo_object_logits: Tensor | None = None
    # [B, 17] the body head's own logits (body_cue only; NaN rows: no body found, or none read). The answer
    # (logits) is the log-softmax of the gated head's plus body_weight times the body's read through the same gate.
    body_logits: Tensor | None = None

    @property
    def gate_object_logits(self) -> Tensor | None:
        """``[B, 23]`` the class logits the gate used: the object head's, plus the photo's reading when there is one."""
        if self.object_logits is None or self.photo_object_logits is None:
            return self.object_logits
        return self.object_logits + self.photo_object_logits


class ImageEncoding(NamedTuple):
    """The image branch's region features of a batch of images with their boxes (:meth:`IAG.encode_image`).

    Each ``[B, C, 16]``: ``f_i`` the object box, ``f_s`` the subject box,
    ``f_e`` the scene with both boxes masked out. ``photo_object_logits`` ``[B, 23]``:
    what the object box shows, ``log p(class | photo)`` (:meth:`IAG.classify_photo`; photo_object only).
    ``body_logits`` ``[B, 17]``: the body head's logits, a row of NaN where the photo showed no body (body_cue only;
    None: no body was read, as without the cue).
    """

    f_i: Tensor
    f_s: Tensor
    f_e: Tensor
    photo_object_logits: Tensor | None = None
    body_logits: Tensor | None = None


@dataclass
class PointEncoding:
    """The image-independent part of the point branch for a batch of clouds.

    Pass it to :meth:`IAG.forward` in place of the raw points to ground new
    images or boxes on the same clouds without recomputing it. It is tied to
    the weights and the mode (train or eval) of the model that made it.
    """

    xyz: Tensor  # [B, N, 3] the input points, channels last
    levels: list[tuple[Tensor, Tensor]]  # sa1..sa3: (centres [B, S, 3], features [B, S, C])
    neighbours: list[NearestNeighbours]  # 3-NN for fp3 (sa2<-sa3), fp2 (sa1<-sa2), fp1 (raw<-sa1)
    # First-layer skip projections of fp3 and fp2. fp1's, of the raw points, is made for each grounding
    # (:meth:`IAG.fp1_skip`): [B, N, 128] would be 1 MB a cloud to keep, and takes well under a millisecond to make.
    skips: list[Tensor]
    folded: bool  # made in eval mode (BatchNorm folded)
    # Eval mode only (else None): F_p after point_proj [B, C, 64], and JRA's common-space projection of it
    # channels last [B, 64, C]; both depend on the cloud alone, so re-grounding on new boxes skips them.
    projected: Tensor | None = None
    common: Tensor | None = None
    # With an object gate: the object head's logits of each cloud [B, 23].
    object_logits: Tensor | None = None

    @property
    def batch_size(self) -> int:
        return self.xyz.shape[0]

    @property
    def num_points(self) -> int:
        return self.xyz.shape[1]

    def features(self) -> Tensor:
        """F_p ``[B, C_p, 64]``: the sa3 features, channels first."""
        return self.levels[2][1].transpose(1, 2)

    def expand(self, batch: int) -> PointEncoding:
        """This encoding of one cloud, broadcast to ``batch`` copies (no copy of memory)."""
        if self.batch_size == batch:
            return self
        if self.batch_size != 1:
            raise InputError(f"points: an encoding of {self.batch_size} clouds cannot pair with {batch} images")

        def ex(t: Tensor) -> Tensor:
            return t.expand(batch, *t.shape[1:])

        return self._map(ex)

    def to(self, device: torch.device | str) -> PointEncoding:
        return self._map(lambda t: t.to(device))

    def _map(self, f: Callable[[Tensor], Tensor]) -> PointEncoding:
        """This encoding with ``f`` applied to each of its tensors."""
        return PointEncoding(
            f(self.xyz),
            [(f(a), f(b)) for a, b in self.levels],
            [NearestNeighbours(f(n.index), f(n.weight)) for n in self.neighbours],
            [f(s) for s in self.skips],
            self.folded,
            None if self.projected is None else f(self.projected),
            None if self.common is None else f(self.common),
            None if self.object_logits is None else f(self.object_logits),
        )


def _found(rows: Tensor) -> Tensor:
    """``[B, 1]`` bool: the rows of ``rows [B, F]`` that hold a body (a row of NaN: none found)."""
    return ~torch.isnan(rows).any(dim=1, keepdim=True)


class IAG(nn.Module):
    """Interaction-driven 3D Affordance Grounding network.

    ``forward(img, points, sub_box, obj_box, image_aspect=None)``:

    - ``img``: ``[B, 3, 224, 224]`` RGB, ImageNet-normalised, or an
      :class:`ImageEncoding` (then the boxes are not used).
    - ``points``: ``[B, 3, N]`` PIAD-normalised cloud, or a :class:`PointEncoding`.
    - ``sub_box``, ``obj_box``: ``[B, 4]`` ``x1, y1, x2, y2`` in 224-pixel
      coordinates; an absent subject is all zeros.
    - ``image_aspect``: ``[B]`` width / height of each photo before it was
      squashed to 224x224, or None (square); only ``photo_object`` reads it
      (:meth:`classify_photo`).

    Either batch may be 1 and is then broadcast to the other's size (one
    cloud against many images, one image against many clouds).
    """

    def __init__(self, config: IAGConfig | None = None, num_affordances: int = len(AFFORDANCES)):
        super().__init__()
        self.config = config = config or IAGConfig()
        self.num_affordances = num_affordances
        dim = config.dim
        self.img_encoder = ImageEncoder(config.image_backbone, dim)
        self.point_encoder = PointEncoder(config.point_width, config.group_scale)
        self.point_proj = None
        if self.point_encoder.out_channels != dim:
            self.point_proj = nn.Sequential(
                nn.Conv1d(self.point_encoder.out_channels, dim, 1), nn.BatchNorm1d(dim), nn.ReLU(inplace=True)
            )
        self.JRA = JointRegionAlignment(dim, config.heads) if config.use_jra else None
        self.ARM = AffordanceRevealedModule(dim) if config.use_arm else None
        sa_channels = (self.point_encoder.sa1.out_channels, self.point_encoder.sa2.out_channels)
        self.decoder = Decoder(dim, sa_channels, config.point_width, num_affordances)
        self.object_head = None
        if config.object_gate:
            if num_affordances != len(AFFORDANCES):
                raise InputError(f"object_gate: needs PIAD's {len(AFFORDANCES)} affordances, got {num_affordances}")
            c_p = self.point_encoder.out_channels
            self.object_head = nn.Sequential(
                RowLinear(2 * c_p, 128), nn.BatchNorm1d(128), nn.ReLU(inplace=True), RowLinear(128, len(OBJECTS))
            )
            # Not a weight: the paper's table [23, 17], so not in the state dict.
            self.register_buffer("affords", torch.from_numpy(affordance_table()), persistent=False)
        if config.photo_object:
            # Not a weight: the table of iag.network.imagenet_classes [1000, 23].
            self.register_buffer("photo_classes", torch.from_numpy(photo_class_matrix()), persistent=False)
        self.body_head = BodyHead(hidden=config.body_hidden) if config.body_cue else None

    # -- object gate ----------------------------------------------------------

    def classify_cloud(self, f_p: Tensor) -> Tensor:
        """The object head's logits ``[B, 23]`` from the sa3 features ``[B, C_p, 64]`` (mean and max pooled)."""
        if self.object_head is None:
            raise InputError("object_gate: this model has no object head")
        return self.object_head(torch.cat([f_p.mean(dim=2), f_p.amax(dim=2)], dim=1))

    def gate(self, logits: Tensor, object_logits: Tensor) -> Tensor:
        """Affordance log-probabilities ``[B, 17]``: ``log sum_c p(c | cloud) softmax_{A(c)}(logits)``.

        ``p(c | cloud)`` is the softmax of ``object_logits``; ``softmax_{A(c)}``
        is the softmax over class c's affordances only (0 elsewhere). Their
        softmax is themselves, so callers read them like logits.
        """
        # -1e4, not -inf: finite gradients, and it fits in float16.
        within = logits[:, None, :].expand(-1, self.affords.shape[0], -1).masked_fill(~self.affords, -1e4)  # [B, 23, 17]
        return torch.logsumexp(torch.log_softmax(object_logits, dim=1)[:, :, None] + torch.log_softmax(within, dim=2), dim=1)

    def classify_photo(self, img: Tensor, obj_box: Tensor, image_aspect: Tensor | None = None) -> Tensor:
        """``log p(class | photo)`` ``[B, 23]``: the trunk's ImageNet classifier on the object box's crop
        (:func:`photo_crop`; ``image_aspect [B]``, each photo's width / height, keeps its proportions).

        The classifier's 1000 classes are summed into PIAD's 23
        (:func:`iag.network.imagenet_classes.photo_class_matrix`); the classes that name no PIAD object are
        spread evenly, so a photo of something else says nothing.
        """
        if not self.config.photo_object:
            raise InputError("photo_object: this model does not read the class from the photo")
        imagenet = torch.softmax(self.img_encoder.imagenet_logits(photo_crop(img, obj_box, image_aspect)).float(), dim=1)
        return torch.log((imagenet @ self.photo_classes).clamp(min=1e-12)).to(img.dtype)

    def read_body(self, body: Tensor | None) -> Tensor | None:
        """The body head's logits ``[B, 17]`` of body features ``body [B, BODY_FEATURES]`` (rows of NaN: no body
        found, which stay NaN), or None without a body head or without ``body``."""
        if self.body_head is None or body is None:
            return None
        if body.ndim != 2 or body.shape[1] != BODY_FEATURES:
            raise InputError(f"body: expected [B, {BODY_FEATURES}] body features, got {list(body.shape)}")
        found = _found(body)
        logits = self.body_head(torch.nan_to_num(body.float()))
        return logits.masked_fill(~found, float("nan"))

    def class_given_logits(self, out: IAGOutput) -> Tensor:
        """``[B, 17]`` logits whose softmax over one class's affordances is this model's answer given that class:
        the affordance head's own, plus ``body_weight`` times the body head's log-softmax where a body was found
        (the logits themselves without an object gate)."""
        if out.head_logits is None:
            return out.logits
        if out.body_logits is None:
            return out.head_logits
        found = _found(out.body_logits)
        body = torch.log_softmax(torch.nan_to_num(out.body_logits).to(out.head_logits.dtype), dim=1)
        return out.head_logits + self.config.body_weight * body * found

    # -- point branch -------------------------------------------------------

    def fp1_skip(self, xyz: Tensor) -> Tensor:
        """fp1's first-layer skip projection of the raw points ``xyz [B, N, 3]`` (their coordinates twice, as the
        published decoder reads them)."""
        return self.decoder.fp1.skip_projection(torch.cat([xyz, xyz], -1))

    def encode_points(self, points: Tensor) -> PointEncoding:
        """Encode ``points [B, 3, N]`` once, for re-grounding with new images or boxes."""
        xyz = _check_points(points).transpose(1, 2).contiguous()
        levels = self.point_encoder(xyz)
        (xyz1, f1), (xyz2, f2), (xyz3, _) = levels
        neighbours = [three_nn(xyz2, xyz3), three_nn(xyz1, xyz2), three_nn(xyz, xyz1)]
        d = self.decoder
        skips = [d.fp3.skip_projection(f2), d.fp2.skip_projection(f1)]
        encoding = PointEncoding(xyz, levels, neighbours, skips, folded=not self.training)
        if self.object_head is not None:
            encoding.object_logits = self.classify_cloud(encoding.features())
        if not self.training:
            encoding.projected = self._project_points(encoding.features())
            if self.JRA is not None:
                encoding.common = self.JRA.common_points(encoding.projected)
        return encoding

    def _project_points(self, f_p: Tensor) -> Tensor:
        return self.point_proj(f_p) if self.point_proj is not None else f_p

    # -- image branch -------------------------------------------------------

    def encode_image(self, img: Tensor, sub_box: Tensor, obj_box: Tensor,
                     image_aspect: Tensor | None = None, body: Tensor | None = None) -> ImageEncoding:
        """Encode ``img [B, 3, 224, 224]`` with its boxes once, for grounding on many clouds.

        ``image_aspect [B]``: width / height of the photos (see :meth:`classify_photo`; only a model
        with ``photo_object`` reads it). ``body [B, BODY_FEATURES]``: the photos' body features (see
        :meth:`read_body`; only a model with ``body_cue`` reads them). ``forward(encoding, points, None, None)``
        then skips the image branch.
        """
        img, sub_box, obj_box = _check_image_and_boxes(img, sub_box, obj_box)
        photo = self.classify_photo(img, obj_box, image_aspect) if self.config.photo_object else None
        return self.encode_regions(self.img_encoder(img), sub_box, obj_box, img.shape[-1], photo, self.read_body(body))

    def image_feature_map(self, img: Tensor) -> Tensor:
        """``F_I [B, C, 7, 7]`` of ``img [B, 3, 224, 224]``: the box-independent part of the image branch.

        Cache it per image and pass it to :meth:`encode_regions` when only the boxes change.
        """
        return self.img_encoder(_check_image(img))

    def encode_regions(self, feature_map: Tensor, sub_box: Tensor, obj_box: Tensor, image_size: int = IMAGE_SIZE,
                       photo_object_logits: Tensor | None = None, body_logits: Tensor | None = None) -> ImageEncoding:
        """The region features of boxes ``[B, 4]`` (224-pixel coordinates) on a cached ``feature_map``;
        ``photo_object_logits`` (:meth:`classify_photo` of the image and object box) and ``body_logits``
        (:meth:`read_body`) are passed through."""
        return ImageEncoding(*region_features(feature_map, image_size, sub_box, obj_box), photo_object_logits, body_logits)

    # -- full network -------------------------------------------------------

    def forward(self, img: Tensor | ImageEncoding, points: Tensor | PointEncoding, sub_box: Tensor | None,
                obj_box: Tensor | None, image_aspect: Tensor | None = None, body: Tensor | None = None) -> IAGOutput:
        if isinstance(points, PointEncoding):
            encoding = points
            if encoding.folded == self.training:
                raise InputError(
                    "points: this PointEncoding was made in "
                    f"{'eval' if encoding.folded else 'train'} mode; re-encode after switching modes"
                )
        else:
            encoding = self.encode_points(points)
        image = img if isinstance(img, ImageEncoding) else self.encode_image(img, sub_box, obj_box, image_aspect, body)
        f_i, f_s, f_e, photo, body_logits = image
        images = f_i.shape[0]
        batch = max(images, encoding.batch_size)
        encoding = encoding.expand(batch)
        if images != batch:
            if images != 1:
                raise InputError(f"img: a batch of {images} images cannot pair with {batch} clouds")
            f_i, f_s, f_e = (t.expand(batch, *t.shape[1:]) for t in (f_i, f_s, f_e))
            photo = None if photo is None else photo.expand(batch, -1)
            body_logits = None if body_logits is None else body_logits.expand(batch, -1)

        f_p = encoding.projected if encoding.projected is not None else self._project_points(encoding.features())
        if self.JRA is not None:
            f_j, phi = self.JRA(f_p, f_i, encoding.common)
        else:
            # Baseline fusion: the two region sequences side by side.
            f_j = torch.cat([f_p, f_i], dim=2).transpose(1, 2)
            phi = f_p.transpose(1, 2) @ f_i / (f_p.shape[1] ** 0.5)
        f_alpha = self.ARM(f_j, f_s, f_e) if self.ARM is not None else f_j

        n_p = f_p.shape[2]
        p_align, i_align = f_j[:, :n_p], f_j[:, n_p:]
        f_pa, f_ia = f_alpha[:, :n_p], f_alpha[:, n_p:]
        heatmap, logits = self.decoder(
            p_align, f_pa, encoding.levels, encoding.neighbours, [*encoding.skips, self.fp1_skip(encoding.xyz)],
            f_ia.mean(dim=1)
        )
        object_logits = head_logits = None
        if self.object_head is not None:
            object_logits = encoding.object_logits
            if object_logits is None:
                raise InputError("points: this PointEncoding was made by a model without an object gate; re-encode the clouds")
            head_logits = logits
            if self.config.photo_object:
                if photo is None:
                    raise InputError("img: this ImageEncoding has no photo_object_logits; encode the image with this model")
                gate_objects = object_logits + photo
            else:
                gate_objects = object_logits
            logits = self.gate(logits, gate_objects)
            if self.body_head is not None and body_logits is not None:
                # The body's reading through the same gate, added where a body was found.
                found = _found(body_logits)
                gated = self.gate(torch.nan_to_num(body_logits).to(logits.dtype), gate_objects)
                logits = torch.log_softmax(logits + self.config.body_weight * gated * found, dim=1)
        return IAGOutput(heatmap, logits, phi, f_ia.transpose(1, 2), i_align.transpose(1, 2), object_logits, head_logits,
                         photo if self.config.photo_object else None, body_logits if self.body_head is not None else None)


def _check_points(points: Tensor) -> Tensor:
    if not isinstance(points, Tensor):
        raise InputError(f"points: expected a torch.Tensor [B, 3, N] or a PointEncoding, got {type(points).__name__}")
    if points.dim() != 3 or points.shape[1] != 3:
        raise InputError(f"points: expected shape [B, 3, N], got {list(points.shape)}")
    if points.shape[2] < 3:
        raise InputError(f"points: expected at least 3 points, got {points.shape[2]}")
    if not points.is_floating_point():
        raise InputError(f"points: expected a floating-point tensor, got {points.dtype}")
    if not torch.isfinite(points).all():
        raise InputError("points: contains NaN or infinite coordinates")
    return points


def _check_image(img: Tensor) -> Tensor:
    if not isinstance(img, Tensor) or img.dim() != 4 or img.shape[1] != 3:
        shape = list(img.shape) if isinstance(img, Tensor) else type(img).__name__
        raise InputError(f"img: expected a tensor [B, 3, {IMAGE_SIZE}, {IMAGE_SIZE}], got {shape}")
    if not img.is_floating_point():
        raise InputError(f"img: expected a floating-point tensor, got {img.dtype}")
    if img.shape[2] < 32 or img.shape[3] < 32:
        raise InputError(f"img: expected at least 32x32 pixels ({IMAGE_SIZE}x{IMAGE_SIZE} published), got {list(img.shape)}")
    return img


def photo_crop(img: Tensor, obj_box: Tensor, image_aspect: Tensor | None = None,
               margin: float = PHOTO_CROP_MARGIN) -> Tensor:
    """``[B, 3, S, S]`` what :meth:`IAG.classify_photo` reads of ``img [B, 3, S, S]``: a square of the photo's
    own pixels about the object box's centre, ``margin`` times the box's longer side (beyond
    the image: zeros, the mean colour of a normalised image), resampled to ``S x S``.

    ``obj_box [B, 4]`` is in ``img``'s pixels; ``image_aspect [B]`` is width / height of the photo that
    ``img`` was squashed from (None: 1, square photos); the square is the rectangle of ``img`` it maps to,
    so the object is read in its own proportions.
    """
    size = img.shape[-1]
    aspect = _check_aspect(image_aspect, img)
    centre = (obj_box[:, :2] + obj_box[:, 2:]) / 2
    extent = obj_box[:, 2:] - obj_box[:, :2]
    # The square's side in the squashed image's vertical pixels; its width there is side / aspect.
    side = torch.maximum(extent[:, 0] * aspect, extent[:, 1]).clamp(min=1.0) * margin
    theta = torch.zeros(img.shape[0], 2, 3, dtype=img.dtype, device=img.device)
    theta[:, 0, 0] = side / aspect / size
    theta[:, 1, 1] = side / size
    theta[:, :, 2] = 2 * centre / size - 1
    grid = F.affine_grid(theta, list(img.shape), align_corners=False)
    return F.grid_sample(img, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def _check_aspect(image_aspect: Tensor | None, img: Tensor) -> Tensor:
    """``image_aspect [B]`` (width / height of each photo) in ``img``'s dtype; None is 1 (square)."""
    if image_aspect is None:
        return torch.ones(img.shape[0], dtype=img.dtype, device=img.device)
    if not isinstance(image_aspect, Tensor) or tuple(image_aspect.shape) != (img.shape[0],):
        shape = list(image_aspect.shape) if isinstance(image_aspect, Tensor) else type(image_aspect).__name__
        raise InputError(f"image_aspect: expected a tensor [{img.shape[0]}] (width / height of each photo), got {shape}")
    if not (torch.isfinite(image_aspect).all() and (image_aspect > 0).all()):
        raise InputError("image_aspect: expected positive finite widths / heights")
    return image_aspect.to(device=img.device, dtype=img.dtype)


def _check_image_and_boxes(img: Tensor, sub_box: Tensor, obj_box: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    _check_image(img)
    size = img.shape[-1]
    for name, box in (("sub_box", sub_box), ("obj_box", obj_box)):
        if not isinstance(box, Tensor) or box.dim() != 2 or box.shape[1] != 4 or box.shape[0] != img.shape[0]:
            shape = list(box.shape) if isinstance(box, Tensor) else type(box).__name__
            raise InputError(f"{name}: expected a tensor [{img.shape[0]}, 4] (x1, y1, x2, y2), got {shape}")
        if not torch.isfinite(box).all():
            raise InputError(f"{name}: contains NaN or infinite values")
        present = box.abs().sum(dim=1) > 0 if name == "sub_box" else torch.ones(box.shape[0], dtype=torch.bool, device=box.device)
        b = box[present]
        bad = (b[:, 2] <= b[:, 0]) | (b[:, 3] <= b[:, 1]) | (b < -1e-3).any(dim=1) | (b > size + 1e-3).any(dim=1)
        if bad.any():
            raise InputError(
                f"{name}: {b[bad][0].tolist()} is not a box inside the {size}x{size} image "
                "(expected 0 <= x1 < x2 <= size and 0 <= y1 < y2 <= size)"
            )
    return img, sub_box.to(img.dtype), obj_box.to(img.dtype)
