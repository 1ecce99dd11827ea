"""Plausibility checks for tracks read from checksum-less files (parquet, feather).

A byte flipped or zeroed inside such a file often still decodes (issue 20: 64 zeroed bytes in a real AV2
parquet loaded wrong in 462 of 1,522 copies, by up to 4.55 m and 15.1 m/s). ``check_tracks`` bounds what
physics and a dataset's trackers allow. The AV2 readers pass ``AV2_TOLERANCES``, each stated beside the
largest value the real samples under ``/work/shared/data/av2`` show (3 forecasting scenarios, 2 sensor logs;
``python benchmarks/corruption_sweep.py --calibrate`` prints them per file and actor type); a source not
calibrated here gets ``UNCALIBRATED`` (the bounds before this calibration):

- the logged velocity against the position step, ``|(p[t+1] - p[t]) / dt - (v[t] + v[t+1]) / 2|``, at most
  12 m/s (real: 8.5 m/s, vehicles at a track's first steps, where the AV2
  tracker's positions still ramp; 5.8 m/s after them). Steps whose logged velocity is exactly (0, 0) are left
  out: AV2 logs that for some moving tracks (a track's last step, all steps of a 3-step track);
- the acceleration the positions imply (second difference) and the change of the logged velocity per
  second, per actor type (real maxima below). A position off by ``d`` at one step
  implies ``d / dt^2`` = 100 d m/s^2, so a vehicle's position is caught from about 0.6 m;
- the yaw rate, at most ``MAX_YAW_RATE`` = 5 rad/s for every track (real: 1.96, a slow vehicle's heading noise),
  1.5 rad/s for vehicles moving at ``MOVING_MPS`` = 3 m/s or more (real: 0.53);
- the heading of a vehicle moving at 3 m/s or more against its direction of motion: at most
  0.6 rad (real: 0.29; no real vehicle reverses that fast, so no allowance
  for pi). This catches a constant heading offset, which the yaw rate cannot see;
- a speed above ``MAX_SPEED_MPS`` (real: at most 17 m/s), a heading outside ``[-pi, pi]``, a position farther
  than ``MAX_COORDINATE_M`` from the city origin, a subnormal float (zeroed high bytes: no measurement is
  below 2.2e-308 without being 0), and an empty or unprintable id (``check_ids``).

The yaw and heading checks are off for annotated cuboids (``heading_steps=False``): sensor-log pedestrians
turn 4.2 rad/s between frames. Real maxima of the per-type bounds, m/s^2 (positions; logged velocity):

| type | positions: real | bound | logged velocity change: real | bound |
| --- | ---: | ---: | ---: | ---: |
| vehicle, bus, motorcyclist | 31 (sensor logs: 49) | 60 | 16.7 | 30 |
| cyclist | 11 | 25 | 2.2 | 10 |
| pedestrian | 8.4 (sensor logs: 10.1) | 20 | 31.2 | 50 |
| static | 66.5 (a static object's position noise, 0.66 m) | 100 | 18 | 30 |
| unknown (or no type given) | 3.9 | 100 | 7.8 | 50 |

Below these a damaged parquet still decodes wrong, to values of a shape no tracker logs: a run of rows set to
one dictionary entry or to 0.0. ``check_decoding_artifacts`` refuses those (AV2 forecasting only; the real
files never repeat a non-zero value over more than ``MAX_REPEATED_STEPS``). With both, the sweep of
``benchmarks/corruption_sweep.py`` (BENCHMARKS.md) loads no copy wrong by more than 0.5 m, 0.5 m/s or 0.5 rad.
Not caught: one value changed by less than the real noise (in the sweep's 8-byte variant: a slow actor's
heading at one step, by up to 0.2 rad). Every error names the file, the track and the step.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from rl_prior.data.scenario import VEHICLE_TYPES, ActorType, DataFormatError

MAX_SPEED_MPS = 60.0
MAX_COORDINATE_M = 1.0e5
MAX_YAW_RATE = 5.0  # rad/s, every track (heading_steps): 0.5 rad in 0.1 s
MOVING_MPS = 3.0  # below it a vehicle's heading is not tied to its motion (parking, turning in place)


@dataclass(frozen=True)
class Tolerances:
    """The bounds of ``check_tracks`` that depend on a dataset's trackers, calibrated on its real files.

    Attributes:
        max_velocity_mismatch_mps: logged velocity against the position step.
        acceleration: per actor type, (acceleration the positions imply, change of the logged velocity), m/s^2.
        max_yaw_rate_moving: rad/s, vehicles moving at ``MOVING_MPS`` or more.
        max_heading_vs_motion_rad: vehicles moving at ``MOVING_MPS`` or more.
    """

    max_velocity_mismatch_mps: float
    acceleration: Mapping[ActorType, tuple[float, float]]
    max_yaw_rate_moving: float
    max_heading_vs_motion_rad: float


# Calibrated on the real AV2 samples (module docstring).
AV2_TOLERANCES = Tolerances(
    max_velocity_mismatch_mps=12.0,
    acceleration={
        ActorType.VEHICLE: (60.0, 30.0),
        ActorType.BUS: (60.0, 30.0),
        ActorType.MOTORCYCLIST: (60.0, 30.0),
        ActorType.CYCLIST: (25.0, 10.0),
        ActorType.PEDESTRIAN: (20.0, 50.0),
        ActorType.STATIC: (100.0, 30.0),
        ActorType.UNKNOWN: (100.0, 50.0),
    },
    max_yaw_rate_moving=1.5,
    max_heading_vs_motion_rad=0.6,
)
# For a source not calibrated here (the default): only a position step 5 m off the logged velocities in 0.1 s.
# The real WOMD sample would fail AV2's: its velocities disagree with its positions by 15.8 m/s and imply
# 316 m/s^2 (its tracks are noisier; measured with ``plausibility_measures``).
UNCALIBRATED = Tolerances(
    max_velocity_mismatch_mps=50.0,
    acceleration=dict.fromkeys(ActorType, (np.inf, np.inf)),
    max_yaw_rate_moving=np.inf,
    max_heading_vs_motion_rad=np.inf,
)
TINY = np.finfo(np.float64).tiny  # the smallest normal float64: a non-zero value below it is damaged
QUATERNION_NORM_TOLERANCE = 1e-3  # | |q| - 1 | beyond this is corruption, not float32 rounding (~1e-7)


def check_ids(where: str, what: str, ids: Sequence[str]) -> None:
    """Raise ``DataFormatError`` at an empty or unprintable id (zeroed bytes decode to ``''`` or NULs)."""
    for i, name in enumerate(ids):
        if not name or not name.isprintable():
            raise DataFormatError(f"{where}: {what} {i} has an empty or unprintable id {name!r}")


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def _pad(x: np.ndarray, before: int, after: int) -> np.ndarray:
    """``x [A, T - before - after]`` padded to ``[A, T]`` with NaN (a measure undefined at the ends)."""
    return np.pad(x, ((0, 0), (before, after)), constant_values=np.nan)


def plausibility_measures(
    positions: np.ndarray,
    headings: np.ndarray,
    valid: np.ndarray,
    dt: float,
    velocities: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Each quantity ``check_tracks`` bounds, ``[A, T]``, NaN where undefined (a neighbouring step not valid).

    Args:
        velocities: the logged ones, or None: then the direction of motion is the central difference of the
            positions and the velocity measures are NaN.
    """
    both = valid[:, 1:] & valid[:, :-1]
    three = both[:, 1:] & both[:, :-1]
    step = positions[:, 1:] - positions[:, :-1]
    if velocities is None:
        motion = np.zeros_like(positions)
        motion[:, 1:-1] = (positions[:, 2:] - positions[:, :-2]) / (2 * dt)
        speed = _pad(np.where(three, np.linalg.norm(motion[:, 1:-1], axis=-1), np.nan), 1, 1)
        step_speed = np.where(both, np.linalg.norm(step, axis=-1) / dt, np.nan)
    else:
        motion = velocities
        speed = np.where(valid, np.linalg.norm(velocities, axis=-1), np.nan)
    moving = np.nan_to_num(speed) >= MOVING_MPS
    turn = np.abs(_wrap(headings[:, 1:] - headings[:, :-1])) / dt
    out = {
        "speed (m/s)": speed if velocities is not None else _pad(step_speed, 0, 1),
        "acceleration from positions (m/s^2)": _pad(
            np.where(three, np.linalg.norm(step[:, 1:] - step[:, :-1], axis=-1) / dt**2, np.nan), 1, 1
        ),
        "yaw rate (rad/s)": _pad(np.where(both, turn, np.nan), 0, 1),
        "yaw rate moving (rad/s)": _pad(np.where(both & moving[:, 1:] & moving[:, :-1], turn, np.nan), 0, 1),
        "heading vs motion (rad)": np.where(
            moving, np.abs(_wrap(np.arctan2(motion[..., 1], motion[..., 0]) - headings)), np.nan
        ),
        "velocity vs positions (m/s)": np.full(valid.shape, np.nan),
        "velocity change (m/s^2)": np.full(valid.shape, np.nan),
    }
    if velocities is not None:
        logged = valid & (velocities != 0).any(-1)  # AV2 logs (0, 0) for some moving tracks: left out
        pair = logged[:, 1:] & logged[:, :-1]
        mismatch = np.linalg.norm(step / dt - 0.5 * (velocities[:, 1:] + velocities[:, :-1]), axis=-1)
        change = np.linalg.norm(velocities[:, 1:] - velocities[:, :-1], axis=-1) / dt
        out["velocity vs positions (m/s)"] = _pad(np.where(pair, mismatch, np.nan), 0, 1)
        out["velocity change (m/s^2)"] = _pad(np.where(pair, change, np.nan), 0, 1)
    return out


