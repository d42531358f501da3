"""A training run's settings: :class:`TrainConfig`, read from a JSON file and flags, checked field by field.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any


from iag.constants import SETTINGS
from iag.errors import InputError
from iag.evaluation.metrics import METRIC_NAMES
from iag.network.model import IAGConfig, without_removed_fields


IMAGE_WEIGHT_CHOICES = ("none", "imagenet")


SELECT_METRICS = (*METRIC_NAMES, "top1")  # MAE is minimised, the others maximised; top1: the share of right top-1 affordances


# Fields of experiments that were not kept (git tag experiments-archive), with the value that meant "off".
REMOVED_FIELDS = {"occluder": 0.0, "shape_augment": 0.0, "mismatch": 0.0}
# Fields a resumed run may change; any other change would break "continues exactly".
RESUMABLE_FIELDS = ("data", "out", "max_steps", "save_every", "num_workers", "device")


@dataclass
class TrainConfig:
    """Everything that defines a training run; saved as ``RUN_DIR/train_config.json``.

    The defaults are the published recipe and architecture.
    """

    data: str = ""  # PIAD root (holding Seen/ and Unseen/) or a setting folder
    setting: str = "Seen"
    out: str = ""  # the run folder
    epochs: int = 80
    batch_size: int = 16  # images per step and process; each brings pairs_per_image clouds
    lr: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8
    weight_decay: float = 1e-3
    lr_min: float = 1e-6  # the cosine schedule's floor, reached after `epochs`
    pairs_per_image: int = 2
    loss_weights: tuple[float, float, float] = (1.0, 0.3, 0.5)  # heatmap, CE, KL
    seed: int = 0
    max_steps: int | None = None  # stop after this many steps (a checkpoint is written)
    save_every: int | None = None  # also write last.pt every this many steps
    num_workers: int = 2
    image_weights: str = "none"  # none | imagenet | a torchvision state-dict file
    freeze_trunk_epochs: int = 0  # the image trunk stays frozen (BN statistics too) for this many epochs
    trunk_stages: int = 0  # once released, only the trunk's last N stages fine-tune (0: the whole trunk)
    trunk_lr_scale: float = 1.0  # the trunk's learning rate as a multiple of lr
    init: str = ""  # a checkpoint whose weights start the run (same architecture), e.g. to train on
    image_backbone: str = "resnet18"
    dim: int = 512
    point_width: float = 1.0
    group_scale: float = 1.0  # multiplier on the neighbours grouped per ball
    use_jra: bool = True
    use_arm: bool = True
    val_fraction: float = 0.1  # share of the training images held out for model selection
    select_metric: str = "aIOU"  # validation figure that picks best.pt (MAE: lowest)
    augment: bool = True
    photometric: float = 0.0  # strength of the photo-like augmentation (iag.data.augment); 0 = off
    flip: float = 0.0  # probability of mirroring a training image left to right (boxes too); 0 = off
    zoom_out: float = 0.0  # probability of a looser crop: the image on a larger blurred canvas (boxes moved); 0 = off
    mix_style: float = 0.0  # probability per step, after each of the trunk's first three stages, of MixStyle (iag.train.mixstyle); 0 = off
    head_image_swap: float = 0.0  # probability per pair that the affordance head reads g_i of another pair (iag.train.heads); 0 = off
    head_only: bool = False  # train the affordance head alone; the rest frozen and run as at inference (heatmaps unchanged)
    object_gate: bool = False  # an object head on the cloud gates the affordances by its class (IAGConfig.object_gate)
    gate_only: bool = False  # train the object head alone (with head_only: both heads); the heatmaps unchanged
    photo_object: bool = False  # the photo names the class too: the trunk's ImageNet classifier joins the gate (IAGConfig.photo_object)
    skip_bad: bool = False
    device: str = "auto"  # auto (CUDA when available) | cpu | cuda | cuda:K

    def model_config(self) -> IAGConfig:
        """The architecture: the IAGConfig fields this config sets, the rest at their defaults."""
        own = {f.name for f in dataclasses.fields(self)}
        return IAGConfig(**{f.name: getattr(self, f.name) for f in dataclasses.fields(IAGConfig) if f.name in own})

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in data.items()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "config") -> TrainConfig:
        """Build from a dict (e.g. JSON); unknown fields and wrong types raise :class:`InputError`."""
        if not isinstance(data, Mapping):
            raise InputError(f"{source}: expected a JSON object of training settings, got {type(data).__name__}")
        return cls().replace(data, source)

    def replace(self, changes: Mapping[str, Any], source: str = "config") -> TrainConfig:
        """A copy with ``changes`` applied, each checked against the field's type."""
        changes = without_removed_fields(changes, REMOVED_FIELDS, source)
        defaults = {f.name: f.default for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - set(defaults))
        if unknown:
            raise InputError(f"{source}: unknown field(s) {unknown}; expected some of {sorted(defaults)}")
        values = {name: _coerce(value, defaults[name], f"{source}: {name}") for name, value in changes.items()}
        return dataclasses.replace(self, **values)

    def validate(self) -> None:
        """Raise :class:`InputError` naming the first bad field."""
        def need(ok: bool, name: str, expected: str) -> None:
            if not ok:
                raise InputError(f"{name}: {getattr(self, name)!r}, expected {expected}")

        need(bool(self.data), "data", "a PIAD folder (--data DIR)")
        need(bool(self.out), "out", "a run folder (--out RUN_DIR)")
        need(self.setting in SETTINGS, "setting", " or ".join(SETTINGS))
        need(self.epochs >= 1, "epochs", "at least 1")
        need(self.batch_size >= 1, "batch_size", "at least 1")
        need(self.pairs_per_image >= 1, "pairs_per_image", "at least 1")
        if self.batch_size * self.pairs_per_image < 2:
            raise InputError("batch_size x pairs_per_image: expected at least 2 pairs per step (BatchNorm needs 2 samples)")
        need(self.lr > 0 and math.isfinite(self.lr), "lr", "a positive number")
        need(0 <= self.lr_min <= self.lr, "lr_min", f"a number in [0, lr={self.lr}]")
        need(all(0 <= b < 1 for b in self.betas), "betas", "two numbers in [0, 1)")
        need(self.eps > 0, "eps", "a positive number")
        need(self.weight_decay >= 0, "weight_decay", "a number >= 0")
        need(all(w >= 0 and math.isfinite(w) for w in self.loss_weights), "loss_weights", "three numbers >= 0")
        need(self.max_steps is None or self.max_steps >= 1, "max_steps", "at least 1, or null")
        need(self.save_every is None or self.save_every >= 1, "save_every", "at least 1, or null")
        need(self.num_workers >= 0, "num_workers", "at least 0")
        need(0 <= self.val_fraction < 1, "val_fraction", "a number in [0, 1)")
        need(0 <= self.photometric <= 2, "photometric", "a strength in [0, 2]")
        need(0 <= self.flip <= 1, "flip", "a probability in [0, 1]")
        need(0 <= self.zoom_out <= 1, "zoom_out", "a probability in [0, 1]")
        need(0 <= self.mix_style <= 1, "mix_style", "a probability in [0, 1]")
        need(0 <= self.head_image_swap <= 1, "head_image_swap", "a probability in [0, 1]")
        need(self.freeze_trunk_epochs >= 0, "freeze_trunk_epochs", "at least 0")
        need(self.trunk_stages >= 0, "trunk_stages", "at least 0 (0: the whole trunk fine-tunes)")
        need(0 < self.trunk_lr_scale <= 10 and math.isfinite(self.trunk_lr_scale), "trunk_lr_scale", "a number in (0, 10]")
        need(not self.gate_only or self.object_gate, "gate_only", "false unless object_gate is true (no object head to train)")
        need(not self.photo_object or self.object_gate, "photo_object", "false unless object_gate is true (the photo's reading joins the object head's)")
        trunk_frozen = self.freeze_trunk_epochs >= self.epochs or self.head_only or self.gate_only
        need(not self.photo_object or trunk_frozen, "photo_object", "false unless the trunk stays frozen (freeze_trunk_epochs "
             ">= epochs, or --head-only / --gate-only): its ImageNet classifier reads the trunk's ImageNet features")
        need(self.select_metric in SELECT_METRICS, "select_metric", " or ".join(SELECT_METRICS))
        self.model_config()  # checks the architecture fields


