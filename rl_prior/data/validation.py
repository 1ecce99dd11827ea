"""Plausibility checks for tracks read from checksum-less files (parquet, feather).

A byte flipped or zeroed inside such a file often still decodes: only finiteness would catch nothing. These
checks catch what physics rules out, with tolerances far outside what the real AV2 samples show (measured on
the 3 forecasting scenarios and the 2 sensor logs under ``/work/shared/data/av2``):

- a position step inconsistent with the logged velocities: ``|p[t+1] - p[t] - dt (v[t] + v[t+1]) / 2|`` above
  ``MAX_STEP_MISMATCH_M`` (real: at most 1.3 m; a corrupted position is typically hundreds of metres off);
- a heading jump above ``MAX_HEADING_STEP_RAD`` between steps ``dt`` apart (real forecasting tracks: at most
  0.2 rad at 10 Hz; not applied to sensor-log cuboids, whose yaw flips);
- a speed above ``MAX_SPEED_MPS`` (real: at most 16 m/s), a heading outside ``[-pi, pi]`` beyond rounding, a
  position farther than ``MAX_COORDINATE_M`` from the city origin.

Not caught: a logged velocity set to zero (the real AV2 files log zero velocities for some moving tracks too).
The error names the file, the track and the step.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from rl_prior.data.scenario import DataFormatError

MAX_STEP_MISMATCH_M = 5.0
MAX_HEADING_STEP_RAD = 0.5  # per 0.1 s step; scaled with dt
MAX_SPEED_MPS = 60.0
MAX_COORDINATE_M = 1.0e5
QUATERNION_NORM_TOLERANCE = 1e-3  # | |q| - 1 | beyond this is corruption, not float32 rounding (~1e-7)


def _first(bad: np.ndarray) -> tuple[int, int]:
    a, t = np.argwhere(bad)[0]
    return int(a), int(t)


def check_tracks(
    where: str,
    track_ids: Sequence[str],
    positions: np.ndarray,
    headings: np.ndarray,
    valid: np.ndarray,
    dt: float,
    velocities: np.ndarray | None = None,
    heading_steps: bool = True,
) -> None:
    """Raise ``DataFormatError`` naming ``where``, the track and the step at the first implausible value.

    Args:
        where: the file the tracks were read from.
        positions: ``[A, T, 2]``; headings ``[A, T]``; valid ``[A, T]``; velocities ``[A, T, 2]`` when logged
            (None when they are derived from the positions, so the step check would be void).
        heading_steps: check the heading jumps; off for annotated cuboids, whose yaw legitimately flips
            (the real sensor logs have pedestrian cuboids turning 1.2 rad between frames).
    """

    def fail(bad: np.ndarray, what: str, values: np.ndarray) -> None:
        a, t = _first(bad)
        n = int(bad.sum())
        raise DataFormatError(
            f"{where}: track {track_ids[a]!r} step {t}: {what} ({values[a, t]:.4g}); {n} such step(s) in the file"
        )

    far = np.abs(positions).max(-1)
    if (bad := valid & (far > MAX_COORDINATE_M)).any():
        fail(bad, f"position beyond {MAX_COORDINATE_M:g} m of the city origin", far)
    if (bad := valid & (np.abs(headings) > np.pi + 1e-6)).any():
        fail(bad, "heading outside [-pi, pi]", headings)
    both = valid[:, 1:] & valid[:, :-1]
    step = positions[:, 1:] - positions[:, :-1]
    if velocities is not None:
        speed = np.linalg.norm(velocities, axis=-1)
        if (bad := valid & (speed > MAX_SPEED_MPS)).any():
            fail(bad, f"logged speed above {MAX_SPEED_MPS:g} m/s", speed)
        mismatch = np.linalg.norm(step - 0.5 * dt * (velocities[:, 1:] + velocities[:, :-1]), axis=-1)
        if (bad := both & (mismatch > MAX_STEP_MISMATCH_M)).any():
            fail(
                bad,
                f"position step disagrees with the logged velocities by more than {MAX_STEP_MISMATCH_M:g} m",
                mismatch,
            )
    else:
        speed = np.linalg.norm(step, axis=-1) / dt
        if (bad := both & (speed > MAX_SPEED_MPS)).any():
            fail(bad, f"position step implies a speed above {MAX_SPEED_MPS:g} m/s", speed)
    turn = np.abs((headings[:, 1:] - headings[:, :-1] + np.pi) % (2 * np.pi) - np.pi)
    limit = MAX_HEADING_STEP_RAD * dt / 0.1
    if heading_steps and (bad := both & (turn > limit)).any():
        fail(bad, f"heading jumps by more than {limit:.3g} rad in one step", turn)


def check_unit_quaternions(where: str, q: np.ndarray, row_names: Sequence[str]) -> None:
    """Raise ``DataFormatError`` when a quaternion ``[N, 4]`` is not unit length within
    ``QUATERNION_NORM_TOLERANCE`` (a corrupted one would otherwise be silently rescaled into a wrong rotation).
    ``row_names[i]`` names row ``i`` (track and timestamp)."""
    norm = np.linalg.norm(q, axis=-1)
    bad = ~(np.abs(norm - 1.0) <= QUATERNION_NORM_TOLERANCE)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise DataFormatError(
            f"{where}: {row_names[i]}: quaternion norm {norm[i]:.6g} is not 1 within "
            f"{QUATERNION_NORM_TOLERANCE:g}; {int(bad.sum())} such row(s) in the file"
        )
