"""The lane-following path of an actor: the centerline ahead of it along its associated lane and the most
likely successors, for the map-aware constant-velocity baseline (``rl_prior.baselines``).

Candidates: from every associated lane whose centerline passes within ``max_offset_m`` of the actor with a
direction within ``max_heading_diff_deg`` of its heading (stricter than the association, which also admits
lanes an actor is only touching), starting at the actor's projection onto its centerline, every chain
of successor edges of the rule-pruned lane graph (``rl_prior.maps.rules``: a red light ends the chain) until
the chain is ``length_m`` long; a chain that ends earlier (the map ends, a red light) is continued straight
along its last direction. The *most likely* chain is the one closest to the actor's constant-turn-rate
extrapolation (current speed and yaw rate) over the first ``match_s`` seconds (the horizon), compared at equal
arc length: an actor already turning picks the turning connector, one driving straight the straightest
successor. No admissible lane: None (the baseline then falls back to constant velocity). The
chosen chain is resampled to ``num_points`` points evenly spaced by arc length over ``[0, length_m]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rl_prior.geometry import wrap_angle
from rl_prior.maps.lane_graph import LaneGraph
from rl_prior.maps.rules import EdgeKind, Edges


@dataclass(frozen=True)
class LanePathConfig:
    num_points: int = 32  # points of the stored path, evenly spaced by arc length
    margin_m: float = 10.0  # path length = speed * horizon + margin (room for a faster actor)
    match_s: float = 5.0  # seconds of the turn-rate extrapolation that pick the most likely successors
    max_offset_m: float = 2.5  # a start lane's centerline is at most this far from the actor
    max_heading_diff_deg: float = 30.0  # and its direction there within this of the actor's heading
    max_candidates: int = 64  # successor chains compared at most (a bound on the search at dense junctions)


def _along(polyline: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points at arc lengths ``s`` along ``polyline [N, 2]``, continued straight past its end."""
    d = np.diff(polyline, axis=0)
    seg = np.sqrt((d * d).sum(-1))
    moved = seg > 1e-9
    polyline, arc = polyline[np.concatenate([[True], moved])], np.concatenate([[0.0], np.cumsum(seg[moved])])
    if len(polyline) < 2:
        return np.repeat(polyline[:1], len(s), axis=0)
    pts = np.empty((len(s), 2))
    pts[:, 0], pts[:, 1] = np.interp(s, arc, polyline[:, 0]), np.interp(s, arc, polyline[:, 1])
    past = s > arc[-1]
    if past.any():
        last = polyline[-1] - polyline[-2]
        pts[past] = polyline[-1] + (s[past] - arc[-1])[:, None] * (last / np.linalg.norm(last))
    return pts


def _tail(centerline: np.ndarray, arc: np.ndarray, s0: float) -> np.ndarray:
    """The centerline from arc position ``s0`` on; at its very end, one metre along its last direction (so
    the path keeps the lane's direction)."""
    start = _along(centerline, np.array([s0, s0 + 1.0]))
    rest = centerline[arc > s0 + 1e-6]
    return np.concatenate([start[:1], rest]) if len(rest) else start


def turn_rate_extrapolation(
    position: np.ndarray, heading: float, speed: float, yaw_rate: float, t: np.ndarray
) -> np.ndarray:
    """Constant speed and yaw rate (a circle, a line when the yaw rate is ~0): positions ``[len(t), 2]``."""
    if abs(yaw_rate) < 1e-4:
        return position + speed * t[:, None] * np.array([np.cos(heading), np.sin(heading)])
    r = speed / yaw_rate
    h = heading + yaw_rate * t
    return position + r * np.stack([np.sin(h) - np.sin(heading), np.cos(heading) - np.cos(h)], -1)


def lane_following_path(
    graph: LaneGraph,
    edges: Edges,
    lanes: tuple[int, ...],
    position: np.ndarray,
    heading: float,
    speed: float,
    yaw_rate: float,
    length_m: float,
    config: LanePathConfig = LanePathConfig(),
) -> np.ndarray | None:
    """The most likely lane-following path ``[num_points, 2]`` (world frame) from the associated ``lanes``
    (module docstring), or None when the actor has no admissible associated lane."""
    if not lanes:
        return None
    if not (np.isfinite(speed) and np.isfinite(yaw_rate) and length_m > 0):
        raise ValueError(f"lane_following_path: speed {speed}, yaw rate {yaw_rate}, length {length_m} m")
    index = graph.index
    position = np.asarray(position, dtype=np.float64)
    candidates: list[np.ndarray] = []
    max_diff = np.deg2rad(config.max_heading_diff_deg)
    for lane in lanes:
        i = index.position[lane]
        s0, offset, lane_heading = index.project(lane, position)
        if offset > config.max_offset_m or abs(float(wrap_angle(lane_heading - heading))) > max_diff:
            continue
        stack = [(lane, _tail(index.centerlines[i], index.arc[i], s0), index.length[i] - s0)]
        while stack and len(candidates) < config.max_candidates:
            current, path, covered = stack.pop()
            successors = [e.target for e in edges.get(current, ()) if e.kind is EdgeKind.SUCCESSOR]
            if covered >= length_m or not successors:
                candidates.append(path)
                continue
            for nxt in successors:
                line = index.centerlines[index.position[nxt]]
                stack.append((nxt, np.concatenate([path, line[1:]]), covered + index.length[index.position[nxt]]))
    if not candidates:
        return None
    t = np.arange(1, int(round(config.match_s / 0.5)) + 1) * 0.5
    expected = turn_rate_extrapolation(position, heading, speed, yaw_rate, t)
    errors = [float(np.linalg.norm(_along(c, speed * t) - expected, axis=-1).mean()) for c in candidates]
    best = candidates[int(np.argmin(errors))]
    return _along(best, np.linspace(0.0, length_m, config.num_points))
