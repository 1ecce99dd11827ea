"""The compact on-disk form of samples: the map planes compressed per sample, everything else memory-mapped.

A sample's input raster ``[C, X, Y]`` and its prior masks ``[X, Y]`` are >95 % of its bytes as dense arrays
(about 0.5 MB with the default grid) but almost all zeros or constant regions. They are stored as one zlib
blob per sample (``encode``: binary planes bit-packed, the others in ``SampleConfig.raster_dtype``; lossless)
in a flat ``blobs.bin`` with ``blob_offsets.npy`` ``[N + 1]``; the other keys stay a memory-mapped TensorDict.
``StoredSamples`` indexes like that TensorDict and returns decoded samples (raster float16, masks bool), so
consumers see the same keys, shapes and dtypes as from ``build_samples``. Measured on the AV2 samples
(``benchmarks/data_throughput.py --storage``, see BENCHMARKS.md): ~8 KB per sample instead of ~0.5 MB.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
import torch
from tensordict import NestedKey, TensorDict, TensorDictBase

from rl_prior import keys
from rl_prior.data.schema import RASTER_INT8_SCALE, dequantize_raster

ENCODED_KEYS = (keys.RASTER, keys.REACHABLE_MASK, keys.ROUTE_MASK)
BLOBS = "blobs.bin"
OFFSETS = "blob_offsets.npy"
FLOAT16_ONE_BITS = np.uint16(0x3C00)
ZLIB_LEVEL = 6  # measured: 1.9x smaller than level 1 and faster to decode (fewer bytes to inflate)


def storage_layout(td: TensorDictBase) -> dict:
    """What decoding needs (recorded in the manifest): the raster's shape and stored dtype, the grid shape."""
    raster = td.get(keys.RASTER)
    return {
        "raster_shape": list(raster.shape[1:]),
        "raster_dtype": str(raster.dtype).removeprefix("torch."),
        "grid_shape": list(td.get(keys.REACHABLE_MASK).shape[1:]),
        "codec": f"zlib-{ZLIB_LEVEL}",
    }


def _one(dtype: np.dtype) -> float:
    """The "on" value of a binary raster channel in its stored dtype (int8 quantises 1 to 127)."""
    return RASTER_INT8_SCALE if dtype == np.int8 else 1.0


def encode(td: TensorDictBase) -> tuple[TensorDictBase, list[bytes]]:
    """Split a batch ``[B]`` from ``build_samples`` into its dense part (``ENCODED_KEYS`` removed) and one
    compressed blob per sample: a flag byte per raster channel (1: binary, stored as packed bits; 0: stored in
    its dtype), the channels, then the two masks as packed bits. Bit-packing the binary planes first makes
    the inflated payload ~3x smaller, so decoding is ~3x faster than zlib over the dense raster."""
    raster = td.get(keys.RASTER).numpy()
    one = _one(raster.dtype)
    b = len(raster)
    masks = np.stack([td.get(keys.REACHABLE_MASK).numpy(), td.get(keys.ROUTE_MASK).numpy()], 1).reshape(b, 2, -1)
    binary = ((raster == 0) | (raster == one)).reshape(*raster.shape[:2], -1).all(-1)  # [B, C]
    blobs = []
    for i in range(b):
        chunks = [binary[i].astype(np.uint8).tobytes()]
        for c, is_binary in enumerate(binary[i]):
            chunks.append(np.packbits(raster[i, c] == one).tobytes() if is_binary else raster[i, c].tobytes())
        chunks.append(np.packbits(masks[i], axis=1).tobytes())
        blobs.append(zlib.compress(b"".join(chunks), ZLIB_LEVEL))
    return td.exclude(*ENCODED_KEYS), blobs


