"""The model a run trains: the IAG of its config, with pretrained weights in the image trunk when asked.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import torchvision

from iag.network.checkpoint import (
    checkpoint_config,
    load_weights,
    read_checkpoint,
    read_state_dict,
    strip_ddp_prefix,
    weight_mismatches,
)
from iag.network.backbones import PRETRAINED_PACKAGES, pretrained_trunk_file
from iag.errors import CheckpointError, InputError
from iag.network.model import IAG
from iag.network.image_encoder import TRUNK_CLASSIFIERS
from iag.train.config import TrainConfig

log = logging.getLogger(__name__)


# The key prefix of each image trunk's classifier in its state dict.
_TRUNK_CLASSIFIERS = {backbone: f"{name}." for backbone, name in TRUNK_CLASSIFIERS.items()}


def load_image_weights(model: IAG, spec: str) -> None:
    """Load pretrained weights into the image trunk.

    Args:
        model: the IAG whose ``img_encoder.model`` (a torchvision resnet18 or
            mobilenet_v3_small) receives them.
        spec: ``"none"`` (keep the initialisation), ``"imagenet"`` (for
            ``efficientnet_lite0`` the weights its registry package ships, see
            :mod:`iag.network.backbones`; for torchvision's trunks their ImageNet weights,
            downloaded or read from torch's cache) or the path of a state-dict
            file for that trunk. The classifier keys (``fc.*`` / ``classifier.*``
            / ``_fc.*``) are ignored.

    Raises:
        InputError: the download failed or the file does not exist.
        CheckpointError: the file is unreadable or does not fit the trunk.
    """
    if spec in ("", "none"):
        return
    encoder = model.img_encoder
    backbone = encoder.backbone
    classifier = _TRUNK_CLASSIFIERS[backbone]
    if spec == "imagenet" and backbone in PRETRAINED_PACKAGES:
        spec = str(pretrained_trunk_file(backbone))
    if spec == "imagenet":
        weights = {
            "resnet18": torchvision.models.ResNet18_Weights.IMAGENET1K_V1,
            "mobilenet_v3_small": torchvision.models.MobileNet_V3_Small_Weights.IMAGENET1K_V1,
        }[backbone]
        try:
            state = weights.get_state_dict(progress=False, check_hash=True)
        except (OSError, RuntimeError, ValueError) as exc:
            raise InputError(
                f"image_weights: imagenet: could not download {weights.url} ({exc}); fetch that file where the "
                f"network allows and pass it: --image-weights PATH (a torchvision {backbone} state dict)"
            ) from None
        source: str | Path = weights.url
        state = strip_ddp_prefix(state, source)
    else:
        source = Path(spec).expanduser()
        state = _read_trunk_file(source, f"none, imagenet or a torchvision {backbone} state-dict file")
    expected = encoder.model.state_dict()
    trunk = [k for k in expected if not k.startswith(classifier)]
    problems = weight_mismatches({k: expected[k] for k in trunk}, state, ignored=(classifier,), against="trunk")
    if problems:
        raise CheckpointError(source, f"does not fit torchvision's {backbone} trunk: {problems}")
    merged = dict(expected)
    merged.update({k: state[k] for k in trunk})
    encoder.model.load_state_dict(merged, strict=True)
    log.info("image trunk %s: loaded %d tensors from %s", backbone, len(trunk), source)


def load_imagenet_classifier(model: IAG, spec: str = "imagenet") -> None:
    """Load the image trunk's ImageNet classifier (``_fc.*`` / ``fc.*`` / ``classifier.*``), which
    :meth:`~iag.network.model.IAG.classify_photo` reads on the object box (``IAGConfig.photo_object``).

    Args:
        model: the IAG whose trunk receives it; the trunk itself is checked against the file too, for
            the classifier only makes sense on the features it was trained with.
        spec: ``"imagenet"`` (the weights an installed registry package ships, :mod:`iag.network.backbones`) or
            the path of a state-dict file for that trunk.

    Raises:
        InputError: no such file, or the package is not installed.
        CheckpointError: the file is unreadable, lacks the classifier, or its trunk is not this model's.
    """
    encoder = model.img_encoder
    backbone = encoder.backbone
    classifier = _TRUNK_CLASSIFIERS[backbone]
    source = pretrained_trunk_file(backbone) if spec == "imagenet" else Path(spec).expanduser()
    state = _read_trunk_file(source, f"imagenet or a {backbone} state-dict file")
    expected = encoder.model.state_dict()
    problems = weight_mismatches(expected, state, against="trunk")
    if problems:
        raise CheckpointError(source, f"does not fit the {backbone} trunk and its ImageNet classifier: {problems}")
    drift = max(float((expected[k].float() - state[k].float()).abs().max()) for k in expected
                if not k.startswith(classifier) and expected[k].is_floating_point())
    if drift > 1e-2:
        raise CheckpointError(source, f"this model's {backbone} trunk is not the one in the file (weights differ by up to "
                                      f"{drift:.3g}): its ImageNet classifier would read other features")
    encoder.model.load_state_dict({**expected, **{k: state[k] for k in expected if k.startswith(classifier)}}, strict=True)
    log.info("image trunk %s: ImageNet classifier loaded from %s", backbone, source)


def _read_trunk_file(source: Path, expected: str) -> dict:
    """The state dict in ``source`` (a DDP prefix removed); an :class:`InputError` saying ``expected`` when it is missing."""
    if not source.is_file():
        raise InputError(f"image_weights: {source}: no such file; expected {expected}")
    return strip_ddp_prefix(read_state_dict(source), source)


def build_model(config: TrainConfig) -> IAG:
    """A fresh IAG of ``config``'s architecture with its image weights; the unused classifier frozen."""
    model = IAG(config.model_config())
    load_image_weights(model, config.image_weights)
    if config.init:
        # Weights only: the optimizer, schedule and step start afresh (unlike --resume).
        init = read_checkpoint(config.init)
        init_config = checkpoint_config(init, config.init)
        if init_config == model.config:
            load_weights(model, init["model"], config.init)
            log.info("weights initialised from %s", config.init)
        elif dataclasses.replace(
            init_config, image_backbone=model.config.image_backbone, object_gate=model.config.object_gate,
            photo_object=model.config.photo_object,
        ) == model.config and (init_config.image_backbone, init_config.object_gate) != (
            model.config.image_backbone, model.config.object_gate
        ):
            # Another image trunk, or an object head added or taken away: the rest starts from the checkpoint,
            # the trunk (and its projection) from image_weights, an object head the checkpoint lacks fresh.
            fresh = []
            if init_config.image_backbone != model.config.image_backbone:
                fresh.append("img_encoder.")
            if init_config.object_gate != model.config.object_gate:
                fresh.append("object_head.")
            state = {k: v for k, v in init["model"].items() if not k.startswith(tuple(fresh))}
            own = {k: v for k, v in model.state_dict().items() if k.startswith(tuple(fresh))}
            load_weights(model, {**state, **own}, config.init)
            log.info("weights initialised from %s, but for %s (the checkpoint's model: %s)", config.init,
                     ", ".join(p.rstrip(".") for p in fresh), init_config)
        elif dataclasses.replace(init_config, photo_object=model.config.photo_object) == model.config:
            # The photo's reading added or taken away: it has no weights of its own (the trunk's classifier is there either way).
            load_weights(model, init["model"], config.init)
            log.info("weights initialised from %s (the photo's reading %s)", config.init,
                     "added" if model.config.photo_object else "taken away")
        else:
            raise CheckpointError(
                config.init, f"init: the checkpoint's model {init_config} differs from this run's {model.config}"
            )
    if model.config.photo_object and not (config.init and init_config.photo_object):
        load_imagenet_classifier(model)
    _freeze_classifier(model)
    return model


def set_trunk_frozen(model: IAG, frozen: bool, trainable_stages: int = 0) -> None:
    """Freeze or release the image trunk for training; its unused classifier stays frozen.

    Released with ``trainable_stages=N > 0``, only the trunk's last N stages
    (:meth:`~iag.network.image_encoder.ImageEncoder.trunk_stages`) fine-tune.
    """
    encoder = model.img_encoder
    before = encoder.frozen_stages
    encoder.freeze_trunk(frozen, trainable_stages=trainable_stages)
    _freeze_classifier(model)  # releasing the trunk released it too
    if encoder.frozen_stages != before:
        total = len(encoder.trunk_stages())
        if frozen:
            log.info("image trunk frozen")
        else:
            log.info("image trunk released for fine-tuning: its last %d of %d stages train", total - encoder.frozen_stages, total)


def optimizer_groups(model: IAG, lr: float, trunk_lr_scale: float) -> list[dict]:
    """Adam's parameter groups: one, or the image trunk apart at ``lr * trunk_lr_scale``."""
    if trunk_lr_scale == 1.0:
        return [{"params": list(model.parameters()), "lr": lr}]
    trunk = {id(p) for p in model.img_encoder.model.parameters()}
    rest = [p for p in model.parameters() if id(p) not in trunk]
    return [{"params": rest, "lr": lr}, {"params": list(model.img_encoder.model.parameters()), "lr": lr * trunk_lr_scale}]


def _freeze_classifier(model: IAG) -> None:
    """Freeze the trunk's classifier head: never used by IAG, so DDP must not wait for its gradients."""
    classifier = _TRUNK_CLASSIFIERS[model.img_encoder.backbone]
    for name, parameter in model.img_encoder.model.named_parameters():
        if name.startswith(classifier):
            parameter.requires_grad_(False)
