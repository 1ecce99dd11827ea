"""The planner's reference line: the SDV route's centerlines chained into one polyline, and Frenet coordinates
(arc length ``s`` along it, signed lateral offset ``d``, left positive) on it.

The chain starts at the route lane the SDV drives alongside from which most route lanes follow by successor
links (so a route that changes lane before a turn starts on the lane it changes into), then follows
successors, preferring route lanes. It is extended straight at both ends (``REFERENCE_BEHIND_M`` behind,
``REFERENCE_AHEAD_M`` beyond the last lane) so every proposal and every logged position projects inside it,
and resampled every ``REFERENCE_STEP_M``.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import torch
from torch import Tensor

from rl_prior.maps.lane_graph import LaneGraph, LaneType

REFERENCE_STEP_M = 0.5
REFERENCE_BEHIND_M = 30.0
REFERENCE_AHEAD_M = 150.0
ALONGSIDE_M = 5.0  # a lane whose centerline is this close to the SDV (and heads its way) is one it drives along
MAX_CHAIN_LANES = 12


def _chain(graph: LaneGraph, start: int, route: set[int]) -> list[int]:
    lanes = [start]
    while len(lanes) < MAX_CHAIN_LANES:
        succ = [s for s in graph.segments[lanes[-1]].successors if s in graph.segments and s not in lanes]
        if not succ:
            break
        on_route = [s for s in succ if s in route]
        lanes.append((on_route or succ)[0])
    return lanes


def route_lanes_chain(graph: LaneGraph, route: Iterable[int], position: np.ndarray, heading: float) -> list[int]:
    """The chain of lane ids the reference line follows (module docstring); ``[]`` when the SDV is alongside
    no vehicle lane at all. Without route lanes it starts on the nearest lane heading the SDV's way."""
    route = [lane for lane in route if lane in graph.segments]
    candidates = route or [s.id for s in graph.segments.values() if s.lane_type is not LaneType.BIKE]
    best: tuple[int, float] | None = None
    best_lane = None
    for lane in candidates:
        arc, dist, lane_heading = graph.index.project(lane, np.asarray(position, dtype=np.float64))
        aligned = np.cos(lane_heading - heading) > 0.5
        if dist > ALONGSIDE_M or not aligned or arc >= graph.segments[lane].length - 1e-6:
            continue
        chain = _chain(graph, lane, set(route))
        score = (sum(lane in route for lane in chain), -dist)
        if best is None or score > best:
            best, best_lane = score, lane
    return [] if best_lane is None else _chain(graph, best_lane, set(route))


def reference_line(graph: LaneGraph, route: Iterable[int], position: np.ndarray, heading: float) -> np.ndarray:
    """The reference polyline ``[N, 2]`` (world frame, every ``REFERENCE_STEP_M``): the chained centerlines,
    or a straight line along the SDV's heading when it is alongside no lane."""
    lanes = route_lanes_chain(graph, route, position, heading)
    if lanes:
        pts = [graph.segments[lanes[0]].centerline]
        for lane in lanes[1:]:
            line = graph.segments[lane].centerline
            pts.append(line[1:] if np.allclose(line[0], pts[-1][-1]) else line)
        line = np.concatenate(pts)
    else:
        u = np.array([np.cos(heading), np.sin(heading)])
        line = np.stack([position, position + u])
    line = line[np.concatenate([[True], np.linalg.norm(np.diff(line, axis=0), axis=-1) > 1e-6])]
    start_dir = line[1] - line[0]
    end_dir = line[-1] - line[-2]
    start_dir /= np.linalg.norm(start_dir)
    end_dir /= np.linalg.norm(end_dir)
    line = np.concatenate([[line[0] - REFERENCE_BEHIND_M * start_dir], line, [line[-1] + REFERENCE_AHEAD_M * end_dir]])
    return resample(line, REFERENCE_STEP_M)


def resample(line: np.ndarray, step: float) -> np.ndarray:
    """``line [N, 2]`` resampled every ``step`` metres of arc length (the last point kept)."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=-1))])
    s = np.arange(0.0, arc[-1], step)
    return np.stack([np.interp(s, arc, line[:, 0]), np.interp(s, arc, line[:, 1])], -1)


def project(line: Tensor, points: Tensor) -> tuple[Tensor, Tensor]:
    """Frenet coordinates of ``points [..., 2]`` on the polyline ``line [N, 2]`` (evenly spaced): arc length
    ``s`` of the closest point and the signed lateral offset ``d`` (left positive), each ``[...]``."""
    a, b = line[:-1], line[1:]  # [N-1, 2]
    ab = b - a
    seg_len2 = (ab * ab).sum(-1).clamp_min(1e-12)
    rel = points[..., None, :] - a  # [..., N-1, 2]
    u = ((rel * ab).sum(-1) / seg_len2).clamp(0.0, 1.0)
    closest = a + u[..., None] * ab
    dist2 = ((points[..., None, :] - closest) ** 2).sum(-1)
    k = dist2.argmin(-1, keepdim=True)
    seg_len = seg_len2.sqrt()
    arc0 = torch.cat([seg_len.new_zeros(1), seg_len.cumsum(0)[:-1]])
    s = arc0[k[..., 0]] + u.gather(-1, k)[..., 0] * seg_len[k[..., 0]]
    kk = k[..., 0]
    rel_k = points - a[kk]
    cross = ab[kk][..., 0] * rel_k[..., 1] - ab[kk][..., 1] * rel_k[..., 0]
    d = torch.sign(cross) * dist2.gather(-1, k)[..., 0].sqrt()
    return s, d


def tangent_heading(line: Tensor, s: Tensor) -> Tensor:
    """The heading of ``line [N, 2]`` (spaced ``REFERENCE_STEP_M``) at arc length ``s [...]``: its segment's."""
    i = (s / REFERENCE_STEP_M).floor().long().clamp(0, line.shape[0] - 2)
    tangent = line[i + 1] - line[i]
    return torch.atan2(tangent[..., 1], tangent[..., 0])


def frenet_to_xy(line: Tensor, s: Tensor, d: Tensor) -> Tensor:
    """Points ``[..., 2]`` at arc length ``s`` and lateral offset ``d`` (each ``[...]``) on ``line [N, 2]``
    spaced ``REFERENCE_STEP_M`` apart; beyond either end the end segment is extended straight."""
    n = line.shape[0]
    pos = s / REFERENCE_STEP_M
    i = pos.floor().long().clamp(0, n - 2)
    frac = (pos - i.to(pos.dtype))[..., None]
    a, b = line[i], line[i + 1]
    tangent = b - a
    tangent = tangent / torch.linalg.vector_norm(tangent, dim=-1, keepdim=True).clamp_min(1e-9)
    normal = torch.stack([-tangent[..., 1], tangent[..., 0]], -1)
    return a + frac * (b - a) + d[..., None] * normal