def check_tracks(
    where: str,
    track_ids: Sequence[str],
    positions: np.ndarray,
    headings: np.ndarray,
    valid: np.ndarray,
    dt: float,
    velocities: np.ndarray | None = None,
    heading_steps: bool = True,
    *,
    actor_types: np.ndarray | None = None,
    tolerances: Tolerances = UNCALIBRATED,
) -> None:
    """Raise ``DataFormatError`` naming ``where``, the track and the step at the first implausible value.

    Args:
        where: the file the tracks were read from.
        track_ids: ``[A]``, each non-empty and printable.
        positions: ``[A, T, 2]``; headings ``[A, T]``; valid ``[A, T]``; velocities ``[A, T, 2]`` when logged
            (None when they are derived from the positions, so comparing them would be void).
        heading_steps: check the yaw rates and the heading against the motion; off for annotated cuboids,
            whose yaw legitimately flips (the real sensor logs have pedestrian cuboids turning 4 rad/s).
        actor_types: ``[A]`` ``ActorType`` codes, for the per-type bounds; None: ``UNKNOWN``'s for every
            track, and no vehicle-only check.
        tolerances: the dataset's (``AV2_TOLERANCES``); the default, ``UNCALIBRATED``, bounds only a position
            step 5 m off the logged velocities in 0.1 s (50 m/s), as before the calibration.
    """

    def fail(bad: np.ndarray, what: str, values: np.ndarray) -> None:
        a, t = (int(i) for i in np.argwhere(bad)[0])
        raise DataFormatError(
            f"{where}: track {track_ids[a]!r} step {t}: {what} ({values[a, t]:.4g}); {int(bad.sum())} such "
            "step(s) in the file"
        )

    check_ids(where, "track", track_ids)
    planar = {"position": positions, "velocity": velocities}
    for name, x in {"heading": headings[..., None], **planar}.items():
        if x is not None and (bad := valid & ((x != 0) & (np.abs(x) < TINY)).any(-1)).any():
            fail(bad, f"subnormal {name} (zeroed high bytes of a float64, not a measurement)", np.abs(x).max(-1))
    far = np.abs(positions).max(-1)
    if (bad := valid & (far > MAX_COORDINATE_M)).any():
        fail(bad, f"position beyond {MAX_COORDINATE_M:g} m of the city origin", far)
    if (bad := valid & (np.abs(headings) > np.pi + 1e-6)).any():
        fail(bad, "heading outside [-pi, pi]", headings)

    types = [ActorType.UNKNOWN] * len(valid) if actor_types is None else [ActorType(int(t)) for t in actor_types]
    per_type = np.array([tolerances.acceleration[t] for t in types]).reshape(-1, 2)
    vehicle = np.array([t in VEHICLE_TYPES for t in types], dtype=bool)[:, None]
    bounds: list[tuple[str, np.ndarray | float, str]] = [
        ("speed (m/s)", MAX_SPEED_MPS, "speed above {:g} m/s"),
        (
            "velocity vs positions (m/s)",
            tolerances.max_velocity_mismatch_mps,
            "position step disagrees with the logged velocities by more than {:g} m/s",
        ),
        ("acceleration from positions (m/s^2)", per_type[:, :1], "positions imply an acceleration above {:g} m/s^2"),
        ("velocity change (m/s^2)", per_type[:, 1:], "logged velocity changes faster than {:g} m/s^2"),
    ]
    if heading_steps:
        bounds += [
            ("yaw rate (rad/s)", MAX_YAW_RATE, "heading turns faster than {:g} rad/s"),
            (
                "yaw rate moving (rad/s)",
                np.where(vehicle, tolerances.max_yaw_rate_moving, np.inf),
                "a moving vehicle turns faster than {:g} rad/s",
            ),
            (
                "heading vs motion (rad)",
                np.where(vehicle, tolerances.max_heading_vs_motion_rad, np.inf),
                "heading of a moving vehicle off its direction of motion by more than {:g} rad",
            ),
        ]
    measures = plausibility_measures(positions, headings, valid, dt, velocities)
    for name, bound, what in bounds:
        limit = np.broadcast_to(bound, valid.shape)
        if (bad := measures[name] > limit).any():
            a, t = (int(i) for i in np.argwhere(bad)[0])
            fail(bad, what.format(float(limit[a, t])), measures[name])


