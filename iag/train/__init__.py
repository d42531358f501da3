"""Training IAG on PIAD: one process, or DistributedDataParallel under torchrun.

The recipe is the published one (PIAD reference, "Losses"): Adam (lr 1e-4,
betas (0.9, 0.999), eps 1e-8, weight decay 1e-3), a cosine schedule to 1e-6
over 80 epochs stepped once per epoch, batch 16, each image paired online
with 2 clouds of its class and the losses of the pairs summed before the
backward pass. Unlike the authors' script, the model is selected on a
validation part held out of the training images (``split="val"`` of
:class:`~iag.data.PiadDataset`), never on the test set.

A run folder holds::

    train_config.json   the TrainConfig (written at the start)
    last.pt             the latest checkpoint: each epoch, every ``save_every``
                        steps and when ``max_steps`` stops the run
    best.pt             the checkpoint of the best validation ``select_metric``
    log.jsonl           one JSON per step (losses, lr) and per epoch (validation)
    curves.png          losses and validation AUC / aIOU, redrawn each epoch

Checkpoints are in the published format (``'model'``, ``'optimizer'``,
``'Epoch'``) plus ``'config'`` and what resuming needs: the scheduler, the
step, the position in the epoch, the losses of the epoch so far, the best
validation value and the RNG states (as tensors and plain lists, so
``torch.load(weights_only=True)`` reads them). Every file is written
atomically, so an interrupted or killed run leaves the last complete
checkpoint intact. ``resume=True`` continues exactly: the epoch order and the
pairing depend only on the seed and the epoch, so on CPU the losses after a
resume equal those of an uninterrupted run.

Under ``torchrun --nproc_per_node K -m iag.train ...`` (RANK, WORLD_SIZE and
LOCAL_RANK set) each process takes a shard of the images (a
DistributedSampler, ``set_epoch`` each epoch), gradients are averaged by
DistributedDataParallel (gloo on CPU, nccl on CUDA), validation is sharded and
gathered, and only rank 0 writes files. The batch size is per process.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import random
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
import torchvision
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler, Sampler
from tqdm import tqdm

from iag.atomic import atomic_path, atomic_write_text
from iag.checkpoint import (
    checkpoint_config,
    load_weights,
    read_checkpoint,
    read_state_dict,
    save_checkpoint,
    strip_ddp_prefix,
    weight_mismatches,
)
from iag.constants import SETTINGS
from iag.data import PiadDataset, collate
from iag.errors import CheckpointError, DatasetError, InputError, OutputError
from iag.evaluate import EvalResult, check_writable_folder, evaluate, pick_device
from iag.losses import iag_loss
from iag.metrics import METRIC_NAMES
from iag.model import IAG, IAGConfig

__all__ = [
    "TrainConfig",
    "RunResult",
    "train",
    "train_step",
    "build_model",
    "load_image_weights",
    "build_config",
    "RESUMABLE_FIELDS",
]

log = logging.getLogger(__name__)

IMAGE_WEIGHT_CHOICES = ("none", "imagenet")
SELECT_METRICS = METRIC_NAMES  # MAE is minimised, the others maximised
# Fields a resumed run may change; any other change would break "continues exactly".
RESUMABLE_FIELDS = ("data", "out", "max_steps", "save_every", "num_workers", "device")
# The classifier heads of the image trunks, which IAG never uses.
_TRUNK_CLASSIFIERS = {"resnet18": "fc.", "mobilenet_v3_small": "classifier."}


# --------------------------------------------------------------------- configuration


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


# --------------------------------------------------------------------- model


def load_image_weights(model: IAG, spec: str) -> None:
    """Load pretrained weights into the image trunk.

    Args:
        model: the IAG whose ``img_encoder.model`` (a torchvision resnet18 or
            mobilenet_v3_small) receives them.
        spec: ``"none"`` (keep the initialisation), ``"imagenet"`` (torchvision's
            ImageNet weights, downloaded or read from torch's cache) or the path
            of a torchvision state-dict file for that trunk. The classifier
            keys (``fc.*`` / ``classifier.*``) are ignored.

    Raises:
        InputError: the download failed or the file does not exist.
        CheckpointError: the file is unreadable or does not fit the trunk.
    """
    if spec in ("", "none"):
        return
    encoder = model.img_encoder
    backbone = encoder.backbone
    classifier = _TRUNK_CLASSIFIERS[backbone]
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
    else:
        source = Path(spec).expanduser()
        if not source.is_file():
            raise InputError(
                f"image_weights: {source}: no such file; expected none, imagenet or a torchvision {backbone} state-dict file"
            )
        state = read_state_dict(source)
    state = strip_ddp_prefix(state, source)
    expected = encoder.model.state_dict()
    trunk = [k for k in expected if not k.startswith(classifier)]
    problems = weight_mismatches({k: expected[k] for k in trunk}, state, ignored=(classifier,), against="trunk")
    if problems:
        raise CheckpointError(source, f"does not fit torchvision's {backbone} trunk: {problems}")
    merged = dict(expected)
    merged.update({k: state[k] for k in trunk})
    encoder.model.load_state_dict(merged, strict=True)
    log.info("image trunk %s: loaded %d tensors from %s", backbone, len(trunk), source)


def build_model(config: TrainConfig) -> IAG:
    """A fresh IAG of ``config``'s architecture with its image weights; the unused classifier frozen."""
    model = IAG(config.model_config())
    load_image_weights(model, config.image_weights)
    if config.init:
        # Weights only: the optimizer, schedule and step start afresh (unlike --resume).
        init = read_checkpoint(config.init)
        if checkpoint_config(init, config.init) != model.config:
            raise CheckpointError(
                config.init, f"init: the checkpoint's model {checkpoint_config(init, config.init)} differs from this run's {model.config}"
            )
        load_weights(model, init["model"], config.init)
        log.info("weights initialised from %s", config.init)
    classifier = _TRUNK_CLASSIFIERS[model.img_encoder.backbone]
    for name, parameter in model.img_encoder.model.named_parameters():
        if name.startswith(classifier):
            # Never used by IAG: frozen so that DDP does not wait for its gradients.
            parameter.requires_grad_(False)
    return model


def train_step(
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    batch: Mapping[str, Any],
    *,
    loss_weights: Sequence[float] = (1.0, 0.3, 0.5),
    device: torch.device | str = "cpu",
) -> dict[str, float]:
    """One optimisation step on a training batch.

    The ``P`` clouds of each image are grounded in one forward pass of
    ``B * P`` pairs (the image and boxes repeated); the loss is the sum over
    the ``P`` pairs of the per-pair batch means, i.e. ``P`` times the mean
    over all pairs.

    Args:
        model: IAG (or its DDP wrapper) in train mode.
        optimizer: its optimizer.
        batch: collated items: ``img [B, 3, 224, 224]``, ``points [B, P, 3, N]``,
            ``labels [B, P, N]``, ``sub_box`` / ``obj_box [B, 4]``, ``affordance [B]``.
        loss_weights: heatmap, CE and KL weights.
        device: where the batch goes.

    Returns:
        ``{"loss", "heatmap", "ce", "kl"}``, each summed over the P pairs.
    """
    b, p = batch["points"].shape[:2]
    non_blocking = torch.device(device).type == "cuda"

    def to(t: torch.Tensor) -> torch.Tensor:
        return t.to(device, non_blocking=non_blocking)

    img = to(batch["img"]).repeat_interleave(p, dim=0)
    points = to(batch["points"]).reshape(b * p, *batch["points"].shape[2:])
    labels = to(batch["labels"]).reshape(b * p, -1)
    sub_box = to(batch["sub_box"]).repeat_interleave(p, dim=0)
    obj_box = to(batch["obj_box"]).repeat_interleave(p, dim=0)
    affordance = to(batch["affordance"]).repeat_interleave(p, dim=0)
    output = model(img, points, sub_box, obj_box)
    terms = iag_loss(output, labels, affordance, tuple(loss_weights))
    total = terms.total * p
    optimizer.zero_grad(set_to_none=True)
    total.backward()
    optimizer.step()
    values = torch.stack([total.detach(), terms.heatmap.detach() * p, terms.ce.detach() * p, terms.kl.detach() * p])
    if dist.is_available() and dist.is_initialized():
        dist.all_reduce(values)  # log the mean over processes
        values /= dist.get_world_size()
    loss, heatmap, ce, kl = values.tolist()
    return {"loss": loss, "heatmap": heatmap, "ce": ce, "kl": kl}


# --------------------------------------------------------------------- state


def _rng_state() -> dict[str, Any]:
    """The RNG states as tensors and plain values (readable with ``weights_only=True``)."""
    _, keys, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss_next = random.getstate()
    state = {
        "torch": torch.get_rng_state(),
        "numpy_keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
        "numpy_pos": int(pos),
        "numpy_has_gauss": int(has_gauss),
        "numpy_cached_gaussian": float(cached),
        "python_version": int(version),
        "python_state": [int(v) for v in internal],
        "python_gauss_next": gauss_next,
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: Mapping[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(
        ("MT19937", state["numpy_keys"].numpy().astype(np.uint32), state["numpy_pos"], state["numpy_has_gauss"], state["numpy_cached_gaussian"])
    )
    random.setstate((state["python_version"], tuple(state["python_state"]), state["python_gauss_next"]))
    if "cuda" in state and torch.cuda.is_available():
        try:
            torch.cuda.set_rng_state_all(state["cuda"])
        except (RuntimeError, IndexError):
            log.warning("resume: the CUDA RNG states of %d devices do not fit this machine; not restored", len(state["cuda"]))


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


class _SkipFirst(Sampler):
    """The indices of ``sampler`` after the first ``skip``: resumes inside an epoch."""

    def __init__(self, sampler: Sampler, skip: int):
        self.sampler = sampler
        self.skip = skip

    def __iter__(self) -> Iterator[int]:
        for position, index in enumerate(self.sampler):
            if position >= self.skip:
                yield index

    def __len__(self) -> int:
        return max(len(self.sampler) - self.skip, 0)


@dataclass
class _Distributed:
    rank: int = 0
    world_size: int = 1
    local_rank: int | None = None

    @property
    def active(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def _distributed_from_env() -> _Distributed:
    """The torchrun launch this process belongs to, if any (RANK, WORLD_SIZE, LOCAL_RANK)."""
    names = ("RANK", "WORLD_SIZE", "LOCAL_RANK")
    if not all(name in os.environ for name in names):
        return _Distributed()
    try:
        rank, world, local = (int(os.environ[name]) for name in names)
    except ValueError:
        raise InputError(f"torchrun environment: RANK, WORLD_SIZE and LOCAL_RANK must be integers, got "
                         f"{[os.environ[n] for n in names]}") from None
    return _Distributed(rank, world, local)


@dataclass
class RunResult:
    """What a training run did."""

    run_dir: Path
    last_checkpoint: Path
    best_checkpoint: Path | None  # None until a validation figure was defined
    step: int  # optimisation steps done in all
    epochs_completed: int
    best_value: float | None  # the best validation select_metric
    select_metric: str
    stopped_by: str  # "epochs" or "max_steps"
    last_validation: dict[str, float] | None = None
    step_losses: list[float] = field(default_factory=list)  # total loss of each step this call ran


# --------------------------------------------------------------------- logging and plots


def _read_log(path: Path) -> list[dict[str, Any]]:
    """The complete JSON lines of ``log.jsonl`` (a line cut short by a kill is dropped)."""
    if not path.is_file():
        return []
    records = []
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(record, dict):
            records.append(record)
    return records


def plot_curves(path: str | Path, records: Sequence[Mapping[str, Any]]) -> None:
    """Draw the training losses per step and validation AUC / aIOU per epoch to a PNG, atomically."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    steps = [r for r in records if r.get("kind") == "step"]
    epochs = [r for r in records if r.get("kind") == "epoch" and r.get("val")]
    figure = Figure(figsize=(11, 4), dpi=100)
    FigureCanvasAgg(figure)  # a private canvas: no pyplot, no global figure state
    losses, metrics = figure.subplots(1, 2)
    x = [r["step"] for r in steps]
    for key, colour in (("loss", "black"), ("heatmap", "tab:red"), ("ce", "tab:blue"), ("kl", "tab:green")):
        losses.plot(x, [r[key] for r in steps], color=colour, linewidth=1, label="total" if key == "loss" else key)
    losses.set_xlabel("step")
    losses.set_ylabel("loss (sum over pairs)")
    losses.set_title("training losses")
    if steps:
        losses.legend(loc="upper right", fontsize="small")
    e = [r["epoch"] for r in epochs]
    for key, colour in (("AUC", "tab:purple"), ("aIOU", "tab:orange")):
        values = [r["val"].get(key) for r in epochs]
        metrics.plot(e, [math.nan if v is None else v for v in values], marker="o", color=colour, label=key)
    metrics.set_xlabel("epoch")
    metrics.set_ylabel("percent")
    metrics.set_title("validation")
    if epochs:
        metrics.legend(loc="lower right", fontsize="small")
    figure.tight_layout()
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format="png")


class _RunFiles:
    """Rank 0's writes to the run folder; on other ranks every method does nothing."""

    def __init__(self, run_dir: Path, enabled: bool):
        self.run_dir = run_dir
        self.enabled = enabled
        self.last = run_dir / "last.pt"
        self.best = run_dir / "best.pt"
        self.log_path = run_dir / "log.jsonl"
        self.curves = run_dir / "curves.png"
        self.records: list[dict[str, Any]] = []
        self._handle = None

    def start(self, config: TrainConfig, resumed_step: int | None, completed_epochs: int) -> None:
        if not self.enabled:
            return
        atomic_write_text(self.run_dir / "train_config.json", json.dumps(config.to_dict(), indent=1) + "\n")
        for stale in self.run_dir.glob(".*.tmp"):
            stale.unlink(missing_ok=True)  # left by a killed write; the real files are whole
        if resumed_step is not None:
            # Drop what came after the checkpoint: those steps run again.
            kept = [
                r for r in _read_log(self.log_path)
                if (r.get("kind") == "step" and r.get("step", math.inf) <= resumed_step)
                or (r.get("kind") == "epoch" and r.get("epoch", math.inf) <= completed_epochs)
                or (r.get("kind") in ("start", "resume") and r.get("step", math.inf) <= resumed_step)
            ]
            self.records = kept
            atomic_write_text(self.log_path, "".join(json.dumps(r) + "\n" for r in kept))
        else:
            self.records = []
            atomic_write_text(self.log_path, "")
        self._handle = open(self.log_path, "a", encoding="utf-8")

    def write(self, record: dict[str, Any]) -> None:
        if not self.enabled or self._handle is None:
            return
        self.records.append(record)
        try:
            self._handle.write(json.dumps(record, allow_nan=False) + "\n")
            self._handle.flush()
        except OSError as exc:  # a full disk: say which file, as a checkpoint write would
            raise OutputError(f"{self.log_path}: write failed ({exc.strerror or exc})") from None

    def plot(self) -> None:
        if self.enabled:
            plot_curves(self.curves, self.records)

    def close(self) -> None:
        if self._handle is not None:
            handle, self._handle = self._handle, None
            try:
                handle.close()
            except OSError:  # every record was flushed; a failed one was reported by write()
                log.debug("closing %s failed", self.log_path, exc_info=True)


def _finite_or_none(value: float | int) -> float | int | None:
    if isinstance(value, int):
        return value
    return float(value) if value is not None and math.isfinite(value) else None


# --------------------------------------------------------------------- the run


def train(config: TrainConfig, *, resume: bool = False, progress: bool = True) -> RunResult:
    """Train IAG as ``config`` says; see the module docstring for the run folder.

    Args:
        config: the run's settings.
        resume: continue from ``config.out/last.pt`` exactly.
        progress: show tqdm bars (rank 0 only).

    Returns:
        :class:`RunResult`.

    Raises:
        InputError, DatasetError, OutputError, CheckpointError: bad settings,
            data, run folder or checkpoint; checked before training starts.
        KeyboardInterrupt: after logging where the last complete checkpoint is.
    """
    config.validate()
    data = Path(config.data).expanduser()
    if not data.is_dir():
        raise DatasetError(data, "no such folder; expected a PIAD root (holding Seen/ and Unseen/) or a setting folder")
    run_dir = check_writable_folder(config.out)
    if not resume and (run_dir / "last.pt").exists():
        raise OutputError(f"{run_dir}: holds a run already (last.pt); pass --resume to continue it or choose another folder")
    if resume and not (run_dir / "last.pt").is_file():
        raise CheckpointError(run_dir / "last.pt", "no checkpoint to resume from")
    world = _distributed_from_env()
    device = pick_device(config.device)
    if device.type == "cuda" and world.local_rank is not None:
        device = torch.device("cuda", world.local_rank)
        torch.cuda.set_device(device)
    if world.active:
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    try:
        return _Trainer(config, run_dir, device, world, progress).run(resume)
    finally:
        if world.active and dist.is_initialized():
            dist.destroy_process_group()


class _Trainer:
    def __init__(self, config: TrainConfig, run_dir: Path, device: torch.device, world: _Distributed, progress: bool):
        self.config = config
        self.device = device
        self.world = world
        self.progress = progress and world.is_main
        self.files = _RunFiles(run_dir, enabled=world.is_main)

    # -- setup --------------------------------------------------------------

    def _datasets(self) -> tuple[PiadDataset, PiadDataset | None]:
        c = self.config
        common = dict(val_fraction=c.val_fraction, seed=c.seed, skip_bad=c.skip_bad)
        train_set = PiadDataset(c.data, c.setting, "train", pairs_per_image=c.pairs_per_image, augment=c.augment, **common)
        if len(train_set) == 0:
            raise DatasetError(c.data, f"no training images in {c.setting}")
        val_set = PiadDataset(c.data, c.setting, "val", augment=False, **common) if c.val_fraction > 0 else None
        if val_set is None:
            log.warning("val_fraction is 0: no validation, so no best.pt")
        return train_set, val_set

    def run(self, resume: bool) -> RunResult:
        c = self.config
        _seed_everything(c.seed)
        train_set, val_set = self._datasets()
        model = build_model(c).to(self.device)
        optimizer = torch.optim.Adam(model.parameters(), lr=c.lr, betas=c.betas, eps=c.eps, weight_decay=c.weight_decay)
        scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=c.epochs, eta_min=c.lr_min)
        state = {"step": 0, "completed": 0, "epoch_step": 0, "epoch_loss": 0.0, "best": None, "val": None}
        if resume:
            state.update(self._restore(model, optimizer, scheduler))
        self.files.start(c, state["step"] if resume else None, state["completed"])
        self.files.write({"kind": "resume" if resume else "start", "step": state["step"], "world_size": self.world.world_size,
                          "device": str(self.device), "train_items": len(train_set), "val_items": len(val_set) if val_set else 0})
        net: nn.Module = model
        if self.world.active:
            ids = [self.device.index] if self.device.type == "cuda" else None
            net = nn.parallel.DistributedDataParallel(model, device_ids=ids)
        sampler = DistributedSampler(
            train_set, num_replicas=self.world.world_size, rank=self.world.rank, shuffle=True, seed=c.seed, drop_last=False
        )
        per_epoch = len(sampler)
        # A last batch of a single pair would break BatchNorm; drop it (the same on every rank).
        drop_last = (per_epoch % c.batch_size) * c.pairs_per_image == 1
        batches = per_epoch // c.batch_size if drop_last else math.ceil(per_epoch / c.batch_size)
        if batches == 0:
            raise DatasetError(c.data, f"{per_epoch} training image(s) per process cannot form a step of 2 pairs")
        stopped_by = "epochs"
        step_losses: list[float] = []
        try:
            epoch = state["completed"]
            while epoch < c.epochs:
                if c.max_steps is not None and state["step"] >= c.max_steps:
                    stopped_by = "max_steps"
                    break
                sampler.set_epoch(epoch)
                train_set.set_epoch(epoch)
                skip = state["epoch_step"] * c.batch_size
                loader = DataLoader(
                    train_set, batch_size=c.batch_size, sampler=_SkipFirst(sampler, skip), num_workers=c.num_workers,
                    collate_fn=collate, drop_last=drop_last, pin_memory=self.device.type == "cuda",
                    # Its own generator: creating the iterator must not draw from the global RNG.
                    generator=torch.Generator().manual_seed(c.seed * 100_003 + epoch),
                )
                net.train()
                bar = tqdm(total=batches, initial=state["epoch_step"], desc=f"epoch {epoch + 1}/{c.epochs}",
                           unit="step", disable=not self.progress, dynamic_ncols=True)
                hit_max = False
                for batch in loader:
                    lr = optimizer.param_groups[0]["lr"]
                    terms = train_step(net, optimizer, batch, loss_weights=c.loss_weights, device=self.device)
                    state["step"] += 1
                    state["epoch_step"] += 1
                    state["epoch_loss"] += terms["loss"]
                    step_losses.append(terms["loss"])
                    self.files.write({"kind": "step", "step": state["step"], "epoch": epoch + 1, **terms, "lr": lr,
                                      "time": round(time.time(), 3)})
                    bar.update(1)
                    bar.set_postfix(loss=f"{state['epoch_loss'] / state['epoch_step']:.4f}")
                    if c.max_steps is not None and state["step"] >= c.max_steps:
                        hit_max = True
                        break
                    if c.save_every and state["step"] % c.save_every == 0 and state["epoch_step"] < batches:
                        self._save(model, optimizer, scheduler, state)
                bar.close()
                if state["epoch_step"] >= batches:
                    self._end_epoch(epoch, model, optimizer, scheduler, state, val_set, batches)
                    epoch += 1
                else:
                    self._save(model, optimizer, scheduler, state)  # stopped inside the epoch
                if hit_max:
                    stopped_by = "max_steps"
                    break
        except KeyboardInterrupt:
            if self.world.is_main:
                log.warning(
                    "interrupted at step %d; %s holds the last complete checkpoint", state["step"], self.files.last
                )
            raise
        finally:
            self.files.close()
        best = self.files.best if self.files.best.is_file() else None
        return RunResult(
            run_dir=self.files.run_dir, last_checkpoint=self.files.last, best_checkpoint=best, step=state["step"],
            epochs_completed=state["completed"], best_value=state["best"], select_metric=c.select_metric,
            stopped_by=stopped_by, last_validation=state["val"], step_losses=step_losses,
        )

    # -- epochs, validation, checkpoints ---------------------------------------

    def _end_epoch(self, epoch, model, optimizer, scheduler, state, val_set, batches) -> None:
        c = self.config
        started = time.perf_counter()
        metrics = self._validate(model, val_set) if val_set is not None else None
        scheduler.step()
        train_loss = state["epoch_loss"] / batches
        state.update(completed=epoch + 1, epoch_step=0, epoch_loss=0.0, val=metrics)
        improved = False
        if metrics is not None:
            value = metrics[c.select_metric]
            if math.isfinite(value):
                sign = -1.0 if c.select_metric == "MAE" else 1.0
                improved = state["best"] is None or sign * value > sign * state["best"]
                if improved:
                    state["best"] = value
        self._save(model, optimizer, scheduler, state)
        if improved and self.world.is_main:
            self._save(model, optimizer, scheduler, state, path=self.files.best)
        record = {"kind": "epoch", "epoch": epoch + 1, "step": state["step"], "train_loss": train_loss,
                  "val": None if metrics is None else {k: _finite_or_none(v) for k, v in metrics.items()},
                  "best": improved, "next_lr": optimizer.param_groups[0]["lr"],
                  "val_seconds": round(time.perf_counter() - started, 3)}
        self.files.write(record)
        self.files.plot()
        if self.world.is_main:
            shown = "" if metrics is None else " ".join(f"{k} {metrics[k]:.4g}" for k in METRIC_NAMES)
            log.info("epoch %d/%d step %d: train loss %.4f; val %s%s", epoch + 1, c.epochs, state["step"], train_loss,
                     shown or "-", " (best)" if improved else "")

    def _validate(self, model: IAG, val_set: PiadDataset) -> dict[str, float]:
        """Validation figures over all processes' shares of ``val_set``."""
        c = self.config
        shard = list(range(self.world.rank, len(val_set), self.world.world_size))
        result = evaluate(model, val_set, batch_size=c.batch_size * c.pairs_per_image, device=self.device,
                          progress=False, num_workers=c.num_workers, indices=shard) if shard else None
        samples = result.samples if result is not None else []
        if self.world.active:
            gathered: list[Any] = [None] * self.world.world_size
            dist.all_gather_object(gathered, samples)
            samples = sorted((s for part in gathered for s in part), key=lambda s: (s["index"], s["pair"]))
        if not samples:
            return {name: math.nan for name in METRIC_NAMES}
        return EvalResult.from_samples(samples).overall

    def _save(self, model, optimizer, scheduler, state, path: Path | None = None) -> None:
        if not self.world.is_main:
            return
        save_checkpoint(
            path or self.files.last, model, optimizer=optimizer, epoch=state["completed"],
            scheduler=scheduler.state_dict(), step=state["step"], epoch_step=state["epoch_step"],
            epoch_loss=state["epoch_loss"], best={"metric": self.config.select_metric, "value": state["best"]},
            metrics=state["val"], rng=_rng_state(), train_config=self.config.to_dict(),
            world_size=self.world.world_size,
        )

    def _restore(self, model: IAG, optimizer, scheduler) -> dict[str, Any]:
        path = self.files.last
        checkpoint = read_checkpoint(path)
        needed = ("optimizer", "scheduler", "step", "epoch_step", "rng")
        missing = [k for k in needed if k not in checkpoint]
        if missing:
            raise CheckpointError(path, f"cannot resume: no {', '.join(missing)} (not written by iag-train?)")
        saved = checkpoint_config(checkpoint, path)
        if saved != self.config.model_config():
            raise CheckpointError(path, f"model config {saved} differs from the run's {self.config.model_config()}")
        load_weights(model, checkpoint["model"], path)
        try:
            optimizer.load_state_dict(checkpoint["optimizer"])
            scheduler.load_state_dict(checkpoint["scheduler"])
        except (ValueError, KeyError, RuntimeError) as exc:
            raise CheckpointError(path, f"optimizer or scheduler state does not fit: {exc}") from None
        saved_world = int(checkpoint.get("world_size", 1))
        if saved_world != self.world.world_size and int(checkpoint["epoch_step"]):
            raise CheckpointError(
                path, f"stopped inside an epoch with {saved_world} process(es); resume it with the same number, "
                f"not {self.world.world_size}"
            )
        _set_rng_state(checkpoint["rng"])
        best = checkpoint.get("best") or {}
        log.info("resuming %s at step %d (epoch %d, %d steps into it)", path, checkpoint["step"],
                 int(checkpoint["Epoch"]) + 1, checkpoint["epoch_step"])
        return {
            "step": int(checkpoint["step"]),
            "completed": int(checkpoint["Epoch"]),
            "epoch_step": int(checkpoint["epoch_step"]),
            "epoch_loss": float(checkpoint.get("epoch_loss", 0.0)),
            "best": best.get("value"),
            "val": checkpoint.get("metrics"),
        }


if __name__ == "__main__":  # torchrun --nproc_per_node K -m iag.train ...
    import sys

    from iag.cli.train import main

    sys.exit(main())
