"""Streaming training data: an IterableDataset over the store's shards, dealt to readers.

A *reader* is one DataLoader worker of one rank: ``readers = world_size x num_workers``, reader
``rank * num_workers + role``. Pass ``e`` of a split is a sequence of its ``N`` scenarios: the
shards in an order drawn from ``(seed, e)`` and each shard's scenarios in an order drawn from
``(seed, e, shard)`` (storage order for the finite pass). The readers split it without overlap:

- training (infinite): the passes are laid end to end and cut into blocks of
  ``B = ceil(N / readers)`` positions; block ``c`` belongs to reader ``c % readers``. Every
  position of every pass goes to exactly one reader, each reader gets the same number of samples
  per round of blocks (so all readers move through the passes at one pace) and reads only the
  shards its blocks span, one at a time. With fewer scenarios than readers
  ``B = 1`` and readers take single scenarios in turn; nothing is read twice within a pass;
- validation (finite): one pass in storage order, cut into ``readers`` contiguous blocks
  ``[r N // readers, (r + 1) N // readers)``: every scenario exactly once over all readers,
  and ranks differ by at most one scenario. Nothing is padded or repeated to even out the ranks
  (Lightning does not pad an IterableDataset either): ranks may run a different number of
  validation batches, which is safe as long as validation logs are reduced at the end of the
  epoch (``sync_dist`` of epoch-level logs), and needs ``N >= world_size`` so that every rank
  has at least one batch.

Memory stays flat: a reader holds one shard's scenarios at a time. The stream is deterministic,
so a resumed run skips exactly the samples it had consumed (arithmetic on the deal, no reading)
and continues where it stopped.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from int2planner.features.augment import StatePerturbation, perturb_ego_state
from int2planner.features.batch import FeatureBatch, collate
from int2planner.features.builder import FeatureBuilder, PlannerFeatures, PlannerTargets
from int2planner.features.config import FeatureConfig
from int2planner.features.intentions import IntentionPoints
from int2planner.procs import loader_worker_init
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
    one pass in storage order (validation). The readers split every pass without overlap (see
    the module docstring and :meth:`deal`).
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
        perturbation: StatePerturbation | None = None,
    ):
        """``perturbation``: PlanTF's state perturbation of the ego, drawn per sample from
        (seed, pass, shard, index), so a resumed run perturbs the same samples the same way."""
        super().__init__()
        self.root = str(root)
        self.split = split
        self.features = features
        self.intentions = intentions
        self.infinite = infinite
        self.seed = seed
        self.batch_size = batch_size
        self.position = position or StreamPosition()
        self.perturbation = perturbation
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

    def _pass_order(self, epoch: int) -> tuple[list[int], np.ndarray]:
        """Pass ``epoch``'s shard order (shards holding the split) and the first position of each."""
        order = [k for k, c in enumerate(self.shard_counts) if c > 0]
        if self.infinite:
            np.random.default_rng([self.seed, epoch]).shuffle(order)
        starts = np.cumsum([0] + [self.shard_counts[k] for k in order[:-1]])
        return order, starts

    def _shard_order(self, epoch: int, k: int) -> np.ndarray:
        """Pass ``epoch``'s order of shard ``k``'s scenarios of the split (indices into them)."""
        idx = np.arange(self.shard_counts[k])
        if self.infinite:
            np.random.default_rng([self.seed, epoch, k]).shuffle(idx)
        return idx

    def _positions(self, reader: int, readers: int, skip: int) -> Iterator[tuple[int, int]]:
        """(pass, position in the pass) of the samples of ``reader`` from its ``skip``-th on."""
        n = sum(self.shard_counts)
        if n == 0:
            return
        if not self.infinite:
            lo, hi = reader * n // readers, (reader + 1) * n // readers
            for j in range(lo + skip, hi):
                yield 0, j
            return
        block = -(-n // readers)
        s = skip
        while True:
            rnd, off = divmod(s, block)
            yield divmod((rnd * readers + reader) * block + off, n)
            s += 1

    def deal(self, reader: int, readers: int, skip: int = 0) -> Iterator[tuple[int, int, int]]:
        """(pass, shard, index among the shard's scenarios of the split) of each sample that
        ``reader`` of ``readers`` reads, in order, from its ``skip``-th sample on (endless
        when ``infinite``)."""
        epoch, order, starts = -1, [], np.zeros(0, dtype=np.int64)
        key, idx = (-1, -1), np.zeros(0, dtype=np.int64)
        for e, j in self._positions(reader, readers, skip):
            if e != epoch:
                epoch, (order, starts) = e, self._pass_order(e)
            slot = int(np.searchsorted(starts, j, side="right")) - 1
            k = order[slot]
            if key != (e, k):
                key, idx = (e, k), self._shard_order(e, k)
            yield e, k, int(idx[j - int(starts[slot])])

    def __iter__(self) -> Iterator[tuple[PlannerFeatures, PlannerTargets]]:
        ds = Dataset(self.root)
        builder = FeatureBuilder(self.features, self.intentions)
        role, nw, readers = self._role()
        reader = _rank_world()[0] * nw + role
        skip = self._skip_samples(role, nw) if self.infinite else 0
        loaded, scenarios = -1, []
        for e, k, i in self.deal(reader, readers, skip):
            if k != loaded:
                scenarios = []  # drop the last shard first: one shard in memory at a time
                scenarios, loaded = list(ds.iter_shard(k, self.split)), k
            sc = scenarios[i]
            if self.perturbation is not None and self.perturbation.p > 0:
                rng = np.random.default_rng([self.seed, e, k, i, 31])
                sc = perturb_ego_state(sc, rng, self.perturbation)
            yield builder.build_sample(sc)


def make_loader(stream: ScenarioStream, batch_size: int, num_workers: int) -> DataLoader:
    """A DataLoader of :class:`FeatureBatch` over ``stream`` (each worker batches its own samples;
    workers end with the process that iterates the loader, even on ``kill -9`` of it)."""
    return DataLoader(
        stream,
        batch_size=batch_size,
        num_workers=num_workers,
        collate_fn=collate,
        persistent_workers=False,
        prefetch_factor=2 if num_workers else None,
        worker_init_fn=partial(loader_worker_init, os.getpid()) if num_workers else None,
    )


__all__ = ["FeatureBatch", "ScenarioStream", "StreamPosition", "make_loader", "split_counts"]
