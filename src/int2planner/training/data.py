"""Streaming training data: an IterableDataset over the store's shards, sharded by worker and rank.

Memory stays flat: each worker holds one shard's scenarios at a time. The training stream is
infinite and deterministic (pass ``e`` visits the shards in an order drawn from ``(seed, e)`` and
each shard's scenarios in an order drawn from ``(seed, e, shard)``), so a resumed run skips exactly
the samples it had consumed and continues where it stopped.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from int2planner.features.batch import FeatureBatch, collate
from int2planner.features.builder import FeatureBuilder, PlannerFeatures, PlannerTargets
from int2planner.features.config import FeatureConfig
from int2planner.features.intentions import IntentionPoints
from int2planner.store import Dataset


def split_counts(ds: Dataset, split: str) -> list[int]:
    """Scenarios of ``split`` per shard (reads only each shard's ``split`` column)."""
    counts = []
    for f in ds.shard_files:
        with np.load(f, allow_pickle=False) as z:
            counts.append(int(np.sum(z["split"] == split)))
    return counts


def _rank_world() -> tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


@dataclass
class StreamPosition:
    """Where a training stream starts: the number of batches this rank has already consumed."""

    consumed_batches: int = 0


class ScenarioStream(IterableDataset):
    """Yields (PlannerFeatures, PlannerTargets) of the scenarios of one split.

    ``infinite`` (training): passes over the data repeat forever, shuffled per pass. Otherwise
    one pass in storage order (validation). Shards are dealt to the ``world x workers`` readers
    round-robin; a reader whose deal is empty reads the whole list (tiny datasets).
    """

    def __init__(
        self,
        root: Path | str,
        split: str,
        features: FeatureConfig,
        intentions: IntentionPoints,
        infinite: bool,
        seed: int = 0,
        batch_size: int = 1,
        position: StreamPosition | None = None,
    ):
        super().__init__()
        self.root = str(root)
        self.split = split
        self.features = features
        self.intentions = intentions
        self.infinite = infinite
        self.seed = seed
        self.batch_size = batch_size
        self.position = position or StreamPosition()
        ds = Dataset(self.root)
        self.shard_counts = split_counts(ds, split)

    def _role(self) -> tuple[int, int, int]:
        """(this worker's role, number of workers, number of readers over all ranks).

        The DataLoader takes batch ``j`` from worker ``j % workers``, starting with worker 0. After
        ``S`` consumed batches the next one belongs to the stream of worker ``S % workers``, so
        a resumed worker ``w`` plays the role of worker ``(w + S) % workers`` of the first run.
        """
        info = get_worker_info()
        wid, nw = (info.id, info.num_workers) if info is not None else (0, 1)
        shift = self.position.consumed_batches if self.infinite else 0
        return (wid + shift) % nw, nw, nw * _rank_world()[1]

    def _skip_samples(self, role: int, num_workers: int) -> int:
        """Samples the worker of this role produced before the resume point."""
        b = self.position.consumed_batches
        return math.ceil(max(b - role, 0) / num_workers) * self.batch_size

    def __iter__(self) -> Iterator[tuple[PlannerFeatures, PlannerTargets]]:
        ds = Dataset(self.root)
        builder = FeatureBuilder(self.features, self.intentions)
        role, nw, readers = self._role()
        reader = _rank_world()[0] * nw + role
        skip = self._skip_samples(role, nw) if self.infinite else 0
        shards = [k for k, c in enumerate(self.shard_counts) if c > 0]
        if not shards:
            return
        epoch = 0
        while True:
            order = list(shards)
            if self.infinite:
                np.random.default_rng([self.seed, epoch]).shuffle(order)
            mine = order[reader::readers] or order
            for k in mine:
                count = self.shard_counts[k]
                if skip >= count:  # skip whole shards without reading them
                    skip -= count
                    continue
                scenarios = list(ds.iter_shard(k, self.split))
                idx = np.arange(len(scenarios))
                if self.infinite:
                    np.random.default_rng([self.seed, epoch, k]).shuffle(idx)
                for i in idx[skip:]:
                    yield builder.build_sample(scenarios[int(i)])
                skip = 0
            if not self.infinite:
                return
            epoch += 1


def make_loader(stream: ScenarioStream, batch_size: int, num_workers: int) -> DataLoader:
    """A DataLoader of :class:`FeatureBatch` over ``stream`` (each worker batches its own samples)."""
    return DataLoader(
        stream,
        batch_size=batch_size,
        num_workers=num_workers,
        collate_fn=collate,
        persistent_workers=False,
        prefetch_factor=2 if num_workers else None,
    )


__all__ = ["FeatureBatch", "ScenarioStream", "StreamPosition", "make_loader", "split_counts"]
