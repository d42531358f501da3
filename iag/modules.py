"""The building blocks of IAG, with the parameter names of the published checkpoints.

The point branch works channels-last (``[B, S, K, C]``) so that every shared
MLP layer is one matrix product. In eval mode each BatchNorm is folded into
the layer before it. Two exact rewrites save most of the arithmetic:

- the first layer of a set-abstraction MLP is linear in the grouped input
  ``[f_j, x_j - c]``, so it is applied once per *point* and then gathered,
  instead of once per (centre, neighbour) pair;
- the first layer of a feature-propagation MLP is linear in the interpolated
  features, so it is applied on the *coarse* points before interpolating.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from iag.backbones import EfficientNetLite0
from iag.folded_trunk import FoldedTrunk, fold_batch_norm
from iag.grouped_mlp import grouped_mlp_max
from iag.image_ops import adaptive_grid, roi_align_maps
from iag.mixstyle import MixStyle
from iag.ops import NearestNeighbours, ball_query, farthest_point_sample, gather_points, square_distance, weighted_rows

# ---------------------------------------------------------------------------
# Shared MLP layers with BatchNorm, channels last


def _layer_weights(conv: nn.Module, bn: nn.modules.batchnorm._BatchNorm, fold: bool) -> tuple[Tensor, Tensor]:
    """``(W [Cout, Cin], b [Cout])`` of a 1x1 conv, with ``bn`` folded in when ``fold``."""
    weight = conv.weight.reshape(conv.weight.shape[0], -1)
    bias = conv.bias
    if not fold:
        return weight, bias
    if torch.is_grad_enabled():
        return fold_batch_norm(weight, bias, bn)
    # Inference: fold once and keep it on the conv while its tensors are unchanged (identity and version).
    tensors = (conv.weight, conv.bias, bn.weight, bn.bias, bn.running_mean, bn.running_var)
    key = tuple((id(t), t._version) for t in tensors)
    kept = getattr(conv, "_iag_folded", None)
    if kept is None or kept[0] != key:
        with torch.inference_mode(False), torch.no_grad():
            kept = (key, *fold_batch_norm(weight, bias, bn))
        conv._iag_folded = kept
    return kept[1], kept[2]


def _batch_norm_last(x: Tensor, bn: nn.modules.batchnorm._BatchNorm) -> Tensor:
    """Training-mode BatchNorm over every dimension but the last (the channels)."""
    shape = x.shape
    if bn.training and bn.track_running_stats:
        bn.num_batches_tracked.add_(1)
    out = F.batch_norm(
        x.reshape(-1, shape[-1]), bn.running_mean, bn.running_var, bn.weight, bn.bias,
        True, bn.momentum if bn.momentum is not None else 0.1, bn.eps,
    )
    return out.reshape(shape)


def _finish_layer(pre: Tensor, bn: nn.modules.batchnorm._BatchNorm, folded: bool) -> Tensor:
    """ReLU(BN(pre)) where ``pre`` already holds the layer's affine output."""
    if not folded:
        pre = _batch_norm_last(pre, bn)
    return F.relu(pre, inplace=True) if not pre.requires_grad else F.relu(pre)


def _affine(x: Tensor, weight: Tensor, bias: Tensor | None) -> Tensor:
    """``x @ weight.T + bias`` over the last axis of ``x [..., Cin]``, as one matrix product."""
    flat = x.reshape(-1, x.shape[-1])
    if _as_pointwise_conv(flat):
        out = pointwise_conv_rows(flat, weight, bias)
    else:
        out = flat @ weight.t() if bias is None else torch.addmm(bias, flat, weight.t())
    return out.view(*x.shape[:-1], weight.shape[0])


# Rows from which inference runs a matrix product as a oneDNN 1x1 convolution.
_POINTWISE_CONV_ROWS = 256


def _as_pointwise_conv(flat: Tensor) -> bool:
    """Whether :func:`pointwise_conv_rows` should run this product (inference, CPU, several threads).

    At one thread PyTorch runs a batch-1 1x1 convolution as its own GEMM, not oneDNN's: no gain there.
    """
    return (flat.device.type == "cpu" and flat.dtype == torch.float32 and not torch.is_grad_enabled()
            and flat.shape[0] >= _POINTWISE_CONV_ROWS and flat.is_contiguous() and torch.get_num_threads() > 1
            and torch.backends.mkldnn.is_available())


