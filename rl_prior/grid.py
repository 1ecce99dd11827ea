"""The actor-frame raster grid shared by the prior masks, the input raster and the reward lookup.

Convention (written once, here): a mask has shape ``[..., X, Y]``; row ``i`` covers actor-frame
``x in [x_min + i*res, x_min + (i+1)*res)`` (forward), column ``j`` covers ``y in [y_min + j*res, ...)``
(left). The paper's rasters are 25 m x 70 m at 4 m/pixel; 4 m is coarser than a 3.5 m lane, so the
default here is 0.5 m/pixel over 100 m x 80 m: 5 s at 16 m/s (80 m) ahead, turns reaching 40 m sideways,
and 20 m behind for stopped or reversing actors.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from rl_prior.finite import all_finite


@dataclass(frozen=True)
class RasterGrid:
    """Extent (metres, actor frame) and resolution (metres per pixel) of the actor-frame rasters."""

    x_min: float = -20.0
    x_max: float = 80.0
    y_min: float = -40.0
    y_max: float = 40.0
    resolution: float = 0.5

    def __post_init__(self) -> None:
        if not (self.x_max > self.x_min and self.y_max > self.y_min):
            raise ValueError(f"RasterGrid: empty extent x=[{self.x_min}, {self.x_max}), y=[{self.y_min}, {self.y_max})")
        if not self.resolution > 0:
            raise ValueError(f"RasterGrid: resolution must be positive, got {self.resolution}")
        for name, span in (("x", self.x_max - self.x_min), ("y", self.y_max - self.y_min)):
            n = span / self.resolution
            if abs(n - round(n)) > 1e-6:
                raise ValueError(
                    f"RasterGrid: {name} span {span} m is not a whole number of {self.resolution} m pixels"
                )

    @property
    def shape(self) -> tuple[int, int]:
        """``(X, Y)``: rows along x, columns along y."""
        return (
            round((self.x_max - self.x_min) / self.resolution),
            round((self.y_max - self.y_min) / self.resolution),
        )

    def pixel_centers(self, dtype: torch.dtype = torch.float32) -> Tensor:
        """Actor-frame centres of all pixels, ``[X, Y, 2]``."""
        nx, ny = self.shape
        xs = self.x_min + (torch.arange(nx, dtype=dtype) + 0.5) * self.resolution
        ys = self.y_min + (torch.arange(ny, dtype=dtype) + 0.5) * self.resolution
        return torch.stack(torch.meshgrid(xs, ys, indexing="ij"), dim=-1)


def lookup_masks(masks: Sequence[Tensor], points: Tensor, grid: RasterGrid) -> tuple[list[Tensor], Tensor]:
    """Index actor-frame points into several per-actor binary masks at once (one index computation).

    Args:
        masks: each ``[B, X, Y]`` bool, one mask per actor.
        points: ``[..., B, T, 2]`` actor-frame points (any leading dims, e.g. samples ``[S, B, T, 2]``).
        grid: the raster grid of the masks.

    Returns:
        ``(insides, in_extent)``: one ``[..., B, T]`` bool per mask (False outside the extent), and
        ``in_extent [..., B, T]``.
    """
    if not masks:
        raise ValueError("lookup_masks: no masks given")
    b = masks[0].shape[0] if masks[0].dim() == 3 else -1
    for mask in masks:
        if mask.dim() != 3 or tuple(mask.shape[-2:]) != grid.shape or mask.shape[0] != b:
            raise ValueError(
                f"lookup_masks: masks must be [B, {grid.shape[0]}, {grid.shape[1]}], got {tuple(mask.shape)}"
            )
    if points.shape[-1] != 2 or points.dim() < 3 or points.shape[-3] != b:
        raise ValueError(f"lookup_masks: points must be [..., B={b}, T, 2], got {tuple(points.shape)}")
    flat, in_extent = flat_pixel_index(points, grid)
    insides = [mask.reshape(-1)[flat] & in_extent for mask in masks]
    return insides, in_extent


def check_finite(points: Tensor, what: str) -> None:
    """Raise ``ValueError`` naming ``what`` if ``points`` hold NaN or inf (``all_finite``: one reduction)."""
    if not all_finite(points):
        raise ValueError(f"{what}: {int((~torch.isfinite(points)).sum())} values are NaN or inf")


def flat_pixel_index(
    points: Tensor, grid: RasterGrid, check: bool = True, batch_first: bool = False
) -> tuple[Tensor, Tensor]:
    """Index of each point ``[..., B, T, 2]`` (or ``[B, ..., T, 2]`` with ``batch_first``) into its
    actor's mask flattened as ``[B * X * Y]`` (int32, clamped into the grid so it is always a valid gather
    index), and ``in_extent`` of the points' shape without the last dim.

    Written for throughput (the reward's hot path): x and y are handled as separate strided views with scalar
    operands (broadcasting against a size-2 last dim is several times slower in eager torch), and the clamped
    coordinates are truncated, which equals floor once non-negative. NaN/inf points raise ``ValueError``
    unless ``check=False`` (the caller has checked).
    """
    if check:
        check_finite(points, "flat_pixel_index: points")
    nx, ny = grid.shape
    inv = 1.0 / grid.resolution
    r = (points[..., 0] - grid.x_min) * inv  # continuous row
    c = (points[..., 1] - grid.y_min) * inv  # continuous column
    in_extent = (r >= 0) & (r < nx) & (c >= 0) & (c < ny)
    b = points.shape[0] if batch_first else points.shape[-3]
    view = (b,) + (1,) * (points.dim() - 2) if batch_first else (b, 1)
    base = (torch.arange(b, dtype=torch.int32, device=points.device) * (nx * ny)).view(view)
    flat = r.clamp_(0, nx - 1).to(torch.int32) * ny + c.clamp_(0, ny - 1).to(torch.int32) + base
    return flat, in_extent


def lookup_mask(mask: Tensor, points: Tensor, grid: RasterGrid) -> tuple[Tensor, Tensor]:
    """Index actor-frame points into per-actor binary masks.

    Args:
        mask: ``[B, X, Y]`` bool masks, one per actor.
        points: ``[..., B, T, 2]`` actor-frame points (any leading dims, e.g. samples ``[S, B, T, 2]``).
        grid: the raster grid of ``mask``.

    Returns:
        ``(inside, in_extent)``, both ``[..., B, T]`` bool; ``inside`` is False outside the extent.
    """
    (inside,), in_extent = lookup_masks([mask], points, grid)
    return inside, in_extent
