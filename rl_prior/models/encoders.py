"""Per-actor context encoders: the actor's past, its neighbours' pasts, and the actor-frame map raster."""

from __future__ import annotations

import torch
from torch import Tensor, nn


def masked_max(x: Tensor, valid: Tensor, dim: int) -> Tensor:
    """Max over ``dim`` of the valid entries (``valid`` broadcast to ``x`` without its last dim); 0 if none."""
    dim = dim % x.dim()  # ``valid`` has the same leading dims as ``x``
    filled = x.masked_fill(~valid.unsqueeze(-1), torch.finfo(x.dtype).min)
    out = filled.amax(dim)
    any_valid = valid.any(dim).unsqueeze(-1)
    return torch.where(any_valid, out, torch.zeros_like(out))


HISTORY_SCALE: dict[str, float] = {
    "x": 20.0,
    "y": 20.0,
    "cos_heading": 1.0,
    "sin_heading": 1.0,
    "vx": 10.0,
    "vy": 10.0,
    "length": 5.0,
    "width": 2.0,
}
"""Typical magnitude of each feature of ``rl_prior.data.HISTORY_FEATURES`` (same order; a test checks it):
positions in tens of metres, speeds near 10 m/s, a car's size. The encoder divides by it so that every input
is O(1) whatever the unit, which Adam's single learning rate needs (raw, positions were 40x the headings)."""


class HistoryEncoder(nn.Module):
    """An MLP over the flattened past ``[..., H, F]`` (oldest first), invalid steps zeroed and flagged.

    With ``normalize`` (the default) each feature is first divided by its ``HISTORY_SCALE`` (features past the
    known ones by 1).

    Returns ``[..., width]``. Used for the actor and, with shared weights, for each of its neighbours. An MLP
    rather than a recurrent net: H is fixed and short (11 steps), and one matmul per layer is several times
    faster on CPU than stepping a GRU through time for B x N sequences.
    """

    def __init__(self, num_features: int, width: int, num_steps: int = 11, normalize: bool = True) -> None:
        super().__init__()
        self.num_steps = num_steps
        scale = list(HISTORY_SCALE.values())[:num_features] + [1.0] * max(0, num_features - len(HISTORY_SCALE))
        self.register_buffer(
            "inv_scale", 1.0 / torch.tensor(scale if normalize else [1.0] * num_features), persistent=False
        )
        self.net = nn.Sequential(
            nn.Linear(num_steps * (num_features + 1), width), nn.ReLU(), nn.Linear(width, width), nn.ReLU()
        )

    def forward(self, history: Tensor, valid: Tensor) -> Tensor:
        if history.shape[-2] != self.num_steps:
            raise ValueError(f"HistoryEncoder: expected {self.num_steps} history steps, got {history.shape[-2]}")
        x = history * self.inv_scale * valid.unsqueeze(-1)
        x = torch.cat([x, valid.unsqueeze(-1).to(x.dtype)], -1)
        return self.net(x.flatten(-2))


class NeighbourEncoder(nn.Module):
    """Neighbours' pasts (in the actor's frame) -> one interaction feature by a masked max over neighbours."""

    def __init__(self, history_encoder: HistoryEncoder, width: int) -> None:
        super().__init__()
        self.history_encoder = history_encoder
        self.proj = nn.Sequential(nn.Linear(width, width), nn.ReLU())

    def forward(self, neighbours: Tensor, valid: Tensor) -> Tensor:
        h = self.proj(self.history_encoder(neighbours, valid))  # [B, N, width]
        return masked_max(h, valid.any(-1), dim=-2)


