"""A slow, straightforward implementation of IAG, used only to check the fast one.

Written from ``shared/spec/IAG_REFERENCE.md`` and the state-dict manifest
alone, in the classic PointNet++ layout, so that it is an independent check
of ``iag.network.ops`` and ``iag.network.model``:

- point ops as plain loops over numpy arrays (one centre, or one fine point,
  at a time; numpy over the cloud), with the squared distance always
  computed as ``dx*dx + dy*dy + dz*dz`` in the cloud's dtype;
- ``ReferenceIAG``, an ``nn.Module`` whose state dict has exactly the keys and
  shapes of the published checkpoint, and whose forward uses those slow ops.

Nothing here is tuned for speed beyond what keeps a 2048-point forward at
B = 1 or 2 within a few seconds.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
import torchvision
from torch import nn
from torchvision.ops import roi_align

# Published sizes (spec): image 224 px, feature map 7x7, C = 512, 17 affordances.
IMAGE_SIZE = 224
DIM = 512
NUM_AFFORDANCES = 17
NUM_HEADS = 4
INTERP_EPS = 1e-8

# (centres, radii, neighbours, input feature channels, MLP per radius)
SA_LEVELS = {
    "sa1": (512, (0.1, 0.2, 0.4), (32, 64, 128), 3, ((32, 32, 64), (64, 64, 128), (64, 96, 128))),
    "sa2": (128, (0.4, 0.8), (64, 128), 320, ((128, 128, 256), (128, 196, 256))),
    "sa3": (64, (0.2, 0.4), (16, 32), 512, ((128, 128, 256), (128, 196, 256))),
}


# ----------------------------------------------------------------------------
# Slow point ops on one cloud (numpy)
# ----------------------------------------------------------------------------


def squared_distances(points: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Squared distance of every point to one centre.

    points [N, 3], centre [3] -> [N], computed as ``dx*dx + dy*dy + dz*dz``
    (left to right) in the points' dtype, so that every implementation that
    follows the same formula sees the same ties.
    """
    dx = points[:, 0] - centre[0]
    dy = points[:, 1] - centre[1]
    dz = points[:, 2] - centre[2]
    return dx * dx + dy * dy + dz * dz


def farthest_point_sample_slow(xyz: np.ndarray, n: int) -> np.ndarray:
    """Farthest point sampling from index 0.

    xyz [N, 3] -> [n] int64. Each next index is the point with the largest
    squared distance to the set chosen so far (its minimum over the chosen
    points), the first such index on ties.
    """
    chosen = [0]
    to_set = squared_distances(xyz, xyz[0])
    for _ in range(1, n):
        nxt = int(np.argmax(to_set))  # np.argmax returns the first maximum
        chosen.append(nxt)
        to_set = np.minimum(to_set, squared_distances(xyz, xyz[nxt]))
    return np.asarray(chosen, dtype=np.int64)


def radius_threshold(radius: float, dtype: np.dtype) -> np.generic:
    """``r*r`` as the comparison sees it: the float64 square rounded to the cloud's dtype.

    (This is what ``d2 <= radius ** 2`` gives in numpy and torch when ``d2``
    is a float32 array and ``radius`` a Python float.)
    """
    return np.asarray(radius * radius, dtype=dtype)[()]


def ball_query_slow(xyz: np.ndarray, centres: np.ndarray, radius: float, k: int) -> np.ndarray:
    """First K point indices within the radius of each centre.

    xyz [N, 3], centres [S, 3] -> [S, k] int64: for each centre, the first k
    indices in ascending order whose squared distance is ``<= r*r``, the
    remaining slots filled with the first qualifying index. A centre with no
    point in its ball is not defined by the spec and raises ValueError.
    """
    r2 = radius_threshold(radius, xyz.dtype)
    out = np.empty((centres.shape[0], k), dtype=np.int64)
    for s in range(centres.shape[0]):
        inside = np.flatnonzero(squared_distances(xyz, centres[s]) <= r2)
        if inside.size == 0:
            raise ValueError(f"centre {s} has no point within radius {radius}")
        picked = list(inside[:k]) + [inside[0]] * max(0, k - inside.size)
        out[s] = picked
    return out


