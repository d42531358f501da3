"""The IAG network: point ops, the point and image branches, JRA, ARM, the decoder, the model and its checkpoints.

``ops`` (farthest point sampling, ball query, interpolation), ``grouped_mlp`` and ``layers`` (the point
branch's kernels), ``backbones`` and ``folded_trunk`` (image trunks), ``image_ops`` (ROI align),
``point_branch``, ``image_encoder``, ``jra``, ``arm``, ``decoder``, ``model`` (:class:`~iag.network.model.IAG`)
and ``checkpoint`` (reading the published checkpoints and ours). Nothing here knows about training or files
of datasets.
"""
