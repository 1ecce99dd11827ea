"""Closed-loop metrics of an ``Episode`` (``rl_prior.planning.closed_loop``), on the simulated states.

Per episode, with the SDV's driven path every 0.1 s from the start:

- collision / at-fault collision: the open-loop definitions (``metrics.collision_events``: the project's box
  checker, classified by ``CollisionKind``) applied to the simulated boxes of every actor over the whole
  episode, in the SDV's frame at the start; ``at_fault_vehicle_collision``: at fault with a vehicle (not a
  pedestrian). Apart because SUMO's right-turn junction lanes graze the corners where its pedestrians wait:
  the expert's every at-fault collision on the first 55 unseen default scenarios (4) was a pedestrian
  standing on the corner, 1.1-1.2 m beside the SDV's centre (its half width 0.9 m + the walker's 0.3 m),
  which SUMO does not count; ``sumo_collision``: SUMO's own detection reported the SDV in a
  collision at some step (a cross-check; SUMO checks vehicles on one lane, not on junctions).
- red light: the SDV *ran a red light* as the recording's events define it
  (``rl_prior.data.sumo.scenarios.track_events``: it moved onto a junction path whose signal was red then),
  counted where it crossed the stop line (from a road's lane onto the junction).
- progress: metres along the route's reference line from the start to the last state; ``progress_ratio``
  that over the expert's progress from the same start (1 where the expert moved less than
  ``MIN_EXPERT_PROGRESS_M``), clipped to [0, 1] in the score.
- time to collision below 1 s (``ttc_below_1s``): at some step, the SDV and an actor not behind it (its
  centre not behind the SDV's rear edge), not overlapping then, overlap within ``TTC_S`` when both hold their
  speed and heading (nuPlan's constant-velocity projection, every 0.1 s).
- comfort: mean ``|a_lat|`` and mean jerk of the driven path sampled every 0.5 s
  (``rl_prior.planning.kinematics``, as the open-loop columns); ``comfortable`` when their maxima stay
  within nuPlan's bounds (``MAX_LATERAL_ACCELERATION``, ``MAX_JERK``).
- score (nuPlan's closed-loop score, in this metric set): ``at-fault collision ? 0 : 1`` x ``red light ? 0 :
  1`` x ``(5 progress_ratio + 5 (no TTC < 1 s) + 2 comfortable) / 12``. nuPlan's drivable-area, direction and
  speed-limit terms are not computed.

``duration_s``: how long the SDV was in the simulation (short of the episode where its route ended).
With a collision, the earliest is named: ``collision_with`` (the other's id), ``collision_t_s``,
``collision_kind`` (``CollisionKind``: ``FRONT`` / ``SIDE`` are at fault, ``REAR`` / ``ALREADY`` not). In
non-reactive mode a replayed vehicle does not react to the SDV, so ``REAR`` there is mostly the log's
follower driving into an SDV slower than the logged one (``tests/planning/test_closed_loop.py``); an at-fault
kind is the SDV's doing in either mode (the one such event of the first round's 20 non-reactive privileged
episodes was the planner's check between waypoints, since fixed: ``closed_loop`` module docstring).

``summarize`` gives each metric's mean and standard error over episodes; ``over_seeds`` over the per-seed
means of several runs.

The closed-loop frontier (``at_equal_progress``): a row driven on the same episodes under several planner
progress weights (``CostWeights.progress``) is a curve of (mean progress, mean metric) points, one per
weight, in weight order; its metric *at equal progress* ``x`` is read on the first segment between two
consecutive weights whose mean progresses hold ``x``, at ``lam = (x - x_a) / (x_b - x_a)``, as
``(1 - lam) m_a + lam m_b`` per episode (the two weights drove the same episodes), so its mean is the
interpolated mean and its standard error the one over episodes of those combinations. The open-loop
frontier (``rl_prior.planning.frontier``) reads its points the same way; here every weight is a drive of its
own (a plan changes what follows), not a re-choice of the same proposals.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from rl_prior.data.scenario import ActorType, Scenario
from rl_prior.data.sumo.scenarios import NetworkFacts, track_events
from rl_prior.data.sumo.simulation import Track
from rl_prior.geometry import world_to_actor, wrap_angle
from rl_prior.planning.closed_loop import Episode, live_scenario
from rl_prior.planning.collision import boxes_overlap
from rl_prior.planning.kinematics import jerk, lateral_acceleration
from rl_prior.planning.metrics import AT_FAULT, CollisionKind, collision_events
from rl_prior.planning.reference import project
from rl_prior.planning.scene import PlanningScene, scene_from_scenario

TTC_S = 1.0
TTC_RADIUS_M = 40.0  # actors farther than this cannot close within TTC_S at urban speeds
MIN_EXPERT_PROGRESS_M = 5.0
EQUAL_PROGRESS_METRICS = ("at_fault_collision", "at_fault_vehicle_collision", "collision", "score")
"""The metrics ``at_equal_progress`` reads off a row's frontier (``"<name>_equal_progress"``), with the
progress weight there (``"progress_weight_equal_progress"``)."""
EQUAL_PROGRESS_KEYS = (*(f"{m}_equal_progress" for m in EQUAL_PROGRESS_METRICS), "progress_weight_equal_progress")
MAX_LATERAL_ACCELERATION = 4.89  # m/s^2, nuPlan's comfort bound
MAX_JERK = 8.37  # m/s^3, nuPlan's comfort bound (its jerk magnitude)
COMFORT_DT = 0.5
CLOSED_LOOP_METRICS = (
    "collision",
    "at_fault_collision",
    "at_fault_vehicle_collision",
    "sumo_collision",
    "red_light",
    "progress",
    "progress_ratio",
    "ttc_below_1s",
    "lateral_acceleration",
    "jerk",
    "comfortable",
    "score",
    "duration_s",
)


def episode_metrics(episode: Episode, expert_progress: float | None = None) -> dict[str, float]:
    """The metrics of ``episode`` (module docstring); ``progress_ratio`` needs the expert's ``progress`` from
    the same start (else it is left out, and the score takes the ratio as 1)."""
    snaps = [s for s in episode.snapshots if episode.sdv in s.ids]  # to the end of its route
    sc = live_scenario(snaps, episode.sdv, episode.route, episode.net, math.inf, horizon_s=0.0)
    scene = scene_from_scenario(sc, 0, len(snaps), 0.1)
    xy = scene.sdv_logged
    heading = torch.from_numpy(wrap_angle(sc.headings[0] - scene.sdv_pose[2]))
    events = collision_events(scene, xy, heading)
    kinds = events[:, 2].tolist()
    s, _ = project(scene.reference, xy[[0, -1]].to(scene.reference.dtype))
    progress = float(s[1] - s[0])
    coarse = xy[:: round(COMFORT_DT / 0.1)]
    lat = lateral_acceleration(coarse, COMFORT_DT).abs() if len(coarse) >= 3 else torch.zeros(1)
    jk = jerk(coarse, COMFORT_DT) if len(coarse) >= 4 else torch.zeros(1)
    comfortable = bool(lat.max() <= MAX_LATERAL_ACCELERATION and jk.max() <= MAX_JERK)
    at_fault = any(k in AT_FAULT for k in kinds)
    walker = [int(sc.actor_types[int(scene.actor_track[a])]) == ActorType.PEDESTRIAN for a in events[:, 0].tolist()]
    at_fault_vehicle = any(k in AT_FAULT and not w for k, w in zip(kinds, walker, strict=True))
    first = _first_collision(events, sc, scene)
    red = ran_red_light(episode)
    ttc = ttc_below(sc)
    out = {
        "collision": float(bool(kinds)),
        "at_fault_collision": float(at_fault),
        "at_fault_vehicle_collision": float(at_fault_vehicle),
        "sumo_collision": float(any(episode.sdv in s.colliding for s in snaps)),
        "red_light": float(red),
        "progress": progress,
        "ttc_below_1s": float(ttc),
        "lateral_acceleration": float(lat.mean()),
        "jerk": float(jk.mean()),
        "comfortable": float(comfortable),
        "duration_s": 0.1 * (len(snaps) - 1),  # short of the episode's where the SDV's route ended
        **first,
    }
    ratio = 1.0
    if expert_progress is not None:
        ratio = progress / expert_progress if expert_progress >= MIN_EXPERT_PROGRESS_M else 1.0
        out["progress_ratio"] = ratio
    weighted = (5 * min(max(ratio, 0.0), 1.0) + 5 * (not ttc) + 2 * comfortable) / 12
    out["score"] = float(not at_fault and not red) * weighted
    return out


def _first_collision(events: torch.Tensor, sc: Scenario, scene: PlanningScene) -> dict[str, str | float]:
    """The earliest collision event (at fault first where two start together) as ``collision_with`` (the
    actor's id), ``collision_t_s`` (s from the episode's start) and ``collision_kind`` (``CollisionKind``'s
    name); empty without one."""
    if not len(events):
        return {}
    order = sorted(events.tolist(), key=lambda e: (e[1], e[2] not in AT_FAULT))
    actor, t, kind = order[0]
    return {
        "collision_with": sc.track_ids[int(scene.actor_track[actor])],
        "collision_t_s": round(0.1 * t, 1),
        "collision_kind": CollisionKind(kind).name,
    }


def ran_red_light(episode: Episode) -> bool:
    """Whether the SDV moved onto a junction path on red in ``episode`` (``track_events``)."""
    snaps = [s for s in episode.snapshots if episode.sdv in s.ids]
    at = [s.index()[episode.sdv] for s in snaps]
    lane_ids = episode.net.lane_ids
    lanes = np.array([lane_ids.get(s.lane[i], -1) for s, i in zip(snaps, at, strict=True)], np.int64)
    n = len(snaps)
    track = Track(
        episode.sdv, "car", 0, np.zeros((n, 2)), np.zeros(n), np.zeros(n), lanes, np.zeros(n)
    )  # only the lanes count for a red-light run
    codes = np.stack([s.signal_codes for s in snaps])
    facts = NetworkFacts.of(episode.net)
    ran = track_events(track, facts, codes, np.zeros(n, bool), 0.1)["ran_red_light"]
    # only at the stop line (from a road's lane onto the junction): placed by moveToXY, the SDV is mapped onto
    # the nearest of the junction's overlapping paths, which need not be its own link's
    from_road = np.concatenate([[False], ~facts.on_junction[lanes[:-1]]])
    return bool((ran & from_road).any())


def ttc_below(sc: Scenario, horizon_s: float = TTC_S, dt: float = 0.1) -> bool:
    """Whether, at some step of the episode scenario ``sc`` (the SDV row 0), the time to collision with an
    actor not behind the SDV is below ``horizon_s`` (module docstring)."""
    pos, head, valid, vel = sc.positions, sc.headings, sc.valid, sc.velocities
    size = torch.from_numpy(sc.box_sizes)
    t = np.arange(1, round(horizon_s / dt) + 1) * dt
    # the SDV's velocity from its displacement (placed by moveToXY, SUMO's speed lags)
    sdv_vel = np.zeros((pos.shape[1], 2))
    sdv_vel[1:] = np.diff(pos[0], axis=0) / dt
    sdv_vel[0] = vel[0, 0]
    for k in range(pos.shape[1]):
        if not valid[0, k]:
            continue
        others = np.flatnonzero(valid[:, k] & (np.linalg.norm(pos[:, k] - pos[0, k], axis=-1) <= TTC_RADIUS_M))
        others = others[others != 0]
        if not len(others):
            continue
        rel = world_to_actor(pos[others, k], np.array([*pos[0, k], head[0, k]]))
        ahead = others[rel[:, 0] >= -sc.box_sizes[0, 0] / 2]  # not behind the SDV's rear edge
        if not len(ahead):
            continue
        rows = np.concatenate([[0], ahead])
        v = np.concatenate([sdv_vel[k][None], vel[ahead, k]])
        centres = pos[rows, k][:, None] + v[:, None] * np.concatenate([[0.0], t])[None, :, None]  # [R, 1 + n, 2]
        boxes = torch.cat(
            [
                torch.from_numpy(centres),
                torch.from_numpy(np.broadcast_to(head[rows, k, None], centres.shape[:2]).copy())[..., None],
                size[rows][:, None].expand(-1, centres.shape[1], 2).double(),
            ],
            -1,
        )
        overlap = boxes_overlap(boxes[:1], boxes[1:])  # [A, 1 + n]
        if bool((overlap[:, 1:].any(-1) & ~overlap[:, 0]).any()):
            return True
    return False


def summarize(per_episode: Sequence[dict[str, float]]) -> dict[str, float | int]:
    """Each metric's mean over ``per_episode`` as ``"<name>"``, its standard error as ``"se/<name>"`` and
    the episodes it is defined on as ``"count/<name>"``."""
    out: dict[str, float | int] = {}
    for name in CLOSED_LOOP_METRICS:
        values = np.array([m[name] for m in per_episode if m.get(name) is not None], np.float64)
        out[f"count/{name}"] = len(values)
        out.update(_mean_and_se(name, values))
    return out


def over_seeds(per_seed: Sequence[dict[str, float | int]]) -> dict[str, float | int]:
    """The mean over runs (seeds) of each metric's per-run mean (``summarize``; and of the values at equal
    progress, ``at_equal_progress``, where the runs have them), with the standard error over the runs
    (``"se/<name>"``) and the number of runs (``"seeds"``)."""
    out: dict[str, float | int] = {"seeds": len(per_seed)}
    for name in (*CLOSED_LOOP_METRICS, *EQUAL_PROGRESS_KEYS):
        out.update(_mean_and_se(name, np.array([m[name] for m in per_seed if name in m], np.float64)))
    return out


def _mean_and_se(name: str, values: np.ndarray) -> dict[str, float]:
    """``{name: mean, "se/<name>": standard error}`` of ``values`` (NaN error for one value; empty for none)."""
    if not len(values):
        return {}
    se = float(values.std(ddof=1) / math.sqrt(len(values))) if len(values) > 1 else math.nan
    return {name: float(values.mean()), f"se/{name}": se}


FrontierCurve = list[tuple[float, list[dict[str, float]]]]
"""A row's closed-loop frontier: ``(progress weight, per-episode metrics)`` in increasing weight order."""


