"""The logits read among one object class's affordances: masks, renormalised ranks, the arg-max per row."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from iag.affordances import a_class, object_mask, rank_in_object, top1_in_object
from iag.constants import AFFORDANCES, OBJECT_AFFORDANCES
from iag.errors import InputError


def test_masks_follow_the_papers_table():
    for object_class, names in OBJECT_AFFORDANCES.items():
        mask = object_mask(object_class)
        assert mask.dtype == bool and mask.shape == (17,)
        assert [AFFORDANCES[k] for k in np.flatnonzero(mask)] == sorted(names, key=AFFORDANCES.index)
    with pytest.raises(InputError, match="'Sofa'"):
        object_mask("Sofa")


def test_rank_equals_a_softmax_over_the_class_logits():
    """Renormalising a softmax over a subset is the softmax of the subset's logits."""
    rng = np.random.default_rng(0)
    for object_class, names in OBJECT_AFFORDANCES.items():
        logits = rng.normal(0, 3, 17)
        probabilities = torch.softmax(torch.from_numpy(logits), 0).numpy()
        own = torch.softmax(torch.tensor([logits[AFFORDANCES.index(n)] for n in names]), 0).numpy()
        expected = sorted(zip(names, own, strict=True), key=lambda pair: -pair[1])
        ranked = rank_in_object(probabilities, object_class)
        assert [name for name, _ in ranked] == [name for name, _ in expected]
        assert [p for _, p in ranked] == pytest.approx([p for _, p in expected], abs=1e-12)
        assert rank_in_object(probabilities, object_class, 1) == ranked[:1]
        assert top1_in_object(logits[None], [object_class]) == [ranked[0][0]]


def test_rank_ties_zero_mass_and_bad_shapes():
    flat = np.full(17, 1 / 17)
    assert [n for n, _ in rank_in_object(flat, "Bag")] == ["grasp", "contain", "lift", "open"]  # AFFORDANCES order
    zero = np.zeros(17)
    zero[AFFORDANCES.index("press")] = 1.0  # all the mass outside Chair's two
    assert rank_in_object(zero, "Chair") == (("sit", 0.5), ("move", 0.5))
    with pytest.raises(InputError, match="shape"):
        rank_in_object(np.ones(16), "Chair")


def test_top1_per_row_and_unknown_classes():
    logits = np.zeros((3, 17))
    logits[:, AFFORDANCES.index("press")] = 9.0  # the network's top-1, afforded by none but Laptop and Keyboard
    logits[0, AFFORDANCES.index("lift")] = 2.0
    logits[1, AFFORDANCES.index("move")] = 1.0
    assert top1_in_object(logits, ["Bag", "Chair", "Sofa"]) == ["lift", "move", ""]
    assert top1_in_object(logits[:1], ["Keyboard"]) == ["press"]
    with pytest.raises(ValueError):
        top1_in_object(logits, ["Bag"])  # one class per row


def test_article():
    assert a_class("Chair") == "a Chair" and a_class("Earphone") == "an Earphone"
