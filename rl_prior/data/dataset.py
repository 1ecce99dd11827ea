"""Reading a built sample cache: ``SampleDataset`` (one sample or one batched TensorDict per index, decoded
from the compact storage) and ``sample_loader`` (a ``DataLoader`` of batches without collation). Building and
naming the cache is ``rl_prior.data.cache``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from torch import Tensor
from torch.utils.data import DataLoader, Dataset

from rl_prior.data.cache import CACHE_FORMAT, MANIFEST
from rl_prior.data.storage import StoredSamples


class SampleDataset(Dataset):
    """Samples of a built cache. ``dataset[i]`` is one sample; ``dataset[[i, j, ...]]`` (and ``__getitems__``,
    which ``DataLoader`` uses for a batch) one batched TensorDict. ``dataset.samples`` (``StoredSamples``)
    indexes the same way and gives the dense index keys without decoding."""

    def __init__(self, cache_dir: str | Path) -> None:
        cache_dir = Path(cache_dir)
        if not (cache_dir / MANIFEST).is_file():
            raise FileNotFoundError(f"{cache_dir}: not a complete sample cache (no {MANIFEST})")
        self.path = cache_dir
        self.manifest = json.loads((cache_dir / MANIFEST).read_text())
        if self.manifest.get("format") != CACHE_FORMAT:
            raise ValueError(
                f"{cache_dir}: sample cache format {self.manifest.get('format')}, this code reads {CACHE_FORMAT}; "
                "rebuild it (python -m rl_prior.data build-cache ..., or train, which builds it)"
            )
        self.samples = StoredSamples(cache_dir, self.manifest["storage"])

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int | slice | Tensor) -> TensorDictBase:
        return self.samples[index]

    def get(self, key: NestedKey) -> torch.Tensor:
        """One field of every sample, ``[N, ...]`` (as a TensorDict's ``get``: provenance columns, for one)."""
        return self.samples.get(key)

    def __getitems__(self, indices: list[int]) -> TensorDict:
        return self.samples[torch.as_tensor(indices, dtype=torch.long)]


def _batch_as_is(batch: TensorDict) -> TensorDict:
    return batch


def sample_loader(dataset: SampleDataset, batch_size: int, *, shuffle: bool = True, **kwargs: Any) -> DataLoader:
    """A ``DataLoader`` yielding batched TensorDicts ``[batch_size]`` (one gather per batch, no collation)."""
    return DataLoader(dataset, batch_size=batch_size, shuffle=shuffle, collate_fn=_batch_as_is, **kwargs)
