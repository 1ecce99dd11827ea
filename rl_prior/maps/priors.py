"""The entry points the data pipeline calls: per scenario, the pruned lane graph and the SDV route; per actor,
its reachable-lanes mask and the SDV-route mask on a ``RasterGrid`` (plus, optionally, the relaxed priors'
distance fields). All inputs are plain arrays in the world (city) frame.

Example::

    scene = ScenarioPriors(graph, signal_states, sdv_position=p, sdv_heading=h, sdv_future=f, sdv_speed=v)
    priors = scene.actor(position, heading, length=4.6, width=2.0, speed=8.0)
    priors.reachable_mask, priors.route_mask  # [X, Y] bool, actor frame

``actor_prior_masks`` does both steps for a single actor; for many actors of one scenario build
``ScenarioPriors`` once (the rules and the route do not depend on the actor).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from rl_prior.grid import RasterGrid
from rl_prior.maps.association import AssociationConfig, LaneAssociation, associate_lanes
from rl_prior.maps.lane_graph import LaneGraph, SignalState
from rl_prior.maps.raster import centerline_distance_field, lane_mask, reachable_distance_field
from rl_prior.maps.reachability import ReachabilityConfig, SdvRoute, reachable_lanes, sdv_route
from rl_prior.maps.rules import TrafficRulesConfig, apply_traffic_rules, lane_graph_edges


@dataclass(frozen=True)
class MapPriorConfig:
    """Everything that shapes the map priors; each part documents its fields."""

    grid: RasterGrid = field(default_factory=RasterGrid)
    rules: TrafficRulesConfig = field(default_factory=TrafficRulesConfig)
    association: AssociationConfig = field(default_factory=AssociationConfig)
    reachability: ReachabilityConfig = field(default_factory=ReachabilityConfig)
    distance_fields: bool = False  # also compute the relaxations' distance fields


@dataclass(frozen=True)
class ActorPriors:
    """One actor's priors in its frame. Masks ``[X, Y]`` bool; fields ``[X, Y]`` float32 metres or None."""

    reachable_mask: np.ndarray
    route_mask: np.ndarray
    reachable_lanes: frozenset[int]
    association: LaneAssociation
    route_status: str
    centerline_distance: np.ndarray | None = None
    reachable_distance: np.ndarray | None = None


class ScenarioPriors:
    """The per-scenario part: the lane graph pruned by the traffic rules at the prediction time, and the SDV
    route. ``sdv_future [T, 2]``: the SDV's logged positions over the horizon (NaN = not logged); pass
    ``None`` when there is no SDV (the route is then empty, status ``no_sdv``)."""

    def __init__(
        self,
        graph: LaneGraph,
        signal_states: Mapping[int, SignalState] | None,
        *,
        sdv_position: np.ndarray | None = None,
        sdv_heading: float = 0.0,
        sdv_future: np.ndarray | None = None,
        sdv_length: float = 4.5,
        sdv_width: float = 2.0,
        sdv_speed: float = 0.0,
        config: MapPriorConfig = MapPriorConfig(),
    ) -> None:
        if not graph.segments:
            raise ValueError("ScenarioPriors: the lane graph has no lane segments")
        self.graph, self.config = graph, config
        self.edges = apply_traffic_rules(graph, signal_states, config.rules)
        # what ``edges`` depends on besides the graph: answers derived from them are kept under it
        self.edges_key = (config.rules, tuple(sorted((signal_states or {}).items())))
        if sdv_position is None or sdv_future is None:
            self.route = SdvRoute(frozenset(), "no_sdv")
        else:
            self.route = sdv_route(
                graph,
                self.edges,
                sdv_position,
                sdv_heading,
                sdv_future,
                sdv_length,
                sdv_width,
                sdv_speed,
                unruled_edges=lane_graph_edges(graph),
                config=config.reachability,
                association=config.association,
            )

    def actor(
        self,
        position: np.ndarray,
        heading: float,
        length: float = 4.5,
        width: float = 2.0,
        speed: float = 0.0,
    ) -> ActorPriors:
        """Reachable-lanes and SDV-route masks of one actor (world-frame box ``position``, ``heading``)."""
        cfg = self.config
        assoc = associate_lanes(self.graph, position, heading, length, width, cfg.association)
        pose = np.array([position[0], position[1], heading], dtype=np.float64)
        lanes = self.graph.index.remember(
            "reachable lanes",
            (self.edges_key, assoc.lanes, pose[:2].tobytes(), float(speed), cfg.reachability),
            lambda: frozenset(reachable_lanes(self.graph, self.edges, assoc, position, speed, cfg.reachability)),
            size=256,
        )
        reach = lane_mask(self.graph, lanes, pose, cfg.grid)
        route = lane_mask(self.graph, self.route.lanes, pose, cfg.grid)
        fields = {}
        if cfg.distance_fields:
            fields = {
                "centerline_distance": centerline_distance_field(self.graph, lanes, pose, cfg.grid),
                "reachable_distance": reachable_distance_field(reach, cfg.grid),
            }
        return ActorPriors(reach, route, lanes, assoc, self.route.status, **fields)


def actor_prior_masks(
    graph: LaneGraph,
    signal_states: Mapping[int, SignalState] | None,
    position: np.ndarray,
    heading: float,
    length: float = 4.5,
    width: float = 2.0,
    speed: float = 0.0,
    *,
    sdv_position: np.ndarray | None = None,
    sdv_heading: float = 0.0,
    sdv_future: np.ndarray | None = None,
    sdv_length: float = 4.5,
    sdv_width: float = 2.0,
    sdv_speed: float = 0.0,
    config: MapPriorConfig = MapPriorConfig(),
) -> ActorPriors:
    """One actor's reachable-lanes mask and the SDV-route mask on ``config.grid`` (see the module doc)."""
    scene = ScenarioPriors(
        graph,
        signal_states,
        sdv_position=sdv_position,
        sdv_heading=sdv_heading,
        sdv_future=sdv_future,
        sdv_length=sdv_length,
        sdv_width=sdv_width,
        sdv_speed=sdv_speed,
        config=config,
    )
    return scene.actor(position, heading, length, width, speed)
