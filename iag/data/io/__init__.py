"""Readers for everything a user hands the network, and the preprocessing the spec fixes.

A package whose modules are its sections (every name below is importable
from ``iag.data.io``; limits and formats are read from their own modules):

- :mod:`iag.data.io.sources`: a path or an upload ``(bytes, filename)``, byte caps.
- :mod:`iag.data.io.piad_points`: PIAD point files.
- :mod:`iag.data.io.boxes`: LabelMe boxes, box strings, box checks.
- :mod:`iag.data.io.images`: images.
- :mod:`iag.data.io.clouds`: clouds and meshes of any supported format.
- :mod:`iag.data.io.preprocessing`: the network's inputs (cloud check, normalisation,
  image tensor, boxes in network pixels, resampling).
- :mod:`iag.data.io.spreading`: a heatmap back onto every point of the file.
- :mod:`iag.data.io.ply`: the one PLY writer.

Readers (numpy, PIL, trimesh):

- :func:`read_piad_points`: a PIAD point file (``SHAPE_ID CLASS x y z a_1..a_17``).
- :func:`read_labelme_boxes`: a LabelMe JSON with ``object`` / ``subject`` rectangles.
- :func:`parse_box_string`: ``x1,y1,x2,y2[;x1,y1,x2,y2]`` (object, then subject).
- :func:`load_image`: JPEG, PNG, WebP and other raster formats PIL reads
  without outside programs, with byte and pixel caps checked before decoding.
- :func:`read_cloud` / :func:`read_cloud_with_labels`: a PIAD point file,
  ``.xyz``/``.txt`` columns, ``.npy``/``.npz`` arrays, or a mesh / cloud that
  trimesh reads (``.ply .obj .off .stl .glb``; meshes are sampled);
  ``up="z"`` turns a z-up file y-up (:mod:`iag.data.orientation`).

Every reader takes a path or, for uploads, ``(bytes, filename)``; an upload's
filename only picks the format (by its suffix) and names the input in
messages, it is never opened as a path. Bad input raises
:class:`~iag.errors.FileFormatError` (file and, for text, the 1-based line)
or :class:`~iag.errors.InputError` (boxes, arrays).

Preprocessing (as in the published network's test pipeline):

- :func:`check_box` / :func:`check_boxes`: boxes inside the image, not degenerate.
- :func:`normalize_cloud`: PIAD normalisation (centre on the mean point,
  divide by the largest distance from it).
- :func:`image_to_tensor`: resize to 224x224 (bicubic, no crop), ``ToTensor``,
  ImageNet mean/std; :func:`tensor_to_pixels` undoes the normalisation.
- :func:`boxes_to_network`: boxes from image pixels to 224-pixel coordinates.
- :func:`resample_cloud` / :func:`spread_to_points`: clouds of other than 2048
  points go to the network as 2048 points and the heatmap comes back to every
  original point.
"""

from iag.data.io.boxes import (
    Box,
    BoxPair,
    check_box,
    check_boxes,
    parse_box_string,
    read_labelme_boxes,
)
from iag.data.io.clouds import (
    CLOUD_SUFFIXES,
    MESH_SUFFIXES,
    LoadedCloud,
    read_cloud,
    read_cloud_with_labels,
)
from iag.data.io.images import load_image
from iag.data.io.ply import point_ply_bytes
from iag.data.io.piad_points import PiadCloud, read_piad_points
from iag.data.io.preprocessing import (
    boxes_to_network,
    check_cloud,
    image_to_tensor,
    normalize_cloud,
    resample_cloud,
    tensor_to_pixels,
)
from iag.data.io.spreading import SpreadWeights, spread_to_points, spread_weights

__all__ = [
    "Box",
    "BoxPair",
    "PiadCloud",
    "LoadedCloud",
    "CLOUD_SUFFIXES",
    "MESH_SUFFIXES",
    "read_piad_points",
    "read_labelme_boxes",
    "parse_box_string",
    "load_image",
    "read_cloud",
    "read_cloud_with_labels",
    "check_box",
    "check_boxes",
    "check_cloud",
    "normalize_cloud",
    "image_to_tensor",
    "tensor_to_pixels",
    "boxes_to_network",
    "resample_cloud",
    "SpreadWeights",
    "spread_weights",
    "spread_to_points",
    "point_ply_bytes",
]
