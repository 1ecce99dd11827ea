"""What a sample is: ``SampleConfig`` (what a sample holds; part of the cache key), the per-step history
features, the input raster's storage, ``ActorState`` and ``PriorMasks`` (what the producers of
``rl_prior.data.producers`` exchange with the builder, ``rl_prior.data.samples``) and ``SampleCounts`` (what
building did). The sample's keys are ``rl_prior.keys``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Literal, get_args

import numpy as np
import torch

from rl_prior.constants import HISTORY_DT, HISTORY_STEPS, NUM_WAYPOINTS, WAYPOINT_DT
from rl_prior.grid import RasterGrid

HISTORY_FEATURES: tuple[str, ...] = ("x", "y", "cos_heading", "sin_heading", "vx", "vy", "length", "width")
"""Per-step features of ``HISTORY`` and ``NEIGHBOURS`` in the sampled actor's frame (m, m/s); 0 if invalid."""


RASTER_INT8_SCALE = 127.0
RasterDtype = Literal["float16", "int8"]
RASTER_DTYPES: tuple[str, ...] = get_args(RasterDtype)
"""The input raster's storage in the cache (``SampleConfig.raster_dtype``)."""


def dequantize_raster(raster: torch.Tensor) -> torch.Tensor:
    """An input raster stored as ``int8`` (see ``SampleConfig.raster_dtype``) as float16, else unchanged."""
    return raster.to(torch.float16) / RASTER_INT8_SCALE if raster.dtype == torch.int8 else raster


@dataclass(frozen=True)
class ActorState:
    """An actor at the prediction time, world frame: box centre, heading, box size, speed."""

    position: np.ndarray
    heading: float
    length: float
    width: float
    speed: float
    yaw_rate: float = 0.0  # rad/s over the last second of history (0 without one)


@dataclass(frozen=True)
class PriorMasks:
    """The paper's prior inputs in the actor frame: reachable lanes and SDV route, ``[X, Y]`` bool each; with
    ``distance_fields`` also the relaxations' fields ``[X, Y]`` float32 metres (else None)."""

    reachable: np.ndarray
    route: np.ndarray
    centerline_distance: np.ndarray | None = None
    reachable_distance: np.ndarray | None = None
    lane_path: np.ndarray | None = None  # [N, 2] float, actor frame (rl_prior.maps.lane_path); None: no lane


@dataclass(frozen=True)
class SampleConfig:
    """What a sample holds; part of the cache key."""

    history_steps: int = HISTORY_STEPS  # past states including the current one
    history_dt: float = HISTORY_DT  # s between history steps
    min_history_steps: int = 5  # logged history steps an actor needs to be sampled
    num_waypoints: int = NUM_WAYPOINTS  # T: ground-truth waypoints, the first at the prediction time (0..5 s)
    waypoint_dt: float = WAYPOINT_DT  # s between waypoints
    prediction_stride_s: float = 1.0  # s between the prediction times taken from one scenario
    max_neighbours: int = 16  # N nearest actors (any type but static) kept for interaction
    neighbour_radius_m: float = 50.0
    grid: RasterGrid = field(default_factory=RasterGrid)
    # the input raster's storage: "float16", or "int8" = round(127 * value) (its channels are 0/1 and cos/sin
    # in [-1, 1]: 0 and 1 stay exact, cos/sin within 1/254), which halves the cache; ``dequantize_raster``
    # (applied by ``SampleDataset``) turns it back into float16
    distance_fields: bool = False  # also store the relaxed priors' distance fields (float16, 64 KB each)
    raster_dtype: str = "float16"  # a ``RasterDtype``

    def __post_init__(self) -> None:
        if self.raster_dtype not in RASTER_DTYPES:
            raise ValueError(
                f"SampleConfig.raster_dtype (data.samples.raster_dtype) must be one of {RASTER_DTYPES}, "
                f"got {self.raster_dtype!r}"
            )

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class SampleCounts:
    """What building samples from scenarios did (counted, reported by the cache build)."""

    scenarios: int = 0
    samples: int = 0
    skipped_no_future: int = 0  # test-split (observed-only) scenarios skipped in training mode
    scenarios_without_samples: int = 0
    no_lane_path: int = 0  # samples whose actor has no associated lane (lane path zeros, marked invalid)

    def add(self, other: SampleCounts) -> None:
        for name in self.__dataclass_fields__:
            setattr(self, name, getattr(self, name) + getattr(other, name))
