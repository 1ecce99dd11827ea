"""The producers a sample's map inputs come from, injected into ``build_samples``: the prior masks
(``PriorFactory``) and the input raster (``RasterFn``), and their defaults over the real map layers,
``map_prior_factory`` (``rl_prior.maps.priors.ScenarioPriors`` and the lane-following path) and
``map_input_raster`` (``rl_prior.maps.raster.input_raster``). They must be picklable (module-level functions)
for the cache's worker processes; their names are part of the cache key (``rl_prior.data.cache``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Protocol

import numpy as np

from rl_prior.data.schema import ActorState, PriorMasks
from rl_prior.geometry import world_to_actor
from rl_prior.grid import RasterGrid
from rl_prior.maps.lane_graph import LaneGraph, SignalState
from rl_prior.maps.lane_path import LanePathConfig


class PriorFactory(Protocol):
    """Per scenario and prediction time, returns the per-actor mask producer.

    ``sdv_future [T, 2]`` is the SDV's logged world positions at the waypoint times (NaN where not logged);
    the route is derived from it. The returned callable maps an ``ActorState`` to its ``PriorMasks``.
    """

    def __call__(
        self,
        graph: LaneGraph,
        signal_states: Mapping[int, SignalState],
        sdv: ActorState,
        sdv_future: np.ndarray,
        grid: RasterGrid,
        distance_fields: bool = False,
    ) -> Callable[[ActorState], PriorMasks]: ...


class RasterFn(Protocol):
    """The model's map input for one actor: ``[C, X, Y]`` float32 in its frame."""

    def __call__(
        self, graph: LaneGraph, signal_states: Mapping[int, SignalState], actor: ActorState, grid: RasterGrid
    ) -> np.ndarray: ...


def map_prior_factory(
    graph: LaneGraph,
    signal_states: Mapping[int, SignalState],
    sdv: ActorState,
    sdv_future: np.ndarray,
    grid: RasterGrid,
    distance_fields: bool = False,
) -> Callable[[ActorState], PriorMasks]:
    """The default ``PriorFactory``: ``rl_prior.maps.priors.ScenarioPriors`` (traffic rules, lane association,
    reachable lanes, SDV route, rasterised on ``grid``; the relaxations' distance fields when asked) and the
    lane-following path (``rl_prior.maps.lane_path``, ``speed * horizon + margin`` long)."""
    from rl_prior.maps.lane_path import lane_following_path  # deferred: the maps import the data types
    from rl_prior.maps.priors import MapPriorConfig, ScenarioPriors

    scene = ScenarioPriors(
        graph,
        signal_states,
        sdv_position=sdv.position,
        sdv_heading=sdv.heading,
        sdv_future=sdv_future,
        sdv_length=sdv.length,
        sdv_width=sdv.width,
        sdv_speed=sdv.speed,
        config=MapPriorConfig(grid=grid, distance_fields=distance_fields),
    )

    path_config = LanePathConfig()

    def actor_masks(actor: ActorState) -> PriorMasks:
        p = scene.actor(actor.position, actor.heading, actor.length, actor.width, actor.speed)
        length = actor.speed * scene.config.reachability.horizon_s + path_config.margin_m
        pose = np.array([*actor.position, actor.heading])
        # kept per pose under the pruned edges (a stopped actor keeps its pose over prediction times)
        path = graph.index.remember(
            "lane path",
            (scene.edges_key, pose.tobytes(), actor.speed, actor.yaw_rate, length, p.association.lanes, path_config),
            lambda: lane_following_path(
                graph,
                scene.edges,
                p.association.lanes,
                actor.position,
                actor.heading,
                actor.speed,
                actor.yaw_rate,
                length,
                path_config,
            ),
            size=256,
        )
        path = None if path is None else world_to_actor(path, pose)
        return PriorMasks(p.reachable_mask, p.route_mask, p.centerline_distance, p.reachable_distance, path)

    return actor_masks


def map_input_raster(
    graph: LaneGraph, signal_states: Mapping[int, SignalState], actor: ActorState, grid: RasterGrid
) -> np.ndarray:
    """The default ``RasterFn``: ``rl_prior.maps.raster.input_raster``."""
    from rl_prior.maps.raster import input_raster

    return input_raster(graph, signal_states, actor.position, actor.heading, grid)
