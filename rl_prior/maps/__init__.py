"""Map priors: the lane graph, traffic rules, reachable lanes, SDV route and actor-frame rasters."""

from rl_prior.maps.lane_graph import (
    LaneGraph,
    LaneSegment,
    LaneType,
    MarkType,
    SignalState,
    TrafficSignal,
)

__all__ = ["LaneGraph", "LaneSegment", "LaneType", "MarkType", "SignalState", "TrafficSignal"]