def frontier_points(curve: FrontierCurve) -> list[dict[str, float | int]]:
    """One ``summarize`` per weight of ``curve``, with ``"progress_weight"``."""
    return [{"progress_weight": w, **summarize(episodes)} for w, episodes in curve]


def equal_progress_episodes(curve: FrontierCurve, progress: float) -> tuple[float, dict[int, dict[str, float]]] | None:
    """Each episode of ``curve`` at mean progress ``progress`` (m; module docstring): the progress weight there
    and scenario -> ``EQUAL_PROGRESS_METRICS`` -> ``(1 - lam) * a + lam * b``, its values under the two weights
    whose mean progress brackets ``progress`` (``lam`` placing it between them), for the episodes both weights
    drove; None where no segment of the curve holds ``progress``."""
    means = [float(np.mean([e["progress"] for e in eps])) if eps else math.nan for _, eps in curve]
    segments = list(zip(range(len(curve)), range(1, len(curve)), strict=False)) or [(0, 0)]
    for i, j in segments:
        xa, xb = means[i], means[j]
        if not min(xa, xb) <= progress <= max(xa, xb):
            continue
        lam = 0.0 if xa == xb else (progress - xa) / (xb - xa)
        a = {e["scenario"]: e for e in curve[i][1]}
        b = {e["scenario"]: e for e in curve[j][1]}
        episodes = {
            n: {m: (1 - lam) * a[n][m] + lam * b[n][m] for m in EQUAL_PROGRESS_METRICS if m in a[n] and m in b[n]}
            for n in a
            if n in b
        }
        return (1 - lam) * curve[i][0] + lam * curve[j][0], episodes
    return None