def _coerce(value: Any, default: Any, where: str) -> Any:
    """``value`` as the type of the field whose default is ``default``."""
    def bad(expected: str) -> InputError:
        return InputError(f"{where}: {value!r}, expected {expected}")

    if default is None:  # optional int fields (max_steps, save_every)
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad("an integer or null")
        return value
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad("an integer")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad("a number")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, (str, Path)):
            raise bad("a string")
        return str(value)
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)) or len(value) != len(default):
            raise bad(f"a list of {len(default)} numbers")
        if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
            raise bad(f"a list of {len(default)} numbers")
        return tuple(float(v) for v in value)
    raise bad(type(default).__name__)


def read_config_file(path: str | Path) -> dict[str, Any]:
    """The JSON object in ``path`` (a ``--config FILE`` or a saved ``train_config.json``)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: no such config file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot be read ({exc})") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}, line {exc.lineno}: not valid JSON ({exc.msg})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object of training settings, got {type(data).__name__}")
    return data


def build_config(
    overrides: Mapping[str, Any] | None = None,
    *,
    config_file: str | Path | None = None,
    resume: bool = False,
) -> TrainConfig:
    """The run's :class:`TrainConfig`: defaults, then the saved one (when resuming), the file, the overrides.

    When resuming, ``overrides['out']`` names the run; fields other than
    :data:`RESUMABLE_FIELDS` must keep their saved values, and ``max_steps``
    (a bound on one invocation) is not inherited.
    """
    overrides = {k: v for k, v in (overrides or {}).items() if v is not None}
    config = TrainConfig()
    saved = None
    if resume:
        out = overrides.get("out")
        if not out:
            raise InputError("out: --resume needs the run folder (--out RUN_DIR)")
        saved_path = Path(out) / "train_config.json"
        if not saved_path.is_file():
            raise InputError(f"{saved_path}: no such file; --resume continues a run started in {out}")
        saved = config.replace(read_config_file(saved_path), str(saved_path))
        # max_steps bounds one invocation, so a resumed run does not inherit it.
        config = saved = dataclasses.replace(saved, max_steps=None)
    if config_file is not None:
        config = config.replace(read_config_file(config_file), str(config_file))
    config = config.replace(overrides, "command line")
    if saved is not None:
        changed = [
            name for name in (f.name for f in dataclasses.fields(config))
            if name not in RESUMABLE_FIELDS and getattr(config, name) != getattr(saved, name)
        ]
        if changed:
            shown = ", ".join(f"{n}: {getattr(saved, n)!r} -> {getattr(config, n)!r}" for n in changed)
            raise InputError(
                f"--resume continues the run exactly; these settings differ from its train_config.json ({shown}). "
                f"Only {', '.join(RESUMABLE_FIELDS)} may change"
            )
    config.validate()
    return config
