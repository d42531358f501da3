"""The network's inputs, as in the published test pipeline: the cloud check and PIAD
normalisation, the 224x224 ImageNet-normalised image, boxes in 224-pixel coordinates,
and resampling a cloud to the network's 2048 points.
"""

from __future__ import annotations


import numpy as np
import torch
from PIL import Image

from iag.constants import IMAGE_SIZE, IMAGENET_MEAN, IMAGENET_STD, NUM_POINTS
from iag.errors import InputError
from iag.network.ops import farthest_point_sample
from iag.data.io.boxes import BoxPair


def check_cloud(points, name: str = "points", *, min_points: int = 3) -> np.ndarray:
    """``points`` as a float64 array ``[N, 3]`` after the checks every in-memory cloud gets.

    The one cloud check of the library (normalisation, the grounder and the
    renders use it): a numpy array or tensor of numbers, shape ``[N, 3]`` with
    ``N >= min_points``, every coordinate finite.

    Raises:
        InputError: naming ``name`` and what is wrong.
    """
    if isinstance(points, torch.Tensor):
        points = points.detach().cpu().numpy()
    array = np.asarray(points)
    if array.ndim != 2 or array.shape[1] != 3 or array.dtype.kind not in "iuf":
        raise InputError(f"{name}: expected a numeric array of shape [N, 3], got {list(array.shape)} {array.dtype}")
    if array.shape[0] < min_points:
        raise InputError(f"{name}: has {array.shape[0]} points, expected at least {min_points}")
    array = array.astype(np.float64)
    if not np.isfinite(array).all():
        raise InputError(f"{name}: has NaN or infinite coordinates")
    return array


def normalize_cloud(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """PIAD normalisation: centre on the mean point, divide by the largest distance from it.

    Args:
        points: ``[N, 3]`` raw coordinates.

    Returns:
        ``(normalised [N, 3] float32, centre [3] float64, scale)`` with
        ``normalised = (points - centre) / scale``: mean zero and largest
        norm one. Computed in float64.

    Raises:
        InputError: not ``[N, 3]`` with N >= 3, NaN / infinity, or all points equal.
    """
    array = check_cloud(points)
    centre = array.mean(axis=0)
    centred = array - centre
    scale = float(np.sqrt((centred * centred).sum(axis=1)).max())
    if not scale > 0:
        raise InputError("points: all points coincide, cannot normalise a cloud of zero extent")
    return (centred / scale).astype(np.float32), centre, scale


def image_to_tensor(image: Image.Image) -> torch.Tensor:
    """The network's image input ``[3, 224, 224]`` float32.

    Resized to 224x224 with PIL's bicubic filter, the default of
    ``Image.resize`` that the published pipeline calls (no crop, aspect ratio
    not kept), scaled to ``[0, 1]``
    (``ToTensor``), then normalised with the ImageNet mean / std.
    """
    if not isinstance(image, Image.Image):
        raise InputError(f"image: expected a PIL image, got {type(image).__name__}")
    resized = image.convert("RGB").resize((IMAGE_SIZE, IMAGE_SIZE), Image.BICUBIC)
    pixels = torch.from_numpy(np.array(resized, dtype=np.uint8)).permute(2, 0, 1).float().div(255)
    mean = torch.tensor(IMAGENET_MEAN, dtype=torch.float32).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD, dtype=torch.float32).view(3, 1, 1)
    return (pixels - mean) / std


def tensor_to_pixels(tensor: torch.Tensor) -> np.ndarray:
    """``[H, W, 3]`` uint8 of an ImageNet-normalised ``[3, H, W]`` tensor: :func:`image_to_tensor` undone
    (but for its resize), rounded and clipped to 0..255."""
    if not isinstance(tensor, torch.Tensor) or tensor.dim() != 3 or tensor.shape[0] != 3:
        shape = list(tensor.shape) if isinstance(tensor, torch.Tensor) else type(tensor).__name__
        raise InputError(f"tensor: expected an image tensor [3, H, W], got {shape}")
    mean = torch.tensor(IMAGENET_MEAN, dtype=torch.float32).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD, dtype=torch.float32).view(3, 1, 1)
    pixels = (tensor.detach().float().cpu() * std + mean).mul(255).round().clamp(0, 255)
    return pixels.to(torch.uint8).permute(1, 2, 0).contiguous().numpy()


def boxes_to_network(boxes: BoxPair, image_size: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """Boxes in 224-pixel coordinates: ``(sub [4], obj [4])`` float32.

    ``x`` scales by ``224 / width`` and ``y`` by ``224 / height`` of
    ``image_size = (width, height)``, matching the resize of
    :func:`image_to_tensor`. A missing subject box is all zeros. The boxes
    should already have passed :func:`check_boxes`.
    """
    width, height = image_size
    if not (width > 0 and height > 0):
        raise InputError(f"image_size: expected a positive (width, height), got {image_size!r}")
    scale = torch.tensor([IMAGE_SIZE / width, IMAGE_SIZE / height] * 2, dtype=torch.float64)
    obj = (torch.tensor(boxes.object, dtype=torch.float64) * scale).float()
    if boxes.subject is None:
        sub = torch.zeros(4, dtype=torch.float32)
    else:
        sub = (torch.tensor(boxes.subject, dtype=torch.float64) * scale).float()
    return sub, obj


def resample_cloud(points: np.ndarray, n: int = NUM_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Bring a cloud of N points to the ``n`` points the network takes.

    Args:
        points: ``[N, 3]``, N >= 1 (normalise first, see :func:`normalize_cloud`).
        n: points wanted (2048 for the published network).

    Returns:
        ``(sampled [n, 3], index [n] int64)`` with ``sampled = points[index]``.

    - ``N == n``: the cloud as it is (``index = 0..n-1``).
    - ``N > n``: ``n`` points by farthest point sampling starting from point 0
      (deterministic: the same cloud always gives the same points), kept in
      their original order.
    - ``N < n``: every point once, in order, then repeated cyclically
      (``index[i] = i mod N``), so each point appears ``n // N`` or
      ``n // N + 1`` times and the density stays even.

    :func:`spread_to_points` takes a heatmap over the ``n`` points back to all N.
    """
    array = np.asarray(points)
    if array.ndim != 2 or array.shape[1] != 3 or array.shape[0] < 1:
        raise InputError(f"points: expected an array of shape [N, 3] with N >= 1, got {list(array.shape)}")
    if not isinstance(n, int) or n < 1:
        raise InputError(f"n: expected a positive int, got {n!r}")
    count = array.shape[0]
    if count == n:
        index = np.arange(n, dtype=np.int64)
    elif count > n:
        xyz = torch.from_numpy(np.ascontiguousarray(array, dtype=np.float32))[None]
        index = np.sort(farthest_point_sample(xyz, n)[0].numpy())
    else:
        index = np.arange(n, dtype=np.int64) % count
    return array[index], index