def at_equal_progress(curve: FrontierCurve, progress: float) -> dict[str, float | int]:
    """``EQUAL_PROGRESS_KEYS`` of ``curve`` at mean progress ``progress`` (``equal_progress_episodes``' means),
    each with ``"se/<key>"`` and ``"count/<key>"`` (the episodes both weights drove); empty where no segment of
    the curve holds ``progress``."""
    found = equal_progress_episodes(curve, progress)
    if found is None:
        return {}
    weight, episodes = found
    out: dict[str, float | int] = {}
    for m in EQUAL_PROGRESS_METRICS:
        values = np.array([e[m] for e in episodes.values() if m in e])
        out[f"count/{m}_equal_progress"] = len(values)
        out.update(_mean_and_se(f"{m}_equal_progress", values))
    out["progress_weight_equal_progress"] = weight
    out["count/progress_weight_equal_progress"] = len(episodes)
    return out


def paired_at_equal_progress(
    pairs: Sequence[tuple[FrontierCurve, FrontierCurve]], progress: float, metric: str = "at_fault_collision"
) -> dict[str, float | int]:
    """``metric`` of row A against row B at mean progress ``progress``, paired episode by episode: over every
    pair of runs in ``pairs`` (A's and B's curves on the same scenarios, e.g. the k-th seeds of each) and every
    scenario both read there, the mean of A and of B, the mean difference A - B with its standard error over
    the pairs of episodes, and the episodes where only A collided and only B did (for a 0/1 ``metric`` at one
    weight; fractions where the reading interpolates between weights). Empty where no pair reaches
    ``progress``."""
    a_values, b_values = [], []
    for curve_a, curve_b in pairs:
        found_a, found_b = equal_progress_episodes(curve_a, progress), equal_progress_episodes(curve_b, progress)
        if found_a is None or found_b is None:
            continue
        ea, eb = found_a[1], found_b[1]
        for n in ea:
            if n in eb and metric in ea[n] and metric in eb[n]:
                a_values.append(ea[n][metric])
                b_values.append(eb[n][metric])
    if not a_values:
        return {}
    a, b = np.array(a_values), np.array(b_values)
    diff = a - b
    return {
        "pairs": len(diff),
        "a": float(a.mean()),
        "b": float(b.mean()),
        "difference": float(diff.mean()),
        "se/difference": float(diff.std(ddof=1) / math.sqrt(len(diff))) if len(diff) > 1 else math.nan,
        "only_a": float(np.clip(diff, 0, None).sum()),
        "only_b": float(np.clip(-diff, 0, None).sum()),
    }
