"""Actor-actor interaction by graph propagation over the actors of a scene (after SpAGNN, Casas et al. 2019).

Nodes are the actors of one scene (same scenario and prediction time) in the batch; every pair is an edge.
A message from j to i is an MLP of j's state and j's pose in i's frame (x, y, cos, sin of the relative heading),
aggregated by a masked max and folded into i's state by a GRU cell, for a few rounds.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from rl_prior.models.encoders import masked_max


def relative_poses(world_pose: Tensor) -> Tensor:
    """``[B, B, 4]``: actor j's pose in actor i's frame, ``(x, y, cos dtheta, sin dtheta)`` (x, y scaled /50 m),
    computed in the poses' dtype (float64 world coordinates keep centimetres far from the city origin)."""
    xy, heading = world_pose[:, :2], world_pose[:, 2]
    d = xy[None, :, :] - xy[:, None, :]  # [i, j, 2] world offset of j from i
    c, s = torch.cos(heading)[:, None], torch.sin(heading)[:, None]
    x = c * d[..., 0] + s * d[..., 1]
    y = -s * d[..., 0] + c * d[..., 1]
    dth = heading[None, :] - heading[:, None]
    return torch.stack([x / 50.0, y / 50.0, torch.cos(dth), torch.sin(dth)], -1)


def scene_adjacency(scene_id: Tensor) -> Tensor:
    """``[B, B]`` bool: i and j are different actors of the same scene."""
    same = scene_id[:, None] == scene_id[None, :]
    return same & ~torch.eye(len(scene_id), dtype=torch.bool, device=scene_id.device)


class GraphPropagation(nn.Module):
    """``rounds`` of message passing over the actors of each scene."""

    def __init__(self, width: int, rounds: int) -> None:
        super().__init__()
        self.rounds = rounds
        self.message = nn.Sequential(nn.Linear(width + 4, width), nn.ReLU(), nn.Linear(width, width), nn.ReLU())
        self.update = nn.GRUCell(width, width)

    def forward(self, state: Tensor, world_pose: Tensor, scene_id: Tensor) -> Tensor:
        if self.rounds == 0:
            return state
        rel = relative_poses(world_pose).to(state.dtype)  # city coordinates are float64; offsets fit float32
        adj = scene_adjacency(scene_id)
        b = state.shape[0]
        for _ in range(self.rounds):
            sender = state[None, :, :].expand(b, b, -1)  # [i, j, width]
            msg = self.message(torch.cat([sender, rel], -1))
            state = self.update(masked_max(msg, adj, dim=1), state)
        return state
