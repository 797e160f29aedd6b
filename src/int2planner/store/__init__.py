"""The dataset store: manifest + maps + flat npz shards, atomic writes, streaming reads."""

from int2planner.store.dataset import FORMAT_VERSION, Dataset, DatasetWriter

__all__ = ["FORMAT_VERSION", "Dataset", "DatasetWriter"]
