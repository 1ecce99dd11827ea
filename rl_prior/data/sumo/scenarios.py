"""A recording cut into AV2-like ``Scenario``s: windows of ``scenario_s`` after the warm-up, each split
around SDVs (vehicles that cross a junction in the window; ``sdvs_per_window``, by default one per junction),
with the per-track violator labels and the rule events measured on the recording.

Events (what the compliance figures count): a vehicle *ran a red light* when it moved from a lane onto a
junction path whose signal was red at that step; it *crossed a solid line* when it changed between two lanes
of one road across a side where SUMO forbids passenger cars to change, in a change begun on that lane (SUMO
lets a change begun before the solid section complete in it). A vehicle *faced a red light* when it was
within ``FACED_RED_M`` of the end of a signalised lane, heading into a red link, and not queued behind another
vehicle on that lane (it is the one deciding).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rl_prior.data.scenario import SIGNAL_CODE, Scenario
from rl_prior.data.sumo.config import SumoConfig
from rl_prior.data.sumo.demand import ACTOR_KINDS, parse_type_id
from rl_prior.data.sumo.lanegraph import NetworkGraph
from rl_prior.data.sumo.simulation import LANE_CHANGE_S, Recording, Track
from rl_prior.maps.lane_graph import SignalState

FACED_RED_M = 12.0
APPROACH_RED_M = 30.0  # "approaching a red light": within this of the stop line of a red link it takes
RED = SIGNAL_CODE[SignalState.RED]
LABELS = ("red_light_runner", "solid_line_crosser", "faced_red_light")  # per track: Scenario.track_labels
# events that are rule violations, per step: Scenario.violations (kind as rl_prior.data.scenario.VIOLATION_KINDS)
VIOLATION_EVENTS = {"ran_red_light": "red_light", "crossed_solid_line": "solid_line"}
STEP_EVENTS = ("approaching_red",)  # per step, not a track label: returned beside the scenarios


@dataclass
class NetworkFacts:
    """Per lane-graph lane: the signal governing entry (-1 none), the SUMO edge, the lane index in its edge,
    whether changing left / right out of it is forbidden to cars, its length, and its junction (internal)."""

    signal: np.ndarray
    edge: list[str]
    index: np.ndarray
    solid_left: np.ndarray
    solid_right: np.ndarray
    length: np.ndarray
    junction: list[str | None]  # a junction with 3+ roads for a path across it, else None
    on_junction: np.ndarray  # [lanes + 1] bool: ``junction`` is not None; the last entry (lane -1) False

    @property
    def junctions(self) -> list[str]:
        return sorted({j for j in self.junction if j is not None})

    @classmethod
    def of(cls, ng: NetworkGraph) -> NetworkFacts:
        n = len(ng.lane_ids)
        signal = np.full(n, -1)
        for sig in ng.graph.signals.values():
            for lane in sig.governed_lanes:
                signal[lane] = sig.id
        degree: dict[str, set[str]] = {}
        for a, b, _ in ng.network.edges.values():
            degree.setdefault(a, set()).add(b)
            degree.setdefault(b, set()).add(a)
        edge, index, sl, sr, length, junction = [], np.zeros(n, int), np.zeros(n, bool), np.zeros(n, bool), [], []
        for sumo_id, i in ng.lane_ids.items():
            lane = ng.network.lanes[sumo_id]
            edge.append(lane.edge)
            index[i] = lane.index
            sl[i] = lane.change_left is not None and "passenger" not in lane.change_left
            sr[i] = lane.change_right is not None and "passenger" not in lane.change_right
            length.append(ng.graph.segments[i].length)
            node = lane.edge[1:].rsplit("_", 1)[0] if lane.internal else None
            junction.append(node if node is not None and len(degree.get(node, ())) >= 3 else None)
        on_junction = np.array([j is not None for j in junction] + [False])
        return cls(signal, edge, index, sl, sr, np.array(length), junction, on_junction)


def track_events(
    track: Track, facts: NetworkFacts, codes: np.ndarray, leaders: np.ndarray, dt: float
) -> dict[str, np.ndarray]:
    """Per step of ``track``: ran a red light, crossed a solid line, faced a red light (see module doc).
    ``leaders [n]`` says whether another vehicle is ahead of it on its lane at that step."""
    lane = track.lane
    steps = np.arange(track.start, track.end)
    half_change = round(LANE_CHANGE_S / 2 / dt)
    prev, cur = lane[:-1], lane[1:]
    changed = (prev != cur) & (prev >= 0) & (cur >= 0)
    ran = np.zeros(len(lane), bool)
    crossed = np.zeros(len(lane), bool)
    faced = np.zeros(len(lane), bool)
    for i in np.nonzero(changed)[0]:
        a, b = prev[i], cur[i]
        sig = facts.signal[b]
        if sig >= 0 and facts.junction[b] is not None and codes[steps[i + 1], sig] == RED:
            ran[i + 1] = True
        if facts.edge[a] == facts.edge[b] and facts.junction[a] is None:
            left = facts.index[b] > facts.index[a]
            # a continuous change completes half its duration after it starts: SUMO allows one begun before
            # the solid section, so only a change begun on it is a crossing
            begun = lane[max(i - half_change, 0)]
            if (
                (facts.solid_left if left else facts.solid_right)[a]
                and begun >= 0
                and facts.edge[begun] == facts.edge[a]
            ):
                crossed[i + 1] = True
    # the link a vehicle takes out of each lane: the next lane it is recorded on (after the first change at or
    # after each step)
    change = np.flatnonzero(lane[1:] != lane[:-1])
    first = np.searchsorted(change, np.arange(len(lane)))
    nxt = np.append(lane[change + 1], -1)[first]
    ok = (nxt >= 0) & (lane >= 0)
    sig = np.where(ok, facts.signal[np.maximum(nxt, 0)], -1)
    near = ok & (facts.length[np.maximum(lane, 0)] - track.lane_pos < FACED_RED_M) & ~leaders
    has = near & (sig >= 0)
    faced[has] = codes[steps[has], sig[has]] == RED
    to_go = facts.length[np.maximum(lane, 0)] - track.lane_pos
    signalled = ok & (sig >= 0) & (to_go < APPROACH_RED_M)
    approach = np.zeros(len(lane), bool)
    approach[signalled] = codes[steps[signalled], sig[signalled]] == RED
    return {"ran_red_light": ran, "crossed_solid_line": crossed, "faced_red_light": faced, "approaching_red": approach}


def sdvs_per_window(cfg: SumoConfig, facts: NetworkFacts) -> int:
    """Scenarios per window: ``cfg.sdvs_per_window``, or one per junction of the network when it is None."""
    return cfg.sdvs_per_window or len(facts.junctions)


def first_recorded_step(cfg: SumoConfig) -> int:
    """The first step the simulation records: one lane change before the first window, since the events of a
    window's first steps look back (a lane change of the step before; where a crossing began, half a lane
    change earlier), so they are those of a recording from step 0."""
    return max(round(cfg.warmup_s / cfg.dt) - round(LANE_CHANGE_S / cfg.dt), 0)


def _leaders(rec: Recording) -> list[np.ndarray]:
    """Per track and step, whether another vehicle is ahead on the same lane (further along it at that step)."""
    if not rec.tracks:
        return []
    step = np.concatenate([np.arange(t.start, t.end) for t in rec.tracks])
    lane = np.concatenate([t.lane for t in rec.tracks])
    pos = np.concatenate([t.lane_pos for t in rec.tracks])
    key = step * (int(lane.max()) + 2) + (lane + 1)  # one per (step, lane), lane -1 included
    uniq, inverse = np.unique(key, return_inverse=True)
    best = np.full(len(uniq), -1.0)
    np.maximum.at(best, inverse, pos)
    ahead = pos < best[inverse]
    return np.split(ahead, np.cumsum([len(t.lane) for t in rec.tracks])[:-1])


def cut_scenarios(
    rec: Recording, ng: NetworkGraph, cfg: SumoConfig, seed: int, name: str
) -> tuple[list[Scenario | str], dict[str, int], list[dict[str, np.ndarray] | None]]:
    """Scenarios ``[windows x sdvs_per_window(cfg, facts)]`` in order (an error message where a window has too few SDV
    candidates), the rule-event counts over the recorded windows (motor vehicles), and per scenario the
    per-step events ``STEP_EVENTS`` ``[A, T]`` (None for a failed one)."""
    facts = NetworkFacts.of(ng)
    n_sdvs = sdvs_per_window(cfg, facts)
    leaders = _leaders(rec)
    kinds = [parse_type_id(t.vtype) for t in rec.tracks]
    events = [track_events(t, facts, rec.signal_codes, ld, rec.dt) for t, ld in zip(rec.tracks, leaders, strict=True)]
    length = round(cfg.scenario_s / cfg.dt)
    stride = round(cfg.scenario_stride_s / cfg.dt)
    warm = round(cfg.warmup_s / cfg.dt)
    out: list[Scenario | str] = []
    step_events: list[dict[str, np.ndarray] | None] = []
    counts = dict.fromkeys(
        (
            "vehicles",
            "runners",
            "crossers",
            "faced_red",
            "faced_red_runners",
            "ran_red_runners",
            "ran_red_compliant",
            "crossed_solid_crossers",
            "crossed_solid_compliant",
            "entered_solid",
            "entered_solid_crossers",
        ),
        0,
    )
    for w in range(cfg.scenarios_per_simulation):
        s0 = warm + w * stride
        window = [i for i, t in enumerate(rec.tracks) if t.start < s0 + length and t.end > s0]
        _count(counts, rec, facts, kinds, events, window, s0, s0 + length)
        sdvs = _choose_sdvs(rec, facts, kinds, window, s0, length, n_sdvs, np.random.default_rng([seed, w]))
        groups = _assign(rec, window, sdvs, s0 + length // 2, cfg.crop_radius_m)
        for k in range(n_sdvs):
            if k >= len(sdvs):
                out.append(
                    f"window {w} of {name}-{seed} has {len(sdvs)} SDV candidates (a vehicle crossing a junction), "
                    f"fewer than its {n_sdvs} scenarios per window (sdvs_per_window={cfg.sdvs_per_window})"
                )
                step_events.append(None)
                continue
            sid = f"{name}-{seed}-{w}-{k}"
            per_step, scenario = _scenario(rec, ng, kinds, events, groups[k], sdvs[k], s0, length, sid, name)
            out.append(scenario)
            step_events.append(per_step)
    return out, counts, step_events


def _count(
    counts: dict[str, int],
    rec: Recording,
    facts: NetworkFacts,
    kinds: list[tuple[str, bool, bool]],
    events: list[dict[str, np.ndarray]],
    window: list[int],
    lo: int,
    hi: int,
) -> None:
    for i in window:
        kind, runner, crosser = kinds[i]
        if not ACTOR_KINDS[kind].motor:
            continue
        t = rec.tracks[i]
        sl = slice(max(lo - t.start, 0), max(min(hi - t.start, len(t.lane)), 0))
        ev = {k: v[sl] for k, v in events[i].items()}
        counts["vehicles"] += 1
        counts["runners"] += runner
        counts["crossers"] += crosser
        faced = bool(ev["faced_red_light"].any())
        counts["faced_red"] += faced
        counts["faced_red_runners"] += faced and runner
        counts["ran_red_runners" if runner else "ran_red_compliant"] += bool(ev["ran_red_light"].any())
        counts["crossed_solid_crossers" if crosser else "crossed_solid_compliant"] += bool(
            ev["crossed_solid_line"].any()
        )
        lanes = t.lane[sl]
        entered = bool(((facts.solid_left | facts.solid_right)[lanes[lanes >= 0]]).any())
        counts["entered_solid"] += entered
        counts["entered_solid_crossers"] += entered and crosser


def _choose_sdvs(
    rec: Recording,
    facts: NetworkFacts,
    kinds: list[tuple[str, bool, bool]],
    window: list[int],
    s0: int,
    length: int,
    n: int,
    rng: np.random.Generator,
) -> list[int]:
    """Up to ``n`` compliant motor vehicles logged over the whole window that cross a junction in it: one at
    each of ``n`` different junctions where there are that many, else more at one junction (random picks)."""
    by_junction: dict[str, list[int]] = {}
    for i in window:
        kind, runner, crosser = kinds[i]
        t = rec.tracks[i]
        if runner or crosser or not ACTOR_KINDS[kind].motor or t.start > s0 or t.end < s0 + length:
            continue
        lanes = t.lane[s0 - t.start : s0 - t.start + length]
        crossing = np.flatnonzero(facts.on_junction[lanes])  # lane -1 indexes the last entry, False
        if len(crossing):
            by_junction.setdefault(facts.junction[lanes[crossing[0]]], []).append(i)
    names = sorted(by_junction)
    picked = []
    for j in rng.permutation(len(names))[:n]:
        pool = by_junction[names[j]]
        picked.append(pool.pop(int(rng.integers(len(pool)))))
    rest = sorted(i for pool in by_junction.values() for i in pool)
    extra = rng.permutation(len(rest))[: max(n - len(picked), 0)]
    return picked + [rest[j] for j in extra]


def _assign(rec: Recording, window: list[int], sdvs: list[int], mid: int, radius: float) -> list[list[int]]:
    """Each window track to the scenario of its nearest SDV at the middle step (a track not logged then: at its
    nearest logged step), if within ``radius``."""
    groups: list[list[int]] = [[s] for s in sdvs]
    others = [i for i in window if i not in sdvs]
    if not sdvs or not others:
        return groups
    centres = np.array([rec.tracks[s].xy[mid - rec.tracks[s].start] for s in sdvs])  # logged over the window
    tracks = [rec.tracks[i] for i in others]
    at = np.array([t.xy[min(max(mid, t.start), t.end - 1) - t.start] for t in tracks])
    d = np.linalg.norm(centres[None] - at[:, None], axis=-1)  # [others, SDVs]
    nearest = d.argmin(1)
    for i, k, dk in zip(others, nearest, d[np.arange(len(others)), nearest], strict=True):
        if dk <= radius:
            groups[k].append(i)
    return groups


def _scenario(
    rec: Recording,
    ng: NetworkGraph,
    kinds: list[tuple[str, bool, bool]],
    events: list[dict[str, np.ndarray]],
    rows: list[int],
    sdv: int,
    s0: int,
    length: int,
    scenario_id: str,
    name: str,
) -> tuple[dict, Scenario]:
    a = len(rows)
    pos = np.zeros((a, length, 2))
    head = np.zeros((a, length))
    vel = np.zeros((a, length, 2))
    valid = np.zeros((a, length), bool)
    box = np.zeros((a, 2))
    types = np.zeros(a, np.int8)
    labels = {k: np.zeros(a, bool) for k in LABELS}
    steps_of = {k: np.zeros((a, length), bool) for k in STEP_EVENTS}
    violations = {v: np.zeros((a, length), bool) for v in VIOLATION_EVENTS.values()}
    lanes_of_sdv: list[int] = []
    for r, i in enumerate(rows):
        t = rec.tracks[i]
        lo, hi = max(s0, t.start), min(s0 + length, t.end)
        src = slice(lo - t.start, hi - t.start)
        dst = slice(lo - s0, hi - s0)
        pos[r, dst] = t.xy[src]
        head[r, dst] = t.heading[src]
        vel[r, dst] = t.speed[src, None] * np.stack([np.cos(t.heading[src]), np.sin(t.heading[src])], axis=1)
        valid[r, dst] = True
        kind, runner, crosser = kinds[i]
        box[r] = (ACTOR_KINDS[kind].length, ACTOR_KINDS[kind].width)
        types[r] = ACTOR_KINDS[kind].actor_type
        labels["red_light_runner"][r], labels["solid_line_crosser"][r] = runner, crosser
        for k, ev in events[i].items():
            if k in STEP_EVENTS:
                steps_of[k][r, dst] = ev[src]
            elif k in VIOLATION_EVENTS:
                violations[VIOLATION_EVENTS[k]][r, dst] = ev[src]
            else:
                labels[k][r] = bool(ev[src].any())
        if i == sdv:
            for ln in t.lane[src]:
                if ln >= 0 and (not lanes_of_sdv or lanes_of_sdv[-1] != ln):
                    lanes_of_sdv.append(int(ln))
    signals = {sig: rec.signal_codes[s0 : s0 + length, sig].copy() for sig in ng.graph.signals}
    return steps_of, Scenario(
        scenario_id=scenario_id,
        source="sumo",
        city=name,
        dt=rec.dt,
        track_ids=[rec.tracks[i].vehicle_id for i in rows],
        actor_types=types,
        positions=pos,
        headings=head,
        velocities=vel,
        box_sizes=box,
        valid=valid,
        sdv_index=0,
        lane_graph=ng.graph,
        signal_states=signals,
        sdv_route=tuple(lanes_of_sdv),
        track_labels=labels,
        violations=violations,
    )