def three_nn_slow(xyz_fine: np.ndarray, xyz_coarse: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 3 nearest coarse points of every fine point and their weights.

    xyz_fine [N, 3], xyz_coarse [S, 3] -> (indices [N, m] int64, weights
    [N, m]) with m = min(3, S): nearest by squared distance, ties to the
    lower index (a stable sort), weights ``1 / (d2 + 1e-8)`` normalised to
    sum 1. (The network always has S >= 64; fewer than 3 coarse points use
    them all.)
    """
    n, m = xyz_fine.shape[0], min(3, xyz_coarse.shape[0])
    idx = np.empty((n, m), dtype=np.int64)
    weights = np.empty((n, m), dtype=xyz_fine.dtype)
    eps = np.asarray(INTERP_EPS, dtype=xyz_fine.dtype)
    for i in range(n):
        d2 = squared_distances(xyz_coarse, xyz_fine[i])
        nearest = np.argsort(d2, kind="stable")[:m]
        recip = 1.0 / (d2[nearest] + eps)
        idx[i] = nearest
        weights[i] = recip / recip.sum()
    return idx, weights


def three_nn_interpolate_slow(
    xyz_fine: np.ndarray, xyz_coarse: np.ndarray, features: np.ndarray
) -> np.ndarray:
    """Inverse-distance interpolation from the 3 nearest coarse points.

    xyz_fine [N, 3], xyz_coarse [S, 3], features [C, S] -> [C, N].
    """
    idx, weights = three_nn_slow(xyz_fine, xyz_coarse)
    out = np.zeros((features.shape[0], xyz_fine.shape[0]), dtype=features.dtype)
    for j in range(idx.shape[1]):
        out += features[:, idx[:, j]] * weights[:, j].astype(features.dtype)
    return out


# ----------------------------------------------------------------------------
# Batched torch wrappers with the signatures of iag.network.ops
# ----------------------------------------------------------------------------


def _numpy(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().numpy()


def farthest_point_sample(xyz: torch.Tensor, n: int) -> torch.Tensor:
    """xyz [B, N, 3] -> [B, n] long, one cloud at a time."""
    out = [farthest_point_sample_slow(_numpy(cloud), n) for cloud in xyz]
    return torch.from_numpy(np.stack(out)).to(xyz.device)


def ball_query(xyz: torch.Tensor, centres: torch.Tensor, radius: float, k: int) -> torch.Tensor:
    """xyz [B, N, 3], centres [B, S, 3] -> [B, S, k] long."""
    out = [ball_query_slow(_numpy(p), _numpy(c), radius, k) for p, c in zip(xyz, centres)]
    return torch.from_numpy(np.stack(out)).to(xyz.device)


def three_nn_interpolate(
    xyz_fine: torch.Tensor, xyz_coarse: torch.Tensor, features: torch.Tensor
) -> torch.Tensor:
    """xyz_fine [B, N, 3], xyz_coarse [B, S, 3], features [B, C, S] -> [B, C, N].

    Neighbours and weights come from the slow numpy search; the weighted sum
    is done in torch so that gradients could flow through ``features``.
    """
    out = []
    for fine, coarse, feats in zip(xyz_fine, xyz_coarse, features):
        idx, w = three_nn_slow(_numpy(fine), _numpy(coarse))
        idx_t = torch.from_numpy(idx).to(feats.device)
        w_t = torch.from_numpy(w).to(device=feats.device, dtype=feats.dtype)
        acc = torch.zeros(feats.shape[0], fine.shape[0], dtype=feats.dtype, device=feats.device)
        for j in range(idx.shape[1]):
            acc = acc + feats[:, idx_t[:, j]] * w_t[:, j]
        out.append(acc)
    return torch.stack(out)


def gather(points: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """points [B, N, D], idx [B, ...] -> [B, ..., D]."""
    return torch.stack([p[i] for p, i in zip(points, idx)])


# ----------------------------------------------------------------------------
# Network blocks, classic layout
# ----------------------------------------------------------------------------


class ImageEncoder(nn.Module):
    """torchvision ResNet-18 kept whole under ``model`` (its ``fc`` is unused)."""

    def __init__(self) -> None:
        super().__init__()
        self.model = torchvision.models.resnet18(weights=None)

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        """img [B, 3, 224, 224] -> F_I [B, 512, 7, 7]: the children up to layer4."""
        x = img
        for name, child in self.model.named_children():
            if name in ("avgpool", "fc"):
                break
            x = child(x)
        return x


class SetAbstractionMSG(nn.Module):
    """PointNet++ set abstraction with multi-scale grouping, [B, C, S, K] layout."""

    def __init__(self, n_centres, radii, neighbours, in_channels, mlps) -> None:
        super().__init__()
        self.n_centres = n_centres
        self.radii = radii
        self.neighbours = neighbours
        self.conv_blocks = nn.ModuleList()
        self.bn_blocks = nn.ModuleList()
        for mlp in mlps:
            convs, bns = nn.ModuleList(), nn.ModuleList()
            last = in_channels + 3  # features, then relative xyz
            for width in mlp:
                convs.append(nn.Conv2d(last, width, 1))
                bns.append(nn.BatchNorm2d(width))
                last = width
            self.conv_blocks.append(convs)
            self.bn_blocks.append(bns)

    def forward(self, xyz: torch.Tensor, features: torch.Tensor):
        """xyz [B, N, 3], features [B, N, D] -> (centres [B, S, 3], out [B, C_out, S])."""
        centres = gather(xyz, farthest_point_sample(xyz, self.n_centres))
        outs = []
        for i, (radius, k) in enumerate(zip(self.radii, self.neighbours)):
            idx = ball_query(xyz, centres, radius, k)  # [B, S, K]
            rel_xyz = gather(xyz, idx) - centres[:, :, None, :]  # [B, S, K, 3]
            grouped = torch.cat([gather(features, idx), rel_xyz], dim=-1)  # [B, S, K, D+3]
            x = grouped.permute(0, 3, 1, 2)  # [B, D+3, S, K]
            for conv, bn in zip(self.conv_blocks[i], self.bn_blocks[i]):
                x = F.relu(bn(conv(x)), inplace=True)
            outs.append(x.max(dim=3).values)  # max over the K neighbours -> [B, C, S]
        return centres, torch.cat(outs, dim=1)


class PointEncoder(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        for name, args in SA_LEVELS.items():
            self.add_module(name, SetAbstractionMSG(*args))

    def forward(self, xyz: torch.Tensor):
        """xyz [B, N, 3] -> [(xyz_l [B, S_l, 3], features_l [B, C_l, S_l]) for l = 1, 2, 3]."""
        levels = []
        pos, feats = xyz, xyz  # sa1 takes the absolute xyz as its features
        for sa in (self.sa1, self.sa2, self.sa3):
            pos, out = sa(pos, feats)
            levels.append((pos, out))
            feats = out.transpose(1, 2)
        return levels


class SelfAttention(nn.Module):
    """4 heads, scores over sqrt(full width), no output projection, LN(out + x)."""

    def __init__(self, dim: int = DIM, heads: int = NUM_HEADS) -> None:
        super().__init__()
        self.heads = heads
        self.query = nn.Linear(dim, dim)
        self.key = nn.Linear(dim, dim)
        self.value = nn.Linear(dim, dim)
        self.ln = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [B, L, C] -> [B, L, C]."""
        width = x.shape[-1]
        head = width // self.heads
        q, k, v = self.query(x), self.key(x), self.value(x)
        outs = []
        for h in range(self.heads):
            cols = slice(h * head, (h + 1) * head)
            scores = q[..., cols] @ k[..., cols].transpose(1, 2) / math.sqrt(width)
            outs.append(torch.softmax(scores, dim=-1) @ v[..., cols])
        return self.ln(torch.cat(outs, dim=-1) + x)


class JRA(nn.Module):
    def __init__(self, dim: int = DIM) -> None:
        super().__init__()
        self.to_common = nn.Sequential(
            nn.Conv1d(dim, 2 * dim, 1),
            nn.BatchNorm1d(2 * dim),
            nn.ReLU(),
            nn.Conv1d(2 * dim, dim, 1),
            nn.BatchNorm1d(dim),
            nn.ReLU(),
        )
        self.i_atten = SelfAttention(dim)
        self.p_atten = SelfAttention(dim)
        self.joint_atten = SelfAttention(dim)

    def forward(self, F_p: torch.Tensor, F_i: torch.Tensor):
        """F_p [B, C, 64], F_i [B, C, 16] -> (F_j [B, 80, C], phi [B, 64, 16])."""
        P = self.to_common(F_p)
        I = self.to_common(F_i)
        phi = P.transpose(1, 2) @ I / math.sqrt(P.shape[1])  # [B, 64, 16]
        phi_p = torch.softmax(phi, dim=1)  # over the point regions
        phi_i = torch.softmax(phi, dim=2)  # over the image regions
        I_enh = P @ phi_p  # [B, C, 16]
        P_enh = I @ phi_i.transpose(1, 2)  # [B, C, 64]
        I_ = self.i_atten(I_enh.transpose(1, 2))
        P_ = self.p_atten(P_enh.transpose(1, 2))
        F_j = self.joint_atten(torch.cat([P_, I_], dim=1))
        return F_j, phi


class CrossAttention(nn.Module):
    def __init__(self, dim: int = DIM) -> None:
        super().__init__()
        self.proj_q = nn.Linear(dim, dim)
        self.proj_sk = nn.Linear(dim, dim)
        self.proj_sv = nn.Linear(dim, dim)
        self.proj_ek = nn.Linear(dim, dim)
        self.proj_ev = nn.Linear(dim, dim)
        self.layernorm = nn.LayerNorm(dim)

    def forward(self, F_j, F_s, F_e):
        """F_j [B, 80, C], F_s / F_e [B, 16, C] -> (Theta_1, Theta_2), each [B, 80, C]."""
        scale = math.sqrt(F_j.shape[-1])
        Q = self.proj_q(F_j)
        K_s, V_s = self.proj_sk(F_s), self.proj_sv(F_s)
        K_e, V_e = self.proj_ek(F_e), self.proj_ev(F_e)
        theta_1 = self.layernorm(F_j + torch.softmax(Q @ K_s.transpose(1, 2) / scale, dim=-1) @ V_s)
        theta_2 = self.layernorm(F_j + torch.softmax(Q @ K_e.transpose(1, 2) / scale, dim=-1) @ V_e)
        return theta_1, theta_2


class ARM(nn.Module):
    def __init__(self, dim: int = DIM) -> None:
        super().__init__()
        self.cross_atten = CrossAttention(dim)
        self.fusion = nn.Sequential(nn.Conv1d(2 * dim, dim, 1), nn.BatchNorm1d(dim), nn.ReLU())

    def forward(self, F_j, F_s, F_e):
        """F_j [B, 80, C], F_s / F_e [B, C, 16] -> F_alpha [B, 80, C]."""
        theta_1, theta_2 = self.cross_atten(F_j, F_s.transpose(1, 2), F_e.transpose(1, 2))
        fused = self.fusion(torch.cat([theta_1, theta_2], dim=-1).transpose(1, 2))
        return fused.transpose(1, 2)


class FeaturePropagation(nn.Module):
    def __init__(self, in_channels: int, mlp) -> None:
        super().__init__()
        self.mlp_convs = nn.ModuleList()
        self.mlp_bns = nn.ModuleList()
        last = in_channels
        for width in mlp:
            self.mlp_convs.append(nn.Conv1d(last, width, 1))
            self.mlp_bns.append(nn.BatchNorm1d(width))
            last = width

    def forward(self, xyz_fine, xyz_coarse, skip, coarse_features):
        """xyz_fine [B, N, 3], xyz_coarse [B, S, 3], skip [B, D1, N],
        coarse_features [B, D2, S] -> [B, mlp[-1], N]."""
        interpolated = three_nn_interpolate(xyz_fine, xyz_coarse, coarse_features)
        x = torch.cat([skip, interpolated], dim=1)  # skip features first
        for conv, bn in zip(self.mlp_convs, self.mlp_bns):
            x = F.relu(bn(conv(x)), inplace=True)
        return x


class Transpose(nn.Module):
    """Swaps the last two axes (lets BatchNorm1d act on the channels of [B, N, C])."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.transpose(1, 2)


class Decoder(nn.Module):
    def __init__(self, dim: int = DIM) -> None:
        super().__init__()
        self.fp3 = FeaturePropagation(512 + dim, (768, 512))
        self.fp2 = FeaturePropagation(320 + 512, (768, 512))
        self.fp1 = FeaturePropagation(6 + 512, (512, 512))
        self.out_head = nn.Sequential(
            nn.Linear(dim, dim // 8),
            Transpose(),
            nn.BatchNorm1d(dim // 8),
            Transpose(),
            nn.ReLU(),
            nn.Linear(dim // 8, 1),
        )
        self.cls_head = nn.Sequential(
            nn.Linear(2 * dim, dim // 2),
            nn.BatchNorm1d(dim // 2),
            nn.ReLU(),
            nn.Linear(dim // 2, NUM_AFFORDANCES),
            nn.BatchNorm1d(NUM_AFFORDANCES),
        )


class ReferenceOutput(NamedTuple):
    heatmap: torch.Tensor  # [B, N]
    logits: torch.Tensor  # [B, 17]
    similarity: torch.Tensor  # [B, 64, 16], phi
    f_ia: torch.Tensor  # [B, C, 16]
    i_align: torch.Tensor  # [B, C, 16]


# ----------------------------------------------------------------------------
# The whole network
# ----------------------------------------------------------------------------


def scene_mask(obj_box: torch.Tensor, sub_box: torch.Tensor, size: int, scale: float) -> torch.Tensor:
    """[B, size, size] mask: 1 except inside the scaled object and subject boxes.

    A box covers rows ``int(y1*s+0.5):int(y2*s+0.5)`` and columns
    ``int(x1*s+0.5):int(x2*s+0.5)`` (arithmetic in the boxes' float32).
    """
    mask = torch.ones(obj_box.shape[0], size, size, dtype=torch.float32, device=obj_box.device)
    for b in range(obj_box.shape[0]):
        for box in (obj_box[b], sub_box[b]):
            x1, y1, x2, y2 = (int((v * scale + 0.5).item()) for v in box)
            mask[b, y1:y2, x1:x2] = 0
    return mask


class ReferenceIAG(nn.Module):
    """The published IAG network, written plainly; state dict = the published checkpoint's."""

    def __init__(self) -> None:
        super().__init__()
        self.img_encoder = ImageEncoder()
        self.point_encoder = PointEncoder()
        self.JRA = JRA()
        self.ARM = ARM()
        self.decoder = Decoder()

    def region_features(self, F_I, sub_box, obj_box):
        """F_I [B, C, 7, 7], boxes [B, 4] in 224 px -> F_i, F_s, F_e each [B, C, 16]."""
        B, C, h, _ = F_I.shape
        s = h / IMAGE_SIZE
        batch = torch.arange(B, dtype=F_I.dtype, device=F_I.device)[:, None]
        obj = obj_box.to(F_I.dtype) * s
        obj = torch.cat([obj[:, :2], obj[:, 2:3] + 0.5, obj[:, 3:4]], dim=1)  # +0.5 on x2 only
        sub = sub_box.to(F_I.dtype) * s
        F_i = roi_align(F_I, torch.cat([batch, obj], 1), output_size=(4, 4), sampling_ratio=4)
        F_s = roi_align(F_I, torch.cat([batch, sub], 1), output_size=(4, 4), sampling_ratio=4)
        mask = scene_mask(obj_box.to(torch.float32), sub_box.to(torch.float32), h, s)
        whole = torch.tensor([[0.0, 0.0, h - 1.0, h - 1.0]], dtype=F_I.dtype, device=F_I.device)
        F_e = roi_align(F_I * mask[:, None].to(F_I.dtype), torch.cat([batch, whole.expand(B, 4)], 1),
                        output_size=(4, 4))
        return F_i.reshape(B, C, 16), F_s.reshape(B, C, 16), F_e.reshape(B, C, 16)

    def stages(self, img, xyz, sub_box, obj_box) -> dict[str, torch.Tensor]:
        """Every intermediate of the forward, by the spec's names, for locating differences.

        img [B, 3, 224, 224], xyz [B, 3, N], sub_box / obj_box [B, 4].
        """
        out: dict[str, torch.Tensor] = {}
        out["F_I"] = F_I = self.img_encoder(img)
        F_i, F_s, F_e = self.region_features(F_I, sub_box, obj_box)
        out.update(F_i=F_i, F_s=F_s, F_e=F_e)

        points = xyz.transpose(1, 2).contiguous()  # [B, N, 3]
        (xyz1, f1), (xyz2, f2), (xyz3, f3) = self.point_encoder(points)
        out.update(xyz1=xyz1, f1=f1, xyz2=xyz2, f2=f2, xyz3=xyz3, F_p=f3)

        F_j, phi = self.JRA(f3, F_i)
        out.update(F_j=F_j, phi=phi)
        F_alpha = self.ARM(F_j, F_s, F_e)
        out["F_alpha"] = F_alpha

        n_p = f3.shape[2]
        P_align, I_align = F_j[:, :n_p], F_j[:, n_p:]
        F_pa, F_ia = F_alpha[:, :n_p], F_alpha[:, n_p:]
        dec = self.decoder
        up3 = dec.fp3(xyz2, xyz3, f2, P_align.transpose(1, 2))
        up2 = dec.fp2(xyz1, xyz2, f1, up3)
        up1 = dec.fp1(points, xyz1, torch.cat([xyz, xyz], dim=1), up2)
        out.update(up3=up3, up2=up2, up1=up1)
        g_p, g_i = F_pa.mean(dim=1), F_ia.mean(dim=1)
        out["logits"] = dec.cls_head(torch.cat([g_p, g_i], dim=1))
        scores = dec.out_head((up1 * g_p[:, :, None]).transpose(1, 2))  # [B, N, 1]
        out["heatmap"] = torch.sigmoid(scores[..., 0])
        out["f_ia"] = F_ia.transpose(1, 2)
        out["i_align"] = I_align.transpose(1, 2)
        return out

    def forward(self, img, xyz, sub_box, obj_box) -> ReferenceOutput:
        """img [B, 3, 224, 224], xyz [B, 3, N], sub_box / obj_box [B, 4] -> ReferenceOutput."""
        st = self.stages(img, xyz, sub_box, obj_box)
        return ReferenceOutput(st["heatmap"], st["logits"], st["phi"], st["f_ia"], st["i_align"])


# ----------------------------------------------------------------------------
# Test inputs and weights
# ----------------------------------------------------------------------------


def piad_normalise(points: np.ndarray) -> np.ndarray:
    """[N, 3] -> [N, 3]: subtract the mean point, divide by the largest distance from it."""
    centred = points - points.mean(axis=0)
    return (centred / np.sqrt((centred**2).sum(axis=1)).max()).astype(np.float32)


def random_cloud(rng: np.random.Generator, n: int = 2048) -> np.ndarray:
    """A PIAD-normalised [n, 3] float32 cloud: points on an ellipsoid and a box, unevenly."""
    shell = rng.normal(size=(n // 2, 3))
    shell /= np.linalg.norm(shell, axis=1, keepdims=True)
    shell *= rng.uniform(0.3, 1.0, size=3)
    box = rng.uniform(-0.5, 0.5, size=(n - n // 2, 3))
    box[np.arange(box.shape[0]), rng.integers(0, 3, box.shape[0])] = rng.choice([-0.5, 0.5], box.shape[0])
    box = box * rng.uniform(0.2, 0.8, size=3) + rng.uniform(-0.6, 0.6, size=3)
    cloud = np.concatenate([shell, box])
    return piad_normalise(cloud)


def random_boxes(rng: np.random.Generator, batch: int, size: int = IMAGE_SIZE) -> np.ndarray:
    """[batch, 4] valid x1, y1, x2, y2 boxes in pixels, at least 10 px wide and tall."""
    boxes = np.empty((batch, 4), dtype=np.float32)
    for b in range(batch):
        x1, y1 = rng.uniform(0, size - 20, size=2)
        x2 = rng.uniform(x1 + 10, size)
        y2 = rng.uniform(y1 + 10, size)
        boxes[b] = (x1, y1, x2, y2)
    return boxes


def random_inputs(seed: int, batch: int, n: int = 2048, zero_subject: tuple[int, ...] = ()):
    """(img [B,3,224,224], xyz [B,3,n], sub_box [B,4], obj_box [B,4]) as torch float32."""
    rng = np.random.default_rng(seed)
    xyz = np.stack([random_cloud(rng, n).T for _ in range(batch)])
    img = rng.normal(size=(batch, 3, IMAGE_SIZE, IMAGE_SIZE)).astype(np.float32)
    sub = random_boxes(rng, batch)
    sub[list(zero_subject)] = 0.0
    obj = random_boxes(rng, batch)
    return tuple(torch.from_numpy(np.ascontiguousarray(a)) for a in (img, xyz, sub, obj))


def randomised_reference(seed: int, calibration_batches: int = 2, calibration_points: int = 2048) -> ReferenceIAG:
    """A ReferenceIAG with random weights and non-trivial BatchNorm statistics, in eval mode.

    Affine BN parameters are drawn at random, then a few train-mode forwards on
    random inputs set the running statistics to the activations' own (so that
    nothing saturates), and finally the statistics are perturbed so that they
    are not exactly the batch's.
    """
    torch.manual_seed(seed)
    model = ReferenceIAG()
    gen = torch.Generator().manual_seed(seed)
    bns = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    with torch.no_grad():
        for bn in bns:
            bn.weight.copy_(torch.empty_like(bn.weight).uniform_(0.6, 1.4, generator=gen))
            bn.bias.copy_(torch.empty_like(bn.bias).normal_(0.0, 0.1, generator=gen))
            bn.momentum = None  # cumulative average over the calibration batches
        for ln in (m for m in model.modules() if isinstance(m, nn.LayerNorm)):
            ln.weight.copy_(torch.empty_like(ln.weight).uniform_(0.6, 1.4, generator=gen))
            ln.bias.copy_(torch.empty_like(ln.bias).normal_(0.0, 0.1, generator=gen))
        model.train()
        for i in range(calibration_batches):
            model(*random_inputs(seed * 1000 + i, batch=2, n=calibration_points, zero_subject=(1,)))
        for bn in bns:
            bn.running_mean.add_(torch.empty_like(bn.running_mean).normal_(0.0, 0.05, generator=gen))
            bn.running_var.mul_(torch.empty_like(bn.running_var).uniform_(0.8, 1.25, generator=gen))
            bn.momentum = 0.1
    return model.eval()
