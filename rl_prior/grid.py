"""The actor-frame raster grid shared by the prior masks, the input raster and the reward lookup.

Convention (written once, here): a mask has shape ``[..., X, Y]``; row ``i`` covers actor-frame
``x in [x_min + i*res, x_min + (i+1)*res)`` (forward), column ``j`` covers ``y in [y_min + j*res, ...)``
(left). The paper's rasters are 25 m x 70 m at 4 m/pixel; 4 m is coarser than a 3.5 m lane, so the
default here is 0.5 m/pixel over 100 m x 80 m: 5 s at 16 m/s (80 m) ahead, turns reaching 40 m sideways,
and 20 m behind for stopped or reversing actors.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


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

    def pixel_index(self, points: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Integer pixel of each actor-frame point ``[..., 2]``.

        Returns ``(row, col, in_extent)``; row and col are clamped into the grid so they can always be used
        as gather indices, and ``in_extent`` says which points really fall inside it.
        """
        nx, ny = self.shape
        row = torch.floor((points[..., 0] - self.x_min) / self.resolution).long()
        col = torch.floor((points[..., 1] - self.y_min) / self.resolution).long()
        in_extent = (row >= 0) & (row < nx) & (col >= 0) & (col < ny)
        return row.clamp_(0, nx - 1), col.clamp_(0, ny - 1), in_extent

    def pixel_centers(self, dtype: torch.dtype = torch.float32) -> Tensor:
        """Actor-frame centres of all pixels, ``[X, Y, 2]``."""
        nx, ny = self.shape
        xs = self.x_min + (torch.arange(nx, dtype=dtype) + 0.5) * self.resolution
        ys = self.y_min + (torch.arange(ny, dtype=dtype) + 0.5) * self.resolution
        return torch.stack(torch.meshgrid(xs, ys, indexing="ij"), dim=-1)


def lookup_mask(mask: Tensor, points: Tensor, grid: RasterGrid) -> tuple[Tensor, Tensor]:
    """Index actor-frame points into per-actor binary masks.

    Args:
        mask: ``[B, X, Y]`` bool masks, one per actor.
        points: ``[..., B, T, 2]`` actor-frame points (any leading dims, e.g. samples ``[S, B, T, 2]``).
        grid: the raster grid of ``mask``.

    Returns:
        ``(inside, in_extent)``, both ``[..., B, T]`` bool; ``inside`` is False outside the extent.
    """
    if mask.dim() != 3 or tuple(mask.shape[-2:]) != grid.shape:
        raise ValueError(f"lookup_mask: mask must be [B, {grid.shape[0]}, {grid.shape[1]}], got {tuple(mask.shape)}")
    if points.shape[-1] != 2 or points.dim() < 3 or points.shape[-3] != mask.shape[0]:
        raise ValueError(f"lookup_mask: points must be [..., B={mask.shape[0]}, T, 2], got {tuple(points.shape)}")
    nx, ny = grid.shape
    row, col, in_extent = grid.pixel_index(points)
    batch = torch.arange(mask.shape[0], device=points.device).view(-1, 1)
    flat = (batch * nx + row) * ny + col  # [..., B, T]
    inside = mask.reshape(-1)[flat] & in_extent
    return inside, in_extent
