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
from rl_prior.baselines import constant_velocity_path, lane_constant_velocity_path, last_velocity
from rl_prior.constants import HISTORY_STEPS, NUM_WAYPOINTS, WAYPOINT_DT
from rl_prior.distributions import RHO_MAX, SIGMA_MIN, TrajectoryMixture
from rl_prior.models.encoders import (
    LANE_PATH_SCALE,
    HistoryEncoder,
    LanePathEncoder,
    NeighbourEncoder,
    RasterEncoder,
)
from rl_prior.models.interaction import GraphPropagation

ANCHORS = ("lane", "constant_velocity", "none")
"""What the waypoint means are offsets from (``ModelConfig.anchor``): ``lane``, the first half of the modes
start on the lane-following forecast (``baselines.lane_constant_velocity_path``) and the rest on constant
velocity; ``constant_velocity``, every mode on constant velocity; ``none``, the present position."""

RECONSTRUCTION_LOGITS = keys.RECONSTRUCTION_LOGITS


@dataclass(frozen=True)
class ModelConfig:
    """Sizes of the predictor (defaults train on CPU in minutes); the ``model`` section of the training config.

    The trainer takes ``num_features``, ``history_steps``, ``raster_channels`` and ``lane_path_points`` from
    the samples, ``num_waypoints`` and ``waypoint_dt`` from their config (``data.samples``: the training
    config refuses a ``model`` section that names others) and ``reconstruction`` from ``objective.prior``
    (``rl_prior.training.build.model_config``).
    """

    num_modes: int = 16  # K
    num_waypoints: int = NUM_WAYPOINTS  # T (0..5 s every 0.5 s); training: data.samples.num_waypoints
    num_features: int = 8  # F of the history (rl_prior.data.HISTORY_FEATURES); training: from the samples
    history_steps: int = HISTORY_STEPS  # H of the history; training: from the samples
    raster_channels: int = 8  # C of the input raster (rl_prior.maps.raster.INPUT_CHANNELS); training: samples
    width: int = 64  # feature width everywhere
    raster_depth: int = 4  # stride-2 conv layers of the raster CNN
    interaction_rounds: int = 2  # graph-propagation rounds over the actors of a scene (0: no interaction)
    reconstruction: bool = False  # the auxiliary reachable-lanes reconstruction head (ablation); training: set
    sigma_min: float = SIGMA_MIN  # metres, floor of the waypoint standard deviations
    rho_max: float = RHO_MAX  # bound of the waypoint correlation coefficients
    step_scale: float = 2.0  # metres per unit of the head's per-waypoint displacement output
    anchor: str = "lane"  # means = anchor + learned offsets: lane | constant_velocity | none (ANCHORS)
    lane_path_input: bool = True  # encode the lane path (keys.LANE_PATH) as a context feature
    lane_path_points: int = 32  # N of the lane path (rl_prior.maps.lane_path); training: from the samples
    score_trajectories: bool = True  # each mode's logit also reads its own mean trajectory (ModeScorer)
    waypoint_dt: float = WAYPOINT_DT  # s between waypoints (the anchor's clock); training: data.samples.waypoint_dt
    normalize_inputs: bool = True  # divide history features by encoders.HISTORY_SCALE

    def __post_init__(self) -> None:
        if self.anchor not in ANCHORS:
            raise ValueError(f"model.anchor must be one of {ANCHORS}, got {self.anchor!r}")


def scene_ids(scenario_index: Tensor, time_index: Tensor) -> Tensor:
    """One id per (scenario, prediction time): the actors that share it form an interaction graph."""
    return scenario_index * 1_000_003 + time_index