def pointwise_conv_rows(flat: Tensor, weight: Tensor, bias: Tensor | None) -> Tensor:
    """``flat [M, Cin] @ weight.T + bias`` as a 1x1 convolution over ``M`` channels-last pixels.

    The same arithmetic as the matrix product; on a CPU oneDNN's 1x1 convolution runs these
    narrow products (64 to 512 channels, thousands of rows) 15 to 50% faster than MKL's
    GEMM at two threads. The rows are viewed as the pixels
    of a ``[1, Cin, 1, M]`` channels-last image, and the output, channels-last too, is the
    ``[M, Cout]`` result without a copy.
    """
    rows, channels = flat.shape
    image = flat.view(1, 1, rows, channels).permute(0, 3, 1, 2)
    out = F.conv2d(image, weight.reshape(weight.shape[0], channels, 1, 1), bias)
    return out.permute(0, 2, 3, 1).reshape(rows, weight.shape[0])


def _mlp_rest(x: Tensor, convs: Sequence[nn.Module], bns: Sequence[nn.Module], folded: bool) -> Tensor:
    """Apply the layers after the first: each Conv(1x1) -> BN -> ReLU, channels last."""
    for conv, bn in zip(convs, bns):
        weight, bias = _layer_weights(conv, bn, folded)
        x = _finish_layer(_affine(x, weight, bias), bn, folded)
    return x


def _conv_bn_relu_last(seq: nn.Sequential, x: Tensor) -> Tensor:
    """``seq`` (Conv1d 1x1 -> BatchNorm1d -> ReLU, repeated) on ``x [B, L, C]``, channels last, BN folded.

    The eval-mode shortcut for :class:`JointRegionAlignment` and
    :class:`AffordanceRevealedModule`: one matrix product per layer instead of
    a convolution and a separate normalisation pass.
    """
    layers = list(seq)
    return _mlp_rest(x, layers[0::3], layers[1::3], folded=True)


def _mlp_rest_max(x: Tensor, convs: Sequence[nn.Module], bns: Sequence[nn.Module], folded: bool) -> Tensor:
    """:func:`_mlp_rest` then the max over the neighbour axis 2 of ``x [B, S, K, C]``.

    With BatchNorm folded, max_k ReLU(W x_k + b) = ReLU(max_k (W x_k) + b): the
    last layer's bias and ReLU then run on ``[B, S, C]`` instead of ``[B, S, K, C]``.
    """
    if not folded or not convs:
        return _mlp_rest(x, convs, bns, folded).amax(dim=2)
    x = _mlp_rest(x, convs[:-1], bns[:-1], folded)
    weight, bias = _layer_weights(convs[-1], bns[-1], folded)
    return F.relu(_affine(x, weight, None).amax(dim=2) + bias)


# ---------------------------------------------------------------------------
# PointNet++ set abstraction with multi-scale grouping


