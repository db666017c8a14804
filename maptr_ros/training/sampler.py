"""A resumable, rank-aware batch sampler: the data order is a function of (seed, epoch).

Each epoch shuffles the sample indices with a generator seeded by ``seed + epoch`` and cuts
them into *global* batches of ``batch_size * world_size``; rank ``r`` takes the ``r``-th
slice of each. So ``W`` processes of batch ``B`` see exactly the samples one process of
batch ``W * B`` sees, and a resumed run continues at any batch by skipping to it.
"""

from __future__ import annotations

from collections.abc import Iterator

import torch
from torch.utils.data import Sampler


class ResumableBatchSampler(Sampler[list[int]]):
    """Batches of indices for one rank, reproducible per epoch, startable mid-epoch.

    Args:
        num_samples: dataset length.
        batch_size: samples per rank and batch.
        rank, world_size: this process's place in the job.
        seed: base seed of the shuffle.
        shuffle: shuffle every epoch (False: dataset order).
        drop_last: drop the incomplete last global batch (training); without it the last
            batch is padded by wrapping around, like ``DistributedSampler``.
    """

    def __init__(
        self,
        num_samples: int,
        batch_size: int,
        rank: int = 0,
        world_size: int = 1,
        seed: int = 0,
        shuffle: bool = True,
        drop_last: bool = True,
    ) -> None:
        self.num_samples = num_samples
        self.batch_size = batch_size
        self.rank = rank
        self.world_size = world_size
        self.seed = seed
        self.shuffle = shuffle
        self.drop_last = drop_last
        self.epoch = 0
        self.start_batch = 0

    def set_epoch(self, epoch: int, start_batch: int = 0) -> None:
        """Select the epoch's order and the batch to start from (for resuming)."""
        self.epoch = epoch
        self.start_batch = start_batch

    @property
    def global_batch(self) -> int:
        """Samples per batch over all ranks."""
        return self.batch_size * self.world_size

    def num_batches(self) -> int:
        """Batches per epoch for each rank (from the epoch's start)."""
        if self.drop_last:
            return self.num_samples // self.global_batch
        return -(-self.num_samples // self.global_batch)

    def __len__(self) -> int:
        return max(self.num_batches() - self.start_batch, 0)

    def __iter__(self) -> Iterator[list[int]]:
        if self.shuffle:
            gen = torch.Generator().manual_seed(self.seed + self.epoch)
            order = torch.randperm(self.num_samples, generator=gen).tolist()
        else:
            order = list(range(self.num_samples))
        total = self.num_batches() * self.global_batch
        if total > len(order):  # wrap around to fill the last batch
            order = (order * (total // max(len(order), 1) + 1))[:total]
        for b in range(self.start_batch, self.num_batches()):
            start = b * self.global_batch + self.rank * self.batch_size
            yield order[start : start + self.batch_size]
