"""SynthPIAD: a generated dataset in PIAD's exact format, with known ground truth.

Procedural objects of the 23 PIAD classes (:func:`make_object`), soft
per-point affordance maps (:func:`affordance_labels`), headless renders of a
subject using an object (:func:`render_interaction`) and the dataset writer
(:func:`generate_dataset`, also ``iag-synth``).

>>> import numpy as np
>>> from iag.synth import make_object, affordance_labels
>>> mug = make_object("Mug", np.random.default_rng(0))
>>> affordance_labels(mug).shape
(2048, 17)
"""

from iag.synth.dataset import GENERATOR_VERSION, SCALES, ScaleConfig, generate_dataset, plan_lists
from iag.synth.images import render_interaction
from iag.synth.labels import affordance_labels
from iag.synth.objects import SynthObject, make_object

__all__ = [
    "generate_dataset", "plan_lists", "make_object", "affordance_labels", "render_interaction",
    "SynthObject", "ScaleConfig", "SCALES", "GENERATOR_VERSION",
]
