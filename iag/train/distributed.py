"""DistributedDataParallel under torchrun: the process's rank and world, read from the environment.
"""

from __future__ import annotations

import os
from dataclasses import dataclass


from iag.errors import InputError


@dataclass
class Distributed:
    rank: int = 0
    world_size: int = 1
    local_rank: int | None = None

    @property
    def active(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def distributed_from_env() -> Distributed:
    """The torchrun launch this process belongs to, if any (RANK, WORLD_SIZE, LOCAL_RANK)."""
    names = ("RANK", "WORLD_SIZE", "LOCAL_RANK")
    if not all(name in os.environ for name in names):
        return Distributed()
    try:
        rank, world, local = (int(os.environ[name]) for name in names)
    except ValueError:
        raise InputError(f"torchrun environment: RANK, WORLD_SIZE and LOCAL_RANK must be integers, got "
                         f"{[os.environ[n] for n in names]}") from None
    return Distributed(rank, world, local)