class ForecastNet(nn.Module):
    """Tensors in, ``(logits, loc, scale_tril[, reachable_logits])`` out; see the module docstring."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        c = config
        self.config = c
        if c.anchor != "none" and c.num_features < 6:
            raise ValueError(
                f"model.anchor={c.anchor} reads vx, vy (history features 4, 5), got "
                f"{c.num_features} features: use anchor=none"
            )
        self.history = HistoryEncoder(c.num_features, c.width, c.history_steps, c.normalize_inputs)
        self.neighbours = NeighbourEncoder(self.history, c.width)
        self.raster = RasterEncoder(c.raster_channels, c.width, c.raster_depth)
        self.lane_path = LanePathEncoder(c.width, c.lane_path_points) if c.lane_path_input else None
        self.fuse = nn.Sequential(nn.Linear((4 if c.lane_path_input else 3) * c.width, c.width), nn.ReLU())
        self.interaction = GraphPropagation(c.width, c.interaction_rounds)
        self.head = nn.Sequential(
            nn.Linear(2 * c.width, 2 * c.width),
            nn.ReLU(),
            nn.Linear(2 * c.width, c.num_modes * (1 + 5 * c.num_waypoints)),
        )
        self.scorer = ModeScorer(c.width, c.num_waypoints) if c.score_trajectories else None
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
        lane_path: Tensor | None = None,
        lane_path_valid: Tensor | None = None,
    ) -> tuple[Tensor, ...]:
        if history.dim() == 2:  # one unbatched actor (a gymnasium observation): a batch of one
            batched = (history, history_valid, neighbours, neighbours_valid, raster, world_pose)
            extra = (scenario_index, time_index)
            lane = () if lane_path is None else (lane_path.unsqueeze(0), lane_path_valid.reshape(1))
            out = self(*(x.unsqueeze(0) for x in batched), *(x.reshape(1) for x in extra), *lane)
            return tuple(x.squeeze(0) for x in out)
        c = self.config
        if reads_lane_path(c) and (lane_path is None or lane_path_valid is None):
            raise ValueError("ForecastNet: this model reads the lane path (anchor=lane or lane_path_input); pass it")
        h_actor = self.history(history, history_valid)
        h_nb = self.neighbours(neighbours, neighbours_valid)
        h_map, fmap = self.raster(raster)
        features = [h_actor, h_nb, h_map]
        if self.lane_path is not None:
            features.append(self.lane_path(lane_path, lane_path_valid))
        state = self.fuse(torch.cat(features, -1))
        state = self.interaction(state, world_pose, scene_ids(scenario_index, time_index))
        out = self.head(torch.cat([state, h_map], -1))
        k, t = c.num_modes, c.num_waypoints
        scores, raw = out[:, :k], out[:, k:].unflatten(-1, (k, t, 5))
        # waypoint means as accumulated displacements: smooth trajectories from the first step of training
        loc = torch.cumsum(raw[..., :2] * c.step_scale, dim=-2)
        loc = loc - loc[..., :1, :]  # the first waypoint is the present position, actor frame origin
        if c.anchor != "none":  # every mode starts as a kinematic guess (ANCHORS); the head learns offsets
            loc = loc + anchors(c, history, lane_path, lane_path_valid)
        if self.scorer is not None:
            scores = scores + self.scorer(state, loc)
        waypoint_params = torch.cat([loc, raw[..., 2:]], -1)
        d = TrajectoryMixture.from_raw(scores, waypoint_params, c.sigma_min, c.rho_max, validate_args=False)
        if not c.reconstruction:
            return d.logits, d.loc, d.scale_tril
        size = (raster.shape[-2] // 4, raster.shape[-1] // 4)
        recon = F.interpolate(self.decoder(fmap), size=size, mode="bilinear", align_corners=False)
        return d.logits, d.loc, d.scale_tril, recon.squeeze(1)


class ModeScorer(nn.Module):
    """Each mode's logit from the actor's state and that mode's own mean trajectory: ``s_k = f(h, mu^k)``.

    The head's logits alone read only ``h``, one vector for all K modes, and have to learn which output slot
    holds which kind of trajectory. Scoring the trajectory itself, as MultiPath scores its anchors and TNT its
    candidate trajectories, lets the logit compare a mode's speed and turn with the context. Measured at 300
    steps (docs/benchmarks-history.md, issue 11), it brings the left turners' point forecast from 9.20 to
    6.58 m and leaves straight traffic at the constant-velocity guess. The means enter detached, in units of
    ``LANE_PATH_SCALE``: the cross-entropy ranks the modes; it does not move them.
    """

    def __init__(self, width: int, num_waypoints: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(width + 2 * num_waypoints, width), nn.ReLU(), nn.Linear(width, 1))

    def forward(self, state: Tensor, loc: Tensor) -> Tensor:
        """``state [B, W]``, ``loc [B, K, T, 2]`` -> ``[B, K]`` logit contributions."""
        k = loc.shape[1]
        trajectory = (loc.detach() / LANE_PATH_SCALE).flatten(-2)  # [B, K, 2T]
        return self.net(torch.cat([state[:, None].expand(-1, k, -1), trajectory], -1)).squeeze(-1)


POLICY_IN_KEYS = [
    keys.HISTORY,
    keys.HISTORY_VALID,
    keys.NEIGHBOURS,
    keys.NEIGHBOURS_VALID,
    keys.RASTER,
    *keys.OBSERVED_META,
    keys.LANE_PATH,
    keys.LANE_PATH_VALID,
]
"""What the policy reads (the last two only where ``reads_lane_path``): all of it is observation in both
environments."""


def reads_lane_path(config: ModelConfig) -> bool:
    """Whether the predictor reads ``keys.LANE_PATH`` (the lane anchor or the lane-path feature)."""
    return config.anchor == "lane" or config.lane_path_input


def policy_in_keys(config: ModelConfig) -> list:
    """The observation keys the predictor of ``config`` reads, in its ``forward``'s order."""
    return POLICY_IN_KEYS if reads_lane_path(config) else POLICY_IN_KEYS[:-2]


def anchors(config: ModelConfig, history: Tensor, lane_path: Tensor | None, lane_path_valid: Tensor | None) -> Tensor:
    """``[B, K, T, 2]``: each mode's kinematic anchor (``ANCHORS``) at ``t_k = k * waypoint_dt``."""
    c = config
    times = torch.arange(c.num_waypoints, dtype=history.dtype, device=history.device) * c.waypoint_dt
    velocity = last_velocity(history).to(history.dtype)
    cv = constant_velocity_path(velocity, times).unsqueeze(1)  # [B, 1, T, 2]
    if c.anchor == "constant_velocity":
        return cv.expand(-1, c.num_modes, -1, -1)
    lane = lane_constant_velocity_path(lane_path.to(history.dtype), lane_path_valid, velocity, times).unsqueeze(1)
    half = c.num_modes // 2  # lane modes first: with K = 1 (the unimodal row) the one mode follows the lane
    return torch.cat([lane.expand(-1, max(half, 1), -1, -1), cv.expand(-1, c.num_modes - max(half, 1), -1, -1)], 1)


def make_policy(config: ModelConfig) -> TensorDictModule:
    """The predictor as a TensorDict module writing ``keys.MIXTURE_PARAMS`` (and the reconstruction logits)."""
    out_keys = list(keys.MIXTURE_PARAMS) + ([RECONSTRUCTION_LOGITS] if config.reconstruction else [])
    return TensorDictModule(ForecastNet(config), in_keys=policy_in_keys(config), out_keys=out_keys)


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
