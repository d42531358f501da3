"""The network's affordance probabilities read among what one object class affords.

IAG's head scores all 17 affordances, whatever the cloud is. When the
cloud's class is known (a PIAD or SynthPIAD point file names it, or the user
says it), only that class's affordances (:data:`OBJECT_AFFORDANCES`, the
paper's table) can be right; :func:`rank_in_object` ranks those, with their
probabilities renormalised to sum to 1. The network's own top-1 is unchanged
and stays the figure the benchmarks report first.
"""

from __future__ import annotations

import numpy as np

from iag.constants import AFFORDANCE_INDEX, AFFORDANCES, OBJECT_AFFORDANCES, OBJECTS
from iag.errors import InputError

__all__ = ["object_mask", "affordance_table", "rank_in_object", "top1_in_object", "a_class"]


def object_mask(object_class: str) -> np.ndarray:
    """``[17]`` bool: the affordances ``object_class`` affords, in :data:`AFFORDANCES` order.

    Raises:
        InputError: ``object_class`` is not one of PIAD's 23 classes.
    """
    names = OBJECT_AFFORDANCES.get(object_class)
    if names is None:
        raise InputError(f"object class: expected one of {', '.join(OBJECT_AFFORDANCES)}, got {object_class!r}")
    mask = np.zeros(len(AFFORDANCES), dtype=bool)
    mask[[AFFORDANCE_INDEX[name] for name in names]] = True
    return mask


def affordance_table() -> np.ndarray:
    """``[23, 17]`` bool: row k is :func:`object_mask` of ``OBJECTS[k]`` (the paper's table)."""
    return np.stack([object_mask(name) for name in OBJECTS])


def rank_in_object(probabilities: np.ndarray, object_class: str, k: int | None = None) -> tuple[tuple[str, float], ...]:
    """``object_class``'s affordances as (name, probability), best first, renormalised over them.

    ``probabilities`` is ``[17]`` (a softmax of the logits); ``k`` keeps the
    first ``k`` (all of the class's by default). Ties keep
    :data:`AFFORDANCES` order. When the class's probabilities are all 0 (an
    underflowed softmax), they share the mass equally.
    """
    probabilities = np.asarray(probabilities, dtype=np.float64)
    if probabilities.shape != (len(AFFORDANCES),):
        raise InputError(f"probabilities: expected shape ({len(AFFORDANCES)},), got {probabilities.shape}")
    index = np.flatnonzero(object_mask(object_class))
    mass = probabilities[index]
    total = mass.sum()
    shares = mass / total if total > 0 else np.full(len(index), 1.0 / len(index))
    order = np.argsort(-shares, kind="stable")[:k]
    return tuple((AFFORDANCES[index[i]], float(shares[i])) for i in order)


def top1_in_object(logits: np.ndarray, object_classes: list[str] | tuple[str, ...]) -> list[str]:
    """For ``[B, 17]`` logits and each row's class, the arg-max among that class's affordances
    (``""`` for a class outside PIAD's 23, which has no table row)."""
    logits = np.asarray(logits, dtype=np.float64)
    picked = []
    for row, object_class in zip(logits, object_classes, strict=True):
        if object_class not in OBJECT_AFFORDANCES:
            picked.append("")
            continue
        masked = np.where(object_mask(object_class), row, -np.inf)
        picked.append(AFFORDANCES[int(np.argmax(masked))])
    return picked


def a_class(object_class: str) -> str:
    """``"a Chair"``, ``"an Earphone"``: a class name with its article, for labels."""
    return f"{'an' if object_class[:1] in 'AEIOU' else 'a'} {object_class}"
