"""What ``iag-render`` and its ``page`` mode both read from their command lines: boxes, pair indices, the device,
and the models' predictions on a batch of test pairs.

Imports are inside the functions: ``--help`` stays quick without torch.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


def default_boxes(image: Path, flag: str) -> Path:
    """The LabelMe JSON of an image: beside it, or in a PIAD tree's ``Box/`` folder (``Img/`` -> ``Box/``)."""
    from iag.errors import InputError

    candidates = [image.with_suffix(".json")]
    parts = list(image.with_suffix(".json").parts)
    for i in range(len(parts) - 2, -1, -1):
        if parts[i] == "Img":
            candidates.append(Path(*parts[:i], "Box", *parts[i + 1 :]))
            break
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    shown = " or ".join(str(c) for c in candidates)
    raise InputError(f"{flag}: not given and {shown} does not exist (pass a LabelMe JSON or 'x1,y1,x2,y2[;...]')")


def read_boxes(text: str | Path):
    from iag.data.io import parse_box_string, read_labelme_boxes

    path = Path(text)
    if path.suffix.lower() == ".json" or path.is_file():
        return read_labelme_boxes(path)
    return parse_box_string(str(text))


def parse_indices(text: str, count: int) -> list[int]:
    from iag.errors import InputError

    indices = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            value = int(part)
        except ValueError:
            raise InputError(f"--indices: {part!r} is not an integer (expected e.g. 0,5,9)") from None
        if not 0 <= value < count:
            raise InputError(f"--indices: {value} is out of range; the test set has {count} pairs (0..{count - 1})")
        indices.append(value)
    if not indices:
        raise InputError("--indices: expected at least one index, e.g. 0,5,9")
    return indices


def spread_indices(count: int, total: int) -> list[int]:
    """``count`` indices spread evenly over ``0..total-1`` (all when count >= total)."""
    import numpy as np

    if count >= total:
        return list(range(total))
    return sorted({int(i) for i in np.linspace(0, total - 1, count).round()})


def check_device(name: str):
    """``--device`` as a torch device. Raises InputError: not a device, or CUDA asked for where there is none."""
    import torch

    from iag.errors import InputError

    try:
        device = torch.device(name)
    except RuntimeError:
        raise InputError(f"--device: {name!r} is not a device (expected cpu, cuda or cuda:K)") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"--device {name}: no CUDA device is available here (use --device cpu)")
    return device


def pair_predictions(batch, models, device) -> list[tuple[Any, Any]]:
    """``[(heatmaps [B, N], probabilities [B, 17])]`` numpy, one per model, for a collated batch of test pairs."""
    import torch

    predictions = []
    for model in models:
        with torch.inference_mode():
            out = model(
                batch["img"].to(device), batch["points"][:, 0].to(device),
                batch["sub_box"].to(device), batch["obj_box"].to(device), batch["image_aspect"].to(device),
                batch["body"].to(device) if "body" in batch else None,
            )
        predictions.append((out.heatmap.float().cpu().numpy(), torch.softmax(out.logits.float(), 1).cpu().numpy()))
    return predictions
