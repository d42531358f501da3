"""Training IAG on PIAD: one process, or DistributedDataParallel under torchrun.

A package whose modules are its sections (every name below is importable
from ``iag.train``): :mod:`~iag.train.config` (the settings),
:mod:`~iag.train.trunk_weights` (the model and its pretrained image trunk),
:mod:`~iag.train.step` (one optimisation step), :mod:`~iag.train.rng_state`
(exact resuming), :mod:`~iag.train.distributed` (torchrun),
:mod:`~iag.train.run_files` (the log and the curves), :mod:`~iag.train.losses`,
:mod:`~iag.train.mixstyle` and :mod:`~iag.train.heads` (what trains when only the heads do) and
:mod:`~iag.train.loop` (the run). The command line is :mod:`iag.cli.train`
(``iag-train``, or ``python -m iag.cli.train`` under torchrun).

The recipe is the published one (PIAD reference, "Losses"): Adam (lr 1e-4,
betas (0.9, 0.999), eps 1e-8, weight decay 1e-3), a cosine schedule to 1e-6
over 80 epochs stepped once per epoch, batch 16, each image paired online
with 2 clouds of its class and the losses of the pairs summed before the
backward pass. Unlike the authors' script, the model is selected on a
validation part held out of the training images (``split="val"`` of
:class:`~iag.data.piad_dataset.PiadDataset`), never on the test set.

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

Under ``torchrun --nproc_per_node K -m iag.cli.train ...`` (RANK, WORLD_SIZE and
LOCAL_RANK set) each process takes a shard of the images (a
DistributedSampler, ``set_epoch`` each epoch), gradients are averaged by
DistributedDataParallel (gloo on CPU, nccl on CUDA), validation is sharded and
gathered, and only rank 0 writes files. The batch size is per process.
"""

from iag.train.config import RESUMABLE_FIELDS, TrainConfig, build_config, read_config_file
from iag.train.loop import RunResult, train
from iag.train.step import train_step
from iag.train.trunk_weights import build_model, load_image_weights, set_trunk_frozen

__all__ = [
    "TrainConfig",
    "RunResult",
    "train",
    "train_step",
    "build_model",
    "load_image_weights",
    "set_trunk_frozen",
    "build_config",
    "RESUMABLE_FIELDS",
    "read_config_file",
]
