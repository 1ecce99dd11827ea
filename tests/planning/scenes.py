"""Hand-made scenarios with known answers for the planner tests: constant-velocity tracks on hand maps."""

from __future__ import annotations

import numpy as np

from rl_prior.data.scenario import ActorType, Scenario
from rl_prior.maps.lane_graph import LaneGraph

DT = 0.1
STEPS = 80  # 8 s: a prediction at step 20 sees 5 s of logged future


def constant_velocity_scenario(
    graph: LaneGraph,
    tracks: list[tuple[tuple[float, float], float, float]],
    route: tuple[int, ...] | None = None,
    signal_states: dict[int, np.ndarray] | None = None,
    types: list[ActorType] | None = None,
) -> Scenario:
    """Track 0 is the SDV; each track is ``((x, y) at step 0, heading, speed)``, driven straight."""
    a = len(tracks)
    t = np.arange(STEPS) * DT
    pos = np.zeros((a, STEPS, 2))
    vel = np.zeros((a, STEPS, 2))
    head = np.zeros((a, STEPS))
    for i, ((x, y), h, v) in enumerate(tracks):
        u = np.array([np.cos(h), np.sin(h)])
        pos[i] = np.array([x, y]) + v * t[:, None] * u
        vel[i] = v * u
        head[i] = h
    kinds = types or [ActorType.VEHICLE] * a
    return Scenario(
        scenario_id="hand",
        source="hand",
        city="hand",
        dt=DT,
        track_ids=[str(i) for i in range(a)],
        actor_types=np.array([int(k) for k in kinds], dtype=np.int8),
        positions=pos,
        headings=head,
        velocities=vel,
        box_sizes=np.tile([4.5, 2.0], (a, 1)),
        valid=np.ones((a, STEPS), dtype=bool),
        sdv_index=0,
        lane_graph=graph,
        signal_states=signal_states or {},
        sdv_route=route,
    )
