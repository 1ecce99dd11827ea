"""A recorded vehicle without a state at some step (libsumo's INVALID_DOUBLE_VALUE, -2^30, for a vehicle that
SUMO teleports out of a jam) ends its track there: no step of a recording holds a position 1e9 m away."""

from __future__ import annotations

import numpy as np

from rl_prior.data.sumo.simulation import _tracks

INVALID = -(2.0**30)


def columns_of(rows: list[tuple[int, tuple[float, float], float]]) -> dict[str, list]:
    """Vehicle-steps ``(track, position, speed)`` in step order, heading east, on no lane."""
    return {
        "track": [r[0] for r in rows],
        "position": [r[1] for r in rows],
        "angle": [90.0] * len(rows),
        "speed": [r[2] for r in rows],
        "lane": [""] * len(rows),
        "lane_position": [0.0] * len(rows),
    }


def test_a_track_ends_at_its_first_step_without_a_state() -> None:
    meta = [("a", "car", 5, 4.0), ("b", "car", 5, 4.0), ("c", "car", 5, 4.0)]
    rows = [
        (0, (10.0, 0.0), 5.0),  # a: 3 steps, a teleport at the third
        (1, (INVALID, INVALID), INVALID),  # b: off the road first, then 2 steps
        (2, (0.0, 0.0), 1.0),  # c: whole
        (0, (10.5, 0.0), 5.0),
        (1, (50.0, 0.0), 2.0),
        (2, (0.1, 0.0), 1.0),
        (0, (INVALID, INVALID), INVALID),
        (1, (50.2, 0.0), 2.0),
        (2, (0.2, 0.0), 1.0),
    ]
    a, b, c = _tracks(meta, columns_of(rows), {})
    assert (a.vehicle_id, a.start, len(a.speed)) == ("a", 5, 2)
    np.testing.assert_allclose(a.xy[:, 0], [8.0, 8.5])  # front bumper -> box centre, half the 4 m length back
    assert (b.vehicle_id, b.start, len(b.speed)) == ("b", 6, 2)  # its first step left out: the start moves
    np.testing.assert_allclose(b.speed, [2.0, 2.0])
    assert (c.vehicle_id, c.start, len(c.speed)) == ("c", 5, 3)


def test_a_track_without_any_state_is_left_out() -> None:
    meta = [("a", "car", 0, 4.0), ("b", "car", 0, 4.0)]
    rows = [(0, (INVALID, INVALID), INVALID), (1, (1.0, 2.0), 3.0)]
    (b,) = _tracks(meta, columns_of(rows), {})
    assert b.vehicle_id == "b"