def avg_pool_2x2(x: Tensor) -> Tensor:
    """``F.avg_pool2d(x.float(), 2)`` of ``x [..., X, Y]`` (float16 or any dtype), bit for bit, without the
    full-size float32 copy: each of the four strided quarters is converted as it is added, in ``avg_pool2d``'s
    own order (row 0 col 0, row 0 col 1, row 1 col 0, row 1 col 1; then / 4; ``+ 0.0`` turns the one value
    that order gives otherwise, a -0.0 from four -0.0, into its +0.0). A quarter of the memory traffic of
    convert-then-pool, and on CPU several times faster than ``avg_pool2d``'s NCHW kernel. Odd sizes: that."""
    if x.shape[-2] % 2 or x.shape[-1] % 2:
        return torch.nn.functional.avg_pool2d(x.float(), 2)
    v = x.unflatten(-1, (x.shape[-1] // 2, 2)).unflatten(-3, (x.shape[-2] // 2, 2))  # [..., X/2, 2, Y/2, 2]
    out = v[..., 0, :, 0].to(torch.float32, copy=True)  # a copy even of float32 input: added to in place
    out += v[..., 0, :, 1]
    out += v[..., 1, :, 0]
    out += v[..., 1, :, 1]
    return out.div_(4.0).add_(0.0)


class AvgPool2x2(nn.Module):
    """The raster CNN's first layer: 2x2 average pooling in float32 of any input dtype (``avg_pool_2x2``)."""

    def forward(self, x: Tensor) -> Tensor:
        return avg_pool_2x2(x)


class RasterEncoder(nn.Module):
    """A small CNN over the actor-frame raster ``[B, C, X, Y]``.

    Returns the pooled feature ``[B, width]`` and the last feature map (for the reconstruction head). The first
    layer pools 2x2 (0.5 m -> 1 m cells) because a CPU-sized model cannot afford full resolution everywhere.
    """

    def __init__(self, channels: int, width: int, depth: int = 4) -> None:
        super().__init__()
        layers: list[nn.Module] = [AvgPool2x2()]  # no parameters: checkpoints of nn.AvgPool2d(2) load
        c = channels
        for i in range(depth):
            out = min(width, 16 * 2**i)
            # GroupNorm, not BatchNorm: an actor's features must not depend on which actors share its batch
            # (scene batches are small and uneven, and data-parallel shards must reproduce one process)
            layers += [nn.Conv2d(c, out, 3, stride=2, padding=1), nn.GroupNorm(min(8, out // 4), out), nn.ReLU()]
            c = out
        self.features = nn.Sequential(*layers)
        self.proj = nn.Linear(c, width)
        self.out_channels = c
        self.stride = 2 ** (depth + 1)

    def forward(self, raster: Tensor) -> tuple[Tensor, Tensor]:
        fmap = self.features(raster)  # the first layer pools in float32 (AvgPool2x2), whatever the storage dtype
        return torch.relu(self.proj(fmap.amax((-2, -1)))), fmap


class LanePathEncoder(nn.Module):
    """An MLP over the lane-following path ``[B, N, 2]`` (actor frame, ``keys.LANE_PATH``) and its validity.

    Returns ``[B, width]``. The path says where the lane goes (a turn, its length ahead) in a form the small
    raster CNN needs many steps to extract; points are divided by ``LANE_PATH_SCALE`` metres, and an actor
    without a lane (all-zero path) is flagged by the validity input.
    """

    def __init__(self, width: int, num_points: int = 32) -> None:
        super().__init__()
        self.num_points = num_points
        self.net = nn.Sequential(nn.Linear(2 * num_points + 1, width), nn.ReLU(), nn.Linear(width, width), nn.ReLU())

    def forward(self, path: Tensor, valid: Tensor) -> Tensor:
        if path.shape[-2] != self.num_points:
            raise ValueError(f"LanePathEncoder: expected {self.num_points} path points, got {path.shape[-2]}")
        x = (path.float() / LANE_PATH_SCALE) * valid[..., None, None]
        return self.net(torch.cat([x.flatten(-2), valid[..., None].float()], -1))


LANE_PATH_SCALE = 20.0
"""Metres per unit of the lane-path encoder's input (as the history's positions, ``HISTORY_SCALE``)."""
