"""benchmarks/gate_reading.py: its three readings of a gate's outputs, against loops written by hand."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

from iag.affordances import object_mask
from iag.constants import AFFORDANCES, OBJECTS
from iag.model import IAG, IAGConfig

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from gate_reading import read  # noqa: E402

AFFORDS = torch.from_numpy(np.stack([object_mask(name) for name in OBJECTS]))


def _outputs(seed: int, k: int = 64) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(k, len(AFFORDANCES), generator=g) * 3, torch.randn(k, len(OBJECTS), generator=g) * 2


def _by_hand(logits: torch.Tensor, objects: torch.Tensor) -> dict[str, list[int]]:
    out = {"mixture": [], "likeliest_class": [], "joint": []}
    for l, o in zip(logits.double().tolist(), objects.double().tolist()):
        p = np.exp(np.array(o) - max(o))
        p /= p.sum()
        mixture = np.zeros(len(AFFORDANCES))
        best_term, best_a = -1.0, -1
        for c, name in enumerate(OBJECTS):
            allowed = np.flatnonzero(object_mask(name))
            e = np.exp(np.array(l)[allowed] - max(np.array(l)[allowed]))
            e /= e.sum()
            for a, share in zip(allowed, e):
                mixture[a] += p[c] * share
                if p[c] * share > best_term:
                    best_term, best_a = p[c] * share, int(a)
        top = int(np.argmax(p))
        allowed = np.flatnonzero(object_mask(OBJECTS[top]))
        out["mixture"].append(int(np.argmax(mixture)))
        out["likeliest_class"].append(int(allowed[np.argmax(np.array(l)[allowed])]))
        out["joint"].append(best_a)
    return out


def test_the_three_readings_match_loops_by_hand():
    logits, objects = _outputs(0)
    expected = _by_hand(logits, objects)
    for reading, indices in expected.items():
        assert read(reading, logits, objects, AFFORDS).tolist() == indices, reading
    # On these draws the readings do differ somewhere, so the comparison above can tell them apart.
    assert expected["mixture"] != expected["likeliest_class"] or expected["mixture"] != expected["joint"]


def test_the_mixture_reading_is_the_models_gate():
    model = IAG(IAGConfig(object_gate=True, image_backbone="mobilenet_v3_small", dim=64, point_width=0.125, group_scale=0.25)).eval()
    logits, objects = _outputs(1)
    assert torch.equal(read("mixture", logits, objects, model.affords), model.gate(logits, objects).argmax(1))


def test_a_sure_gate_makes_the_readings_agree():
    logits, objects = _outputs(2)
    objects = objects * 1e3  # one class holds all the mass
    indices = [read(reading, logits, objects, AFFORDS) for reading in ("mixture", "likeliest_class", "joint")]
    assert torch.equal(indices[0], indices[1]) and torch.equal(indices[0], indices[2])