def write_blobs(path: Path, parts: list[list[bytes]]) -> np.ndarray:
    """Write the blobs of all parts, in order, to ``path / BLOBS``; returns and saves the offsets ``[N + 1]``."""
    sizes = np.array([len(b) for part in parts for b in part], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    with open(path / BLOBS, "wb") as f:
        for part in parts:
            for blob in part:
                f.write(blob)
    np.save(path / OFFSETS, offsets)
    return offsets


class StoredSamples:
    """The samples of a cache folder, indexed like a ``[N]`` TensorDict: ``samples[i]``, ``samples[index]``
    (a LongTensor, list or slice) return decoded TensorDicts; ``samples.get(key)`` a dense key's whole column
    (the index keys, without decoding anything). Picklable: the files are reopened in each process."""

    def __init__(self, path: str | Path, layout: dict) -> None:
        self.path = Path(path)
        self.layout = layout
        self.dense = TensorDict.load_memmap(self.path / "samples")
        self.offsets = np.load(self.path / OFFSETS)
        self._blobs: np.memmap | None = None
        if len(self.offsets) != self.dense.batch_size[0] + 1:
            raise ValueError(f"{self.path}: {len(self.offsets) - 1} blobs for {self.dense.batch_size[0]} samples")

    def __getstate__(self) -> dict:
        return {"path": self.path, "layout": self.layout}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["path"], state["layout"])

    @property
    def batch_size(self) -> torch.Size:
        return self.dense.batch_size

    def __len__(self) -> int:
        return self.dense.batch_size[0]

    def get(self, key: NestedKey) -> torch.Tensor:
        if key in ENCODED_KEYS:
            return self[:].get(key)
        return self.dense.get(key)

    def __getitem__(self, index: NestedKey | int | slice | torch.Tensor) -> TensorDictBase | torch.Tensor:
        if isinstance(index, tuple | str):
            return self.get(index)
        if isinstance(index, int | np.integer) or (isinstance(index, torch.Tensor) and index.dim() == 0):
            return self[torch.tensor([int(index)])][0]
        rows = torch.arange(len(self))[index] if isinstance(index, slice) else torch.as_tensor(index)
        rows = torch.nonzero(rows).squeeze(-1) if rows.dtype == torch.bool else rows.long()
        rows = torch.where(rows < 0, rows + len(self), rows)
        out = self.dense[rows]
        out.update(self._decode(rows.numpy()))
        return out

    def _decode(self, rows: np.ndarray) -> dict:
        if self._blobs is None:
            self._blobs = np.memmap(self.path / BLOBS, dtype=np.uint8, mode="r")
        c, x, y = self.layout["raster_shape"]
        gx, gy = self.layout["grid_shape"]
        dtype = np.dtype(self.layout["raster_dtype"])
        n_plane, n_bits, n_mask = x * y * dtype.itemsize, (x * y + 7) // 8, (gx * gy + 7) // 8
        # float16 output assembled as its bit patterns: a binary plane is bits * 0x3C00 (1.0 in float16), an
        # integer multiply numpy vectorises (a uint8 -> float16 conversion is ~10x slower on CPU)
        out = np.empty((len(rows), c, x * y), dtype=np.uint16)
        masks = np.empty((len(rows), 2, n_mask), dtype=np.uint8)
        for i, r in enumerate(rows):
            raw = zlib.decompress(self._blobs[self.offsets[r] : self.offsets[r + 1]])
            at = c
            for ch, is_binary in enumerate(raw[:c]):
                if is_binary:
                    bits = np.unpackbits(np.frombuffer(raw, np.uint8, n_bits, at), count=x * y)
                    np.multiply(bits, FLOAT16_ONE_BITS, out=out[i, ch])
                    at += n_bits
                else:
                    plane = torch.from_numpy(np.frombuffer(raw, dtype, x * y, at).copy())
                    out[i, ch] = dequantize_raster(plane).numpy().view(np.uint16)
                    at += n_plane
            masks[i] = np.frombuffer(raw, np.uint8, 2 * n_mask, at).reshape(2, n_mask)
        raster = torch.from_numpy(out.view(np.float16)).view(len(rows), c, x, y)
        mask_bits = np.unpackbits(masks, axis=2, count=gx * gy).view(bool).reshape(len(rows), 2, gx, gy)
        return {
            keys.RASTER: raster,
            keys.REACHABLE_MASK: torch.from_numpy(mask_bits[:, 0]),
            keys.ROUTE_MASK: torch.from_numpy(mask_bits[:, 1]),
        }
