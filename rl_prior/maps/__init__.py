"""Map priors: the lane graph, traffic rules, reachable lanes, SDV route and actor-frame rasters.

Entry points for the data pipeline: ``ScenarioPriors`` / ``actor_prior_masks`` (prior masks) and
``input_raster`` (the model's map channels, order in ``INPUT_CHANNELS``).
"""

from rl_prior.maps.association import AssociationConfig, AssociationStatus, LaneAssociation, associate_lanes
from rl_prior.maps.lane_graph import (
    LaneGraph,
    LaneSegment,
    LaneType,
    MarkType,
    SignalState,
    TrafficSignal,
)
from rl_prior.maps.priors import ActorPriors, MapPriorConfig, ScenarioPriors, actor_prior_masks
from rl_prior.maps.raster import INPUT_CHANNELS, input_raster
from rl_prior.maps.reachability import ReachabilityConfig, SdvRoute, reachable_lanes, sdv_route, travel_bound
from rl_prior.maps.rules import TrafficRulesConfig, apply_traffic_rules, crossable

__all__ = [
    "INPUT_CHANNELS",
    "ActorPriors",
    "AssociationConfig",
    "AssociationStatus",
    "LaneAssociation",
    "LaneGraph",
    "LaneSegment",
    "LaneType",
    "MapPriorConfig",
    "MarkType",
    "ReachabilityConfig",
    "ScenarioPriors",
    "SdvRoute",
    "SignalState",
    "TrafficRulesConfig",
    "TrafficSignal",
    "actor_prior_masks",
    "apply_traffic_rules",
    "associate_lanes",
    "crossable",
    "input_raster",
    "reachable_lanes",
    "sdv_route",
    "travel_bound",
]
