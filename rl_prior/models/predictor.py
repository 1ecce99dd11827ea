"""The predictor: context encoders -> graph propagation over the scene -> MTP head -> ``TrajectoryMixture``.

Wrapped as a TensorDict module reading the observation, ``context`` and ``keys.OBSERVED_META`` (the world
poses and scene ids of the interaction graph), and writing the mixture parameters under ``policy``;
``make_actor`` makes it the TorchRL policy ``ProbabilisticActor(..., distribution_class=TrajectoryMixture)``.
Batched ``[B]`` or one unbatched actor (as gymnasium and TorchRL's ``GymEnv`` give it).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict.nn import InteractionType, TensorDictModule
from torch import Tensor, nn
from torchrl.modules import ProbabilisticActor

from rl_prior import keys
from rl_prior.baselines import constant_velocity_path, last_velocity
from rl_prior.distributions import SIGMA_MIN, TrajectoryMixture
from rl_prior.models.encoders import HistoryEncoder, NeighbourEncoder, RasterEncoder
from rl_prior.models.interaction import GraphPropagation

ANCHORS = ("constant_velocity", "none")
"""What the waypoint means are offsets from (``ModelConfig.anchor``)."""

RECONSTRUCTION_LOGITS = (keys.POLICY, "reachable_logits")  # [B, X/4, Y/4] auxiliary head output


@dataclass(frozen=True)
class ModelConfig:
    """Sizes of the predictor (defaults train on CPU in minutes); the ``model`` section of the training config.

    The trainer takes ``num_features``, ``history_steps`` and ``raster_channels`` from the samples and
    ``reconstruction`` from ``objective.prior`` (``rl_prior.training.build.model_config``).
    """

    num_modes: int = 16  # K
    num_waypoints: int = 11  # T (0..5 s every 0.5 s)
    num_features: int = 8  # F of the history (rl_prior.data.HISTORY_FEATURES); training: from the samples
    history_steps: int = 11  # H of the history; training: from the samples
    raster_channels: int = 8  # C of the input raster (rl_prior.maps.raster.INPUT_CHANNELS); training: samples
    width: int = 64  # feature width everywhere
    raster_depth: int = 4  # stride-2 conv layers of the raster CNN
    interaction_rounds: int = 2  # graph-propagation rounds over the actors of a scene (0: no interaction)
    reconstruction: bool = False  # the auxiliary reachable-lanes reconstruction head (ablation); training: set
    sigma_min: float = SIGMA_MIN  # metres, floor of the waypoint standard deviations
    rho_max: float = 0.95  # bound of the waypoint correlation coefficients
    step_scale: float = 2.0  # metres per unit of the head's per-waypoint displacement output
    anchor: str = "constant_velocity"  # constant_velocity: means = that forecast + learned offsets | none
    waypoint_dt: float = 0.5  # s between waypoints (the anchor's clock); training: from the samples
    normalize_inputs: bool = True  # divide history features by encoders.HISTORY_SCALE


def scene_ids(scenario_index: Tensor, time_index: Tensor) -> Tensor:
    """One id per (scenario, prediction time): the actors that share it form an interaction graph."""
    return scenario_index * 1_000_003 + time_index


class ForecastNet(nn.Module):
    """Tensors in, ``(logits, loc, scale_tril[, reachable_logits])`` out; see the module docstring."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        c = config
        self.config = c
        if c.anchor not in ANCHORS:
            raise ValueError(f"model.anchor must be one of {ANCHORS}, got {c.anchor!r}")
        if c.anchor == "constant_velocity" and c.num_features < 6:
            raise ValueError(
                f"model.anchor=constant_velocity reads vx, vy (history features 4, 5), got "
                f"{c.num_features} features: use anchor=none"
            )
        self.history = HistoryEncoder(c.num_features, c.width, c.history_steps, c.normalize_inputs)
        self.neighbours = NeighbourEncoder(self.history, c.width)
        self.raster = RasterEncoder(c.raster_channels, c.width, c.raster_depth)
        self.fuse = nn.Sequential(nn.Linear(3 * c.width, c.width), nn.ReLU())
        self.interaction = GraphPropagation(c.width, c.interaction_rounds)
        self.head = nn.Sequential(
            nn.Linear(2 * c.width, 2 * c.width),
            nn.ReLU(),
            nn.Linear(2 * c.width, c.num_modes * (1 + 5 * c.num_waypoints)),
        )
        if c.reconstruction:
            self.decoder = nn.Sequential(
                nn.Conv2d(self.raster.out_channels, 32, 3, padding=1),
                nn.ReLU(),
                nn.Conv2d(32, 1, 1),
            )

    def forward(
        self,
        history: Tensor,
        history_valid: Tensor,
        neighbours: Tensor,
        neighbours_valid: Tensor,
        raster: Tensor,
        world_pose: Tensor,
        scenario_index: Tensor,
        time_index: Tensor,
    ) -> tuple[Tensor, ...]:
        if history.dim() == 2:  # one unbatched actor (a gymnasium observation): a batch of one
            batched = (history, history_valid, neighbours, neighbours_valid, raster, world_pose)
            extra = (scenario_index, time_index)
            out = self(*(x.unsqueeze(0) for x in batched), *(x.reshape(1) for x in extra))
            return tuple(x.squeeze(0) for x in out)
        c = self.config
        h_actor = self.history(history, history_valid)
        h_nb = self.neighbours(neighbours, neighbours_valid)
        h_map, fmap = self.raster(raster)
        state = self.fuse(torch.cat([h_actor, h_nb, h_map], -1))
        state = self.interaction(state, world_pose, scene_ids(scenario_index, time_index))
        out = self.head(torch.cat([state, h_map], -1))
        k, t = c.num_modes, c.num_waypoints
        scores, raw = out[:, :k], out[:, k:].unflatten(-1, (k, t, 5))
        # waypoint means as accumulated displacements: smooth trajectories from the first step of training
        loc = torch.cumsum(raw[..., :2] * c.step_scale, dim=-2)
        loc = loc - loc[..., :1, :]  # the first waypoint is the present position, actor frame origin
        if c.anchor == "constant_velocity":  # every mode starts as the constant-velocity guess; it learns offsets
            times = torch.arange(t, dtype=loc.dtype, device=loc.device) * c.waypoint_dt
            loc = loc + constant_velocity_path(last_velocity(history), times).unsqueeze(1)
        waypoint_params = torch.cat([loc, raw[..., 2:]], -1)
        d = TrajectoryMixture.from_raw(scores, waypoint_params, c.sigma_min, c.rho_max, validate_args=False)
        if not c.reconstruction:
            return d.logits, d.loc, d.scale_tril
        size = (raster.shape[-2] // 4, raster.shape[-1] // 4)
        recon = F.interpolate(self.decoder(fmap), size=size, mode="bilinear", align_corners=False)
        return d.logits, d.loc, d.scale_tril, recon.squeeze(1)


POLICY_IN_KEYS = [
    keys.HISTORY,
    keys.HISTORY_VALID,
    keys.NEIGHBOURS,
    keys.NEIGHBOURS_VALID,
    keys.RASTER,
    *keys.OBSERVED_META,
]
"""What the policy reads: all of it is observation in both environments."""


def make_policy(config: ModelConfig) -> TensorDictModule:
    """The predictor as a TensorDict module writing ``keys.MIXTURE_PARAMS`` (and the reconstruction logits)."""
    out_keys = list(keys.MIXTURE_PARAMS) + ([RECONSTRUCTION_LOGITS] if config.reconstruction else [])
    return TensorDictModule(ForecastNet(config), in_keys=POLICY_IN_KEYS, out_keys=out_keys)


def make_actor(policy: TensorDictModule, num_samples: int | None = None) -> ProbabilisticActor:
    """The TorchRL stochastic policy: the predictor followed by a ``TrajectoryMixture`` over ``action``."""
    return ProbabilisticActor(
        policy,
        in_keys={"logits": keys.LOGITS, "loc": keys.LOC, "scale_tril": keys.SCALE_TRIL},
        out_keys=[keys.ACTION],
        distribution_class=TrajectoryMixture,
        distribution_kwargs={"validate_args": False},
        num_samples=num_samples,
        default_interaction_type=InteractionType.RANDOM,
    )