class SetAbstractionMsg(nn.Module):
    """One PointNet++ MSG level: FPS centres, a ball per radius, shared MLP, max over K.

    Parameters are stored as ``conv_blocks[i][j]`` (Conv2d 1x1) and
    ``bn_blocks[i][j]`` (BatchNorm2d), radius i, layer j, as published.
    """

    def __init__(
        self,
        num_centres: int,
        radii: Sequence[float],
        neighbours: Sequence[int],
        in_channels: int,
        mlps: Sequence[Sequence[int]],
    ):
        super().__init__()
        self.num_centres = num_centres
        self.radii = tuple(radii)
        self.neighbours = tuple(neighbours)
        self.conv_blocks = nn.ModuleList()
        self.bn_blocks = nn.ModuleList()
        for widths in mlps:
            convs, bns = nn.ModuleList(), nn.ModuleList()
            last = in_channels + 3
            for width in widths:
                convs.append(nn.Conv2d(last, width, 1))
                bns.append(nn.BatchNorm2d(width))
                last = width
            self.conv_blocks.append(convs)
            self.bn_blocks.append(bns)
        self.out_channels = sum(widths[-1] for widths in mlps)

    def forward(self, xyz: Tensor, features: Tensor | None) -> tuple[Tensor, Tensor]:
        """Group and encode.

        Args:
            xyz: ``[B, N, 3]`` points.
            features: ``[B, N, C]`` per-point features, or None to use ``xyz``
                itself as the features (the first level).

        Returns:
            ``(centres [B, S, 3], features [B, S, C_out])``.
        """
        centre_index = farthest_point_sample(xyz.detach(), self.num_centres)
        centres = gather_points(xyz, centre_index)
        if self.training:
            return centres, self._encode(xyz, features, centres)
        # In eval mode, one sample at a time and in slices of centres: the
        # grouped tensors then stay a few MB, are reused by the allocator and
        # stay in cache, instead of being fresh page-faulting allocations of
        # hundreds of MB on every call.
        out = [
            self._encode(xyz[b : b + 1], None if features is None else features[b : b + 1], centres[b : b + 1])
            for b in range(xyz.shape[0])
        ]
        return centres, torch.cat(out)

    def _encode(self, xyz: Tensor, features: Tensor | None, centres: Tensor) -> Tensor:
        folded = not self.training
        sq_dist = square_distance(centres.detach(), xyz.detach())
        outputs = []
        for radius, k, convs, bns in zip(self.radii, self.neighbours, self.conv_blocks, self.bn_blocks):
            group = ball_query(xyz, centres, radius, k, sq_dist=sq_dist)  # [B, S, K]
            weight, bias = _layer_weights(convs[0], bns[0], folded)
            w_feat, w_xyz = weight[:, :-3], weight[:, -3:]
            # W [f_j; x_j - c] + b = (W_f f_j + W_x x_j) - (W_x c - b)
            if features is None:
                per_point = _affine(xyz, w_feat + w_xyz, None)
            else:
                per_point = torch.addmm(_affine(xyz, w_xyz, None).flatten(0, 1), features.flatten(0, 1), w_feat.t())
                per_point = per_point.view(*xyz.shape[:2], -1)
            per_centre = _affine(centres, w_xyz, None) - bias
            if not folded:
                # Training: one autograd function that keeps a fraction of what plain autograd would.
                outputs.append(grouped_mlp_max(per_point, per_centre, group, convs[1:], bns))
                continue
            # Eval: slices of centres, so that the grouped temporaries stay small.
            widest = max(conv.weight.shape[0] for conv in convs)
            step = max(1, _EVAL_SLICE_ELEMENTS // (k * widest))
            parts = []
            for s0 in range(0, centres.shape[1], step):
                sl = slice(s0, s0 + step)
                pre = gather_points(per_point, group[:, sl]) - per_centre[:, sl, None, :]  # [B, s, K, C1]
                x = _finish_layer(pre, bns[0], folded)
                parts.append(_mlp_rest_max(x, convs[1:], bns[1:], folded))
            outputs.append(parts[0] if len(parts) == 1 else torch.cat(parts, dim=1))
        return torch.cat(outputs, dim=-1)


# Elements of the largest grouped tensor per slice in eval mode (4 MB of float32).
_EVAL_SLICE_ELEMENTS = 1 << 20


class PointEncoder(nn.Module):
    """PointNet++ MSG trunk: ``sa1``, ``sa2``, ``sa3`` with the published radii and counts.

    ``width`` scales every MLP width and ``group_scale`` every neighbour
    count (1.0 and 1.0 are the published network).
    """

    def __init__(self, width: float = 1.0, group_scale: float = 1.0):
        super().__init__()

        def w(c: int) -> int:
            return max(4, int(round(c * width)))

        def k(*counts: int) -> tuple[int, ...]:
            return tuple(max(4, int(round(c * group_scale))) for c in counts)

        self.sa1 = SetAbstractionMsg(512, (0.1, 0.2, 0.4), k(32, 64, 128), 3,
                                     [[w(32), w(32), w(64)], [w(64), w(64), w(128)], [w(64), w(96), w(128)]])
        self.sa2 = SetAbstractionMsg(128, (0.4, 0.8), k(64, 128), self.sa1.out_channels,
                                     [[w(128), w(128), w(256)], [w(128), w(196), w(256)]])
        self.sa3 = SetAbstractionMsg(64, (0.2, 0.4), k(16, 32), self.sa2.out_channels,
                                     [[w(128), w(128), w(256)], [w(128), w(196), w(256)]])
        self.out_channels = self.sa3.out_channels

    def forward(self, xyz: Tensor) -> list[tuple[Tensor, Tensor]]:
        """``xyz [B, N, 3]`` -> ``[(xyz_1, f_1), (xyz_2, f_2), (xyz_3, f_3)]``, channels last."""
        l1 = self.sa1(xyz, None)
        l2 = self.sa2(*l1)
        l3 = self.sa3(*l2)
        return [l1, l2, l3]


# ---------------------------------------------------------------------------
# PointNet++ feature propagation


class FeaturePropagation(nn.Module):
    """Interpolate coarse features onto fine points, concatenate skip features, MLP.

    Parameters ``mlp_convs[j]`` (Conv1d) and ``mlp_bns[j]`` (BatchNorm1d), as
    published. The skip features come first in the concatenation.
    """

    def __init__(self, skip_channels: int, coarse_channels: int, widths: Sequence[int]):
        super().__init__()
        self.skip_channels = skip_channels
        self.mlp_convs = nn.ModuleList()
        self.mlp_bns = nn.ModuleList()
        last = skip_channels + coarse_channels
        for width in widths:
            self.mlp_convs.append(nn.Conv1d(last, width, 1))
            self.mlp_bns.append(nn.BatchNorm1d(width))
            last = width

    def skip_projection(self, skip: Tensor) -> Tensor:
        """First-layer contribution of the skip features ``[B, N, C_skip]`` (bias included)."""
        weight, bias = _layer_weights(self.mlp_convs[0], self.mlp_bns[0], not self.training)
        return _affine(skip, weight[:, : self.skip_channels], bias)

    def forward(self, coarse: Tensor, neighbours: NearestNeighbours, skip_projection: Tensor) -> Tensor:
        """``coarse [B, S, C]`` features -> ``[B, N, C_out]`` on the fine points.

        ``neighbours`` are the 3 nearest coarse points of each fine point;
        ``skip_projection`` is :meth:`skip_projection` of the skip features.
        """
        folded = not self.training
        weight, _ = _layer_weights(self.mlp_convs[0], self.mlp_bns[0], folded)
        projected = _affine(coarse, weight[:, self.skip_channels:], None)  # on the S coarse points
        pre = weighted_rows(projected, neighbours.index, neighbours.weight)
        pre = pre.add_(skip_projection) if not pre.requires_grad else pre + skip_projection
        x = _finish_layer(pre, self.mlp_bns[0], folded)
        return _mlp_rest(x, self.mlp_convs[1:], self.mlp_bns[1:], folded)


# ---------------------------------------------------------------------------
# Image branch


IMAGE_BACKBONES = ("resnet18", "mobilenet_v3_small", "efficientnet_lite0")


class ImageEncoder(nn.Module):
    """An image trunk giving ``F_I [B, C, 7, 7]`` from a ``[B, 3, 224, 224]`` image.

    ``resnet18`` is the published encoder, kept whole (its unused ``fc`` too)
    under ``model.*`` so the published state dict loads unchanged. Other
    trunks, or another ``dim``, get a 1x1 projection ``proj`` to ``dim``.
    """

    def __init__(self, backbone: str = "resnet18", dim: int = 512):
        super().__init__()
        if backbone in ("resnet18", "mobilenet_v3_small"):
            import torchvision  # only for its trunks: importing it costs about a second

        if backbone == "resnet18":
            self.model = torchvision.models.resnet18(weights=None)
            channels = 512
        elif backbone == "mobilenet_v3_small":
            self.model = torchvision.models.mobilenet_v3_small(weights=None)
            channels = 576
        elif backbone == "efficientnet_lite0":
            self.model = EfficientNetLite0()
            channels = EfficientNetLite0.FEATURE_CHANNELS
        else:
            raise ValueError(f"image_backbone: expected one of {IMAGE_BACKBONES}, got {backbone!r}")
        self.backbone = backbone
        self._folded = FoldedTrunk(backbone, self.model) if FoldedTrunk.supports(backbone) else None
        self._stages = tuple(self._build_stages())  # a tuple: not registered again
        self.frozen_stages = 0  # leading trunk stages that run without gradients, their BNs in eval mode
        self.mix_style: MixStyle | None = None  # training only: feature statistics mixed after MIX_STYLE_AFTER (set_mix_style)
        self.proj = None
        if channels != dim:
            self.proj = nn.Sequential(nn.Conv2d(channels, dim, 1, bias=False), nn.BatchNorm2d(dim), nn.ReLU(inplace=True))

    @property
    def trunk_frozen(self) -> bool:
        """Whether the whole trunk is frozen."""
        return self.frozen_stages == len(self._stages)

    def trunk_stages(self) -> list[nn.Module]:
        """The trunk as stages run one after the other, finest first (the unit of partial freezing).

        resnet18: the stem then its eight basic blocks; mobilenet_v3_small: its
        ``features``; efficientnet_lite0: the stem, its 16 blocks, the head.
        """
        return list(self._stages)

    def _build_stages(self) -> list[nn.Module]:
        m = self.model
        if self.backbone == "resnet18":
            stem = _Stages([m.conv1, m.bn1, m.relu, m.maxpool])
            return [stem, *m.layer1, *m.layer2, *m.layer3, *m.layer4]
        if self.backbone == "mobilenet_v3_small":
            return list(m.features)
        return [_Stages([m._conv_stem, m._bn0, nn.ReLU6()]), *m._blocks, _Stages([m._conv_head, m._bn1, nn.ReLU6()])]

    def set_mix_style(self, p: float) -> None:
        """In training, mix feature statistics between the batch's images with probability ``p`` after each of
        the trunk's first three stages (:class:`~iag.mixstyle.MixStyle`, :data:`MIX_STYLE_AFTER`); 0 turns it off.
        It changes no weight and no state-dict key, and evaluation never applies it."""
        self.mix_style = MixStyle(p) if p > 0 else None

    def freeze_trunk(self, frozen: bool = True, *, trainable_stages: int = 0) -> None:
        """Freeze (or release) the trunk: no gradients, and its batch norms keep their statistics.

        Used to train the rest of the network on top of pretrained features
        before fine-tuning them; ``proj`` always trains. Released with
        ``trainable_stages=N > 0``, only the last N of :meth:`trunk_stages`
        fine-tune and the ones before them stay frozen.
        """
        stages = self._stages
        if trainable_stages < 0:
            raise ValueError(f"trainable_stages: expected at least 0, got {trainable_stages}")
        if frozen:
            self.frozen_stages = len(stages)
        else:
            self.frozen_stages = max(0, len(stages) - trainable_stages) if trainable_stages else 0
        for parameter in self.model.parameters():
            parameter.requires_grad_(True)
        for stage in stages[: self.frozen_stages]:
            for parameter in stage.parameters():
                parameter.requires_grad_(False)
        self.train(self.training)

    def train(self, mode: bool = True) -> ImageEncoder:
        super().train(mode)
        if self.trunk_frozen:
            self.model.eval()
        else:
            for stage in self._stages[: self.frozen_stages]:
                stage.eval()
        return self

    def forward(self, img: Tensor) -> Tensor:
        x = self._trunk(img)
        return x if self.proj is None else self.proj(x)

    def imagenet_logits(self, img: Tensor) -> Tensor:
        """``[B, 1000]`` the trunk's own ImageNet classifier on ``img`` (average-pooled last map), without
        gradients or MixStyle; the folded trunk where nothing trains (as :meth:`forward`)."""
        with torch.no_grad():
            x = self._trunk(img, mix=False)
            return getattr(self.model, TRUNK_CLASSIFIERS[self.backbone])(x.mean(dim=(2, 3)))

    def _trunk(self, img: Tensor, mix: bool = True) -> Tensor:
        # In training with MixStyle (unless mix is off), the stages after which it mixes feature statistics (MIX_STYLE_AFTER).
        mix_after = MIX_STYLE_AFTER[self.backbone] if mix and self.mix_style is not None and self.training else ()
        if not mix_after and self._folded is not None and (self.trunk_frozen or not (self.training or torch.is_grad_enabled())):
            # Nothing to train and no gradient wanted: BatchNorms folded into their convolutions.
            with torch.no_grad():
                return self._folded(img)
        grad = torch.is_grad_enabled()
        x = img
        for index, stage in enumerate(self._stages):
            # A frozen stage runs without gradients: nothing to store for a backward pass.
            with torch.set_grad_enabled(grad and index >= self.frozen_stages):
                x = stage(x)
                if index in mix_after:
                    x = self.mix_style(x)
        return x


# Each trunk's ImageNet classifier module (under ImageEncoder.model): never used by the published network; read on
# the object box by IAG.classify_photo (IAGConfig.photo_object).
TRUNK_CLASSIFIERS = {"resnet18": "fc", "mobilenet_v3_small": "classifier", "efficientnet_lite0": "_fc"}

# Indices into ImageEncoder.trunk_stages() after which MixStyle mixes: the ends of the trunk's first three
# resolution stages (resnet18: layer1-3; mobilenet_v3_small: its 16-, 24- and 40-channel blocks;
# efficientnet_lite0: its 16-, 24- and 40-channel stages), where the statistics are still mostly style.
MIX_STYLE_AFTER = {"resnet18": (2, 4, 6), "mobilenet_v3_small": (1, 3, 6), "efficientnet_lite0": (1, 3, 5)}


class _Stages(nn.Module):
    """Modules run in order, without registering them again (they stay under their trunk's names)."""

    def __init__(self, modules: Sequence[nn.Module]):
        super().__init__()
        self._run = tuple(modules)  # a tuple: not submodules, so no second set of state-dict keys

    def forward(self, x: Tensor) -> Tensor:
        for module in self._run:
            x = module(x)
        return x

    def parameters(self, recurse: bool = True):  # noqa: D102 (the wrapped modules' parameters)
        for module in self._run:
            yield from module.parameters(recurse)

    def train(self, mode: bool = True) -> _Stages:
        for module in self._run:
            module.train(mode)
        return self


# The published network widens the object ROI by half a feature cell on the right (x2 + 0.5 on the feature map).
OBJECT_ROI_PAD_CELLS = 0.5


def region_features(feature_map: Tensor, image_size: int, sub_box: Tensor, obj_box: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Object, subject and scene features ``F_i, F_s, F_e``, each ``[B, C, 16]``.

    Follows the published network: boxes scaled by ``feature size / image
    size``; the object's scaled x2 gets +0.5; 4x4 ROI-Align with sampling
    ratio 4; the scene is the feature map with both boxes masked out, pooled
    over the whole 7x7 grid.
    """
    batch, _, height, width = feature_map.shape
    scale = width / image_size
    obj = obj_box.to(feature_map.dtype) * scale
    sub = sub_box.to(feature_map.dtype) * scale

    # Cells inside a box: rows int(y1*s+0.5):int(y2*s+0.5), columns likewise.
    grid_r = torch.arange(height, device=feature_map.device)
    grid_c = torch.arange(width, device=feature_map.device)
    mask = torch.ones(batch, 1, height, width, dtype=feature_map.dtype, device=feature_map.device)
    for box in (obj, sub):
        edges = torch.floor(box + 0.5).long()  # boxes are non-negative: floor == int()
        inside_r = (grid_r[None] >= edges[:, 1:2]) & (grid_r[None] < edges[:, 3:4])
        inside_c = (grid_c[None] >= edges[:, 0:1]) & (grid_c[None] < edges[:, 2:3])
        inside = inside_r[:, :, None] & inside_c[:, None, :]
        mask = mask.masked_fill(inside[:, None], 0.0)

    # The three kinds of region in one RoI-Align: the object and the subject with 4x4 samples per bin,
    # the scene (cells 0..6 of the masked map) with torchvision's adaptive count.
    obj_roi = torch.stack([obj[:, 0], obj[:, 1], obj[:, 2] + OBJECT_ROI_PAD_CELLS, obj[:, 3]], dim=1)
    scene = torch.cat([torch.zeros_like(obj[:, :2]), torch.full_like(obj[:, :2], 6.0)], dim=1)
    scene_h, scene_w = adaptive_grid(scene, (4, 4))
    fixed = torch.full((2 * batch,), 4, dtype=torch.long, device=feature_map.device)
    regions = roi_align_maps(
        torch.cat([feature_map, feature_map, feature_map * mask]),
        torch.cat([obj_roi, sub, scene]),
        (4, 4),
        torch.cat([fixed, scene_h]),
        torch.cat([fixed, scene_w]),
    )
    f_i, f_s, f_e = regions.split(batch)
    return f_i.flatten(2), f_s.flatten(2), f_e.flatten(2)


# ---------------------------------------------------------------------------
# Joint Region Alignment


class SelfAttention(nn.Module):
    """Multi-head self-attention as published: scores over sqrt(dim), no output projection, post-LN."""

    def __init__(self, dim: int, heads: int = 4):
        super().__init__()
        self.heads = heads
        self.query = nn.Linear(dim, dim)
        self.key = nn.Linear(dim, dim)
        self.value = nn.Linear(dim, dim)
        self.ln = nn.LayerNorm(dim)
        self.scale = 1.0 / math.sqrt(dim)  # the full width, not the head width

    def forward(self, x: Tensor) -> Tensor:
        """``x [B, L, C]`` -> ``[B, L, C]``."""
        batch, length, dim = x.shape

        def split(t: Tensor) -> Tensor:
            return t.view(batch, length, self.heads, dim // self.heads).transpose(1, 2)

        q, k, v = split(self.query(x)), split(self.key(x)), split(self.value(x))
        attn = torch.softmax(q @ k.transpose(-1, -2) * self.scale, dim=-1)
        out = (attn @ v).transpose(1, 2).reshape(batch, length, dim)
        return self.ln(out + x)


class JointRegionAlignment(nn.Module):
    """JRA: align point and image regions through their cross-similarity phi."""

    def __init__(self, dim: int = 512, heads: int = 4):
        super().__init__()
        self.to_common = nn.Sequential(
            nn.Conv1d(dim, 2 * dim, 1), nn.BatchNorm1d(2 * dim), nn.ReLU(inplace=True),
            nn.Conv1d(2 * dim, dim, 1), nn.BatchNorm1d(dim), nn.ReLU(inplace=True),
        )
        self.i_atten = SelfAttention(dim, heads)
        self.p_atten = SelfAttention(dim, heads)
        self.joint_atten = SelfAttention(dim, heads)
        self.scale = 1.0 / math.sqrt(dim)

    def common_points(self, f_p: Tensor) -> Tensor:
        """Eval mode: ``to_common(F_p)`` channels last ``[B, 64, C]``, to pass to :meth:`forward` as ``p_common``."""
        return _conv_bn_relu_last(self.to_common, f_p.transpose(1, 2))

    def forward(self, f_p: Tensor, f_i: Tensor, p_common: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """``F_p [B, C, 64]``, ``F_i [B, C, 16]`` -> ``(F_j [B, 80, C], phi [B, 64, 16])``.

        ``p_common``: :meth:`common_points` of ``f_p`` made beforehand (eval mode only), not recomputed.
        """
        if self.training:
            p = self.to_common(f_p)  # two calls: each has its own batch statistics
            i = self.to_common(f_i)
        elif p_common is not None:
            p = p_common.transpose(1, 2)
            i = _conv_bn_relu_last(self.to_common, f_i.transpose(1, 2)).transpose(1, 2)
        elif f_p.shape[0] == f_i.shape[0]:
            both = _conv_bn_relu_last(self.to_common, torch.cat([f_p, f_i], dim=2).transpose(1, 2)).transpose(1, 2)
            p, i = both[:, :, : f_p.shape[2]], both[:, :, f_p.shape[2]:]
        else:  # one side is a batch of 1 broadcast against the other: each once
            p = _conv_bn_relu_last(self.to_common, f_p.transpose(1, 2)).transpose(1, 2)
            i = _conv_bn_relu_last(self.to_common, f_i.transpose(1, 2)).transpose(1, 2)
        phi = p.transpose(1, 2) @ i * self.scale  # [B, 64, 16]
        phi_p = torch.softmax(phi, dim=1)  # over the point regions
        phi_i = torch.softmax(phi, dim=2)  # over the image regions
        i_enh = p @ phi_p  # [B, C, 16]
        p_enh = i @ phi_i.transpose(1, 2)  # [B, C, 64]
        i_ = self.i_atten(i_enh.transpose(1, 2))
        p_ = self.p_atten(p_enh.transpose(1, 2))
        return self.joint_atten(torch.cat([p_, i_], dim=1)), phi


# ---------------------------------------------------------------------------
# Affordance Revealed Module


class CrossAttention(nn.Module):
    """ARM's two cross-attentions: the joint feature queries the subject and the scene."""

    def __init__(self, dim: int = 512):
        super().__init__()
        self.proj_q = nn.Linear(dim, dim)
        self.proj_sk = nn.Linear(dim, dim)
        self.proj_sv = nn.Linear(dim, dim)
        self.proj_ek = nn.Linear(dim, dim)
        self.proj_ev = nn.Linear(dim, dim)
        self.layernorm = nn.LayerNorm(dim)  # shared by Theta_1 and Theta_2
        self.scale = 1.0 / math.sqrt(dim)

    def forward(self, f_j: Tensor, f_s: Tensor, f_e: Tensor) -> tuple[Tensor, Tensor]:
        """``F_j [B, L, C]``, ``F_s``, ``F_e [B, 16, C]`` -> ``(Theta_1, Theta_2)``, each ``[B, L, C]``."""
        q = self.proj_q(f_j)
        attn_s = torch.softmax(q @ self.proj_sk(f_s).transpose(1, 2) * self.scale, dim=-1)
        attn_e = torch.softmax(q @ self.proj_ek(f_e).transpose(1, 2) * self.scale, dim=-1)
        theta_1 = self.layernorm(f_j + attn_s @ self.proj_sv(f_s))
        theta_2 = self.layernorm(f_j + attn_e @ self.proj_ev(f_e))
        return theta_1, theta_2


class AffordanceRevealedModule(nn.Module):
    """ARM: reveal the affordance F_alpha from F_j with the subject and scene contexts."""

    def __init__(self, dim: int = 512):
        super().__init__()
        self.cross_atten = CrossAttention(dim)
        self.fusion = nn.Sequential(nn.Conv1d(2 * dim, dim, 1), nn.BatchNorm1d(dim), nn.ReLU(inplace=True))

    def forward(self, f_j: Tensor, f_s: Tensor, f_e: Tensor) -> Tensor:
        """``F_j [B, L, C]``, ``F_s``, ``F_e [B, C, 16]`` -> ``F_alpha [B, L, C]``."""
        theta_1, theta_2 = self.cross_atten(f_j, f_s.transpose(1, 2), f_e.transpose(1, 2))
        joint = torch.cat([theta_1, theta_2], dim=2)
        if not self.training:
            return _conv_bn_relu_last(self.fusion, joint)
        return self.fusion(joint.transpose(1, 2)).transpose(1, 2)


# ---------------------------------------------------------------------------
# Decoder


def swap_rows(x: Tensor, p: float) -> Tensor:
    """``x [B, C]`` with each row, with probability ``p``, replaced by the row a random permutation
    gives it (detached: no gradient flows back into the row it came from)."""
    chosen = torch.rand(x.shape[0], device=x.device) < p
    permuted = x[torch.randperm(x.shape[0], device=x.device)].detach()
    return torch.where(chosen[:, None], permuted, x)


class _SwapLastAxes(nn.Module):
    """``[B, N, C]`` <-> ``[B, C, N]``, so BatchNorm1d sees channels second."""

    def forward(self, x: Tensor) -> Tensor:
        return x.transpose(1, 2)


class Decoder(nn.Module):
    """Feature propagation back to the raw points, the heatmap head and the affordance head."""

    def __init__(self, dim: int, sa_channels: Sequence[int], width: float = 1.0, num_affordances: int = 17):
        super().__init__()

        def w(c: int) -> int:
            return max(4, int(round(c * width)))

        sa1_channels, sa2_channels = sa_channels[0], sa_channels[1]
        self.fp3 = FeaturePropagation(sa2_channels, dim, [w(768), dim])
        self.fp2 = FeaturePropagation(sa1_channels, dim, [w(768), dim])
        self.fp1 = FeaturePropagation(6, dim, [w(512), dim])
        self.out_head = nn.Sequential(
            nn.Linear(dim, 64), _SwapLastAxes(), nn.BatchNorm1d(64), _SwapLastAxes(), nn.ReLU(inplace=True),
            nn.Linear(64, 1),
        )
        self.cls_head = nn.Sequential(
            nn.Linear(2 * dim, 256), nn.BatchNorm1d(256), nn.ReLU(inplace=True),
            nn.Linear(256, num_affordances), nn.BatchNorm1d(num_affordances),
        )
        # Training only: the probability per pair that the affordance head reads g_i of another pair of
        # the batch (detached), so that it learns to classify from g_p, which the heatmap reads too.
        self.image_swap = 0.0

    def forward(
        self,
        p_align: Tensor,
        f_pa: Tensor,
        levels: Sequence[tuple[Tensor, Tensor]],
        neighbours: Sequence[NearestNeighbours],
        skips: Sequence[Tensor],
        g_i: Tensor,
    ) -> tuple[Tensor, Tensor]:
        """Decode heatmap ``[B, N]`` and logits ``[B, 17]``.

        Args:
            p_align: ``[B, 64, C]`` point part of F_j, carried up by fp3.
            f_pa: ``[B, 64, C]`` point part of F_alpha.
            levels: the point encoder's three ``(xyz, features)`` levels.
            neighbours: 3-NN of sa2 <- sa3, sa1 <- sa2, raw <- sa1.
            skips: first-layer skip projections of fp3, fp2, fp1.
            g_i: ``[B, C]`` mean of the image part of F_alpha.
        """
        up = self.fp3(p_align, neighbours[0], skips[0])
        up = self.fp2(up, neighbours[1], skips[1])
        up = self.fp1(up, neighbours[2], skips[2])  # [B, N, C]
        g_p = f_pa.mean(dim=1)
        if self.image_swap > 0 and self.cls_head.training:
            g_i = swap_rows(g_i, self.image_swap)
        logits = self.cls_head(torch.cat([g_p, g_i], dim=1))
        return self._heatmap(up, g_p), logits

    def _heatmap(self, up: Tensor, g_p: Tensor) -> Tensor:
        """``sigmoid(out_head(up * g_p))`` ``[B, N]``; at inference, g_p and the BatchNorm go into the first weight.

        ``W (u * g) = (W diag(g)) u``: one pass over ``up [B, N, C]`` fewer, the same arithmetic reassociated.
        """
        if self.training or torch.is_grad_enabled():
            return torch.sigmoid(self.out_head(up * g_p[:, None, :])).squeeze(-1)
        first, bn, last = self.out_head[0], self.out_head[2], self.out_head[5]
        weight, bias = _layer_weights(first, bn, True)
        hidden = torch.stack([_affine(u, weight * g, bias) for u, g in zip(up, g_p)])
        return torch.sigmoid(F.linear(F.relu_(hidden), last.weight, last.bias)).squeeze(-1)
