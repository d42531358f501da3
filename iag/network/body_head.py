"""The body head: what the hands and the body say about the affordance.

It reads the body feature of a photo (:func:`iag.data.keypoints.body_feature`: pose and hand keypoints
about the object box) and gives affordance logits ``[B, 17]``; :meth:`iag.network.model.IAG.gate` reads
them among what the object affords, and the model adds them, weighted, to the affordance head's
(``IAGConfig.body_cue``). It is trained apart from the network, on SynthPIAD renders read by the same
keypoint models (:func:`iag.train.body.fit_body_head`).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from iag.constants import AFFORDANCES, BODY_FEATURES
from iag.network.layers import RowLinear

__all__ = ["BodyHead", "BODY_HIDDEN"]

BODY_HIDDEN = 64


class BodyHead(nn.Module):
    """``[B, BODY_FEATURES]`` body features -> ``[B, 17]`` affordance logits.

    The features are standardised by ``mean`` and ``std`` (buffers saved with the weights, fitted on the
    training features), then a two-layer perceptron.
    """

    def __init__(self, features: int = BODY_FEATURES, hidden: int = BODY_HIDDEN, num_affordances: int = len(AFFORDANCES)):
        super().__init__()
        self.register_buffer("mean", torch.zeros(features))
        self.register_buffer("std", torch.ones(features))
        self.net = nn.Sequential(RowLinear(features, hidden), nn.ReLU(inplace=True), nn.Dropout(0.2),
                                 RowLinear(hidden, num_affordances))

    def forward(self, body: Tensor) -> Tensor:
        return self.net((body - self.mean) / self.std)