# Longest runs of one exactly repeated non-zero value over consecutive steps of a track that are accepted (the
# real AV2 forecasting files: positions never repeat, velocity components at most 2 steps, headings at most 6).
MAX_REPEATED_STEPS = {"position": 3, "velocity": 4, "heading": 10}


def _longest_repeat(x: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """``[A, T]``: at each step, how many consecutive steps up to it hold exactly its value (where ``ok``)."""
    same = ok[:, 1:] & ok[:, :-1] & (x[:, 1:] == x[:, :-1])
    run = np.zeros(x.shape, dtype=np.int64)
    run[ok] = 1
    for t in range(1, x.shape[1]):  # T is ~100: a loop over steps, vectorised over tracks
        run[:, t] = np.where(same[:, t - 1], run[:, t - 1] + 1, run[:, t])
    return run


def check_decoding_artifacts(
    where: str,
    track_ids: Sequence[str],
    positions: np.ndarray,
    headings: np.ndarray,
    velocities: np.ndarray,
    valid: np.ndarray,
) -> None:
    """Raise ``DataFormatError`` at what a damaged dictionary or compressed page decodes to and no tracker logs.

    A parquet column is dictionary-encoded or compressed in runs of rows: a few damaged bytes replace a run of
    values by one dictionary entry (the same float over ~50 rows) or by 0.0. Logged tracks never repeat a
    non-zero value that long (``MAX_REPEATED_STEPS``), and a logged velocity with exactly one component exactly
    0.0 does not occur in them either (a real ``(0, 0)`` is both). Errors below the physical tolerances of
    ``check_tracks`` (a velocity component of 2 m/s set to 0, a parked car's heading replaced) are caught here.
    For logged AV2 forecasting tracks (float64): a simulator or a float32 source may repeat values legitimately.
    """
    columns = {
        "position": [positions[..., 0], positions[..., 1]],
        "velocity": [velocities[..., 0], velocities[..., 1]],
        "heading": [headings],
    }
    for kind, arrays in columns.items():
        for x in arrays:
            run = _longest_repeat(x, valid & (x != 0))
            bad = run > MAX_REPEATED_STEPS[kind]
            if bad.any():
                a, t = (int(i) for i in np.argwhere(bad)[0])
                raise DataFormatError(
                    f"{where}: track {track_ids[a]!r} step {t}: {kind} value {x[a, t]:.6g} repeated exactly over "
                    f"{run[a, t]} consecutive steps (a decoded run, not a logged track; at most "
                    f"{MAX_REPEATED_STEPS[kind]} accepted)"
                )
    axis = valid & ((velocities[..., 0] == 0) != (velocities[..., 1] == 0))
    if axis.any():
        a, t = (int(i) for i in np.argwhere(axis)[0])
        raise DataFormatError(
            f"{where}: track {track_ids[a]!r} step {t}: logged velocity {velocities[a, t].tolist()} has exactly one "
            f"component exactly 0 (zeroed bytes, not a logged track); {int(axis.sum())} such step(s) in the file"
        )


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
