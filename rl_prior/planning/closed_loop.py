"""Closed-loop episodes on the SUMO source: the planner drives the SDV in the live simulation while SUMO's
drivers react to it (nuPlan's closed loop with reactive agents), or while the others replay the recording
(non-reactive).

An episode starts at a scenario's first prediction time (1 s of history, ``START_STEP``), in the live
simulation the recording was made from (``rl_prior.data.sumo.live``: bit for bit the recorded traffic, every
driver of the SDV facing the identical start), with the scenario's SDV on its route. Every ``replan_s``
(0.5 s) the SDV's ``Driver`` decides its next ``replan_s``; the SDV is placed on that path every 0.1 s step
(``vehicle.moveToXY``, position and heading: the planner's trajectory is a pose per time, and placing it
exactly keeps what the box checker scores what the plan did; SUMO maps the SDV onto the lane under it, so
the other drivers brake for it as for any vehicle). The episode lasts ``duration_s`` (8 s) or until the SDV
leaves the network at the end of its route.

Drivers (``Driver``):

- ``PlannerDriver(forecaster)``: the live last 1 s of every actor within ``radius_m`` of the SDV becomes a
  ``Scenario`` (``live_scenario``) and per-actor samples through the cache's own code
  (``rl_prior.data.samples.build_samples``: priors, rasters, signals), the forecaster (a trained run's policy,
  a baseline) forecasts them, the planner plans (``plan_scene``) and the SDV drives the chosen proposal's
  first 0.5 s (evaluated at the 0.1 s steps). Actors the forecaster does not cover (pedestrians, cyclists)
  are planned against their constant-velocity paths; the route prior reads the SDV's intent (its last plan;
  the logged future at the first step, as in the cache).
- Collisions are checked between the plan's 0.5 s waypoints too, the SDV's box grown by a margin and ahead
  by a time gap (``rl_prior.planning.closed_loop_checks``: what each fixed, and where it was found).
- The proposals' lateral moves go on from the last plan's lateral slope and curvature where the SDV now is
  (``CLOSED_LOOP_PROPOSALS``, ``rl_prior.planning.proposals``, ``LateralCarry``): from rest at every
  replanning step, a lane change advanced 3.5 % a step and never finished (scenario 679 of the default data,
  the privileged floor: 1.6 of 3.2 m in 8 s, then the queue in the lane it was leaving). The SDV's route is
  the recording's lanes and then the rest of its SUMO route (``episode_route``): the recording's alone ran
  out within the episode.
- ``PlannerDriver(PRIVILEGED)``: the forecasts are the simulation's true next 5 s, simulated ahead from the
  present in a forked copy of the simulation, planned against as ``Obstacles.ground_truth``: the floor of
  what forecasts can do for this planner. In the fork the SDV drives on along its intent (its last plan,
  ``intent_moves``; SUMO's driver after its end), non-reactive the others replay the recording there too, so
  the others react there to the SDV as they will live. With SUMO's driver holding the SDV in the fork
  instead, the reactive floor hit a car stopped in the SDV's lane after a turn (scenario 227 of the
  default data): in the fork, behind a slower SDV, the car drove off; live it waited for the SDV.
- ``EXPERT`` (None): SUMO's own driver drives the SDV: the progress reference, never at fault.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from rl_prior import keys
from rl_prior.data.samples import ActorState, SampleConfig, build_samples, dequantize_raster, map_input_raster
from rl_prior.data.scenario import ActorType, Scenario
from rl_prior.data.sumo.config import SumoConfig
from rl_prior.data.sumo.demand import ACTOR_KINDS, parse_type_id
from rl_prior.data.sumo.lanegraph import NetworkGraph
from rl_prior.data.sumo.live import LiveSimulation, ScenarioStart, Snapshot, check_start
from rl_prior.geometry import actor_to_world, wrap_angle
from rl_prior.grid import RasterGrid
from rl_prior.maps.lane_graph import LaneGraph, SignalState
from rl_prior.planning.closed_loop_checks import (
    COLLISION_MARGIN_M,
    FORECAST_COLLISION_DT,
    HEADWAY_S,
    PRIVILEGED_COLLISION_DT,
    fine_obstacles,
    recheck_collisions,
    true_fine_obstacles,
)
from rl_prior.planning.evaluate import Forecaster, as_samples
from rl_prior.planning.planner import Plan, PlannerConfig, make_scene_proposals, plan_scene
from rl_prior.planning.proposals import (
    ProposalConfig,
    lateral_derivatives,
    lateral_length,
    speed_profile_arc,
)
from rl_prior.planning.reference import tangent_heading
from rl_prior.planning.scene import Obstacles, PlanningScene, scene_from_scenario

HISTORY_STEPS = SampleConfig().history_steps  # 1 s at 0.1 s, the present included
START_STEP = HISTORY_STEPS - 1
"""The scenario step an episode starts at: its first prediction time with a full second of history."""
WAYPOINT_DT = SampleConfig().waypoint_dt  # s between a plan's waypoints
FORECAST_S = (SampleConfig().num_waypoints - 1) * WAYPOINT_DT  # the forecasts' horizon (5 s)
RASTER_CACHE = 256  # input rasters a driver keeps (``PlannerDriver._raster``)
CLOSED_LOOP_VERSION = 2
"""What an episode's numbers were made with, for logs that outlive the code (``closed_loop_evidence.py``):
1, each lateral move from rest and the recording's route only; 2, the lateral move going on
(``CLOSED_LOOP_PROPOSALS``) and the route past the recording (``episode_route``)."""
CLOSED_LOOP_PROPOSALS = ProposalConfig(continue_lateral=True)
"""The closed-loop planner's proposals: a lateral move goes on from the last plan's slope and curvature at
every replanning step (``LateralCarry``, ``rl_prior.planning.proposals``)."""


class PrivilegedForecasts:
    """The privileged forecaster: the simulation's true next ``FORECAST_S`` (module docstring)."""

    def __repr__(self) -> str:
        return "PRIVILEGED"


PRIVILEGED = PrivilegedForecasts()
EXPERT = None
"""The expert driver: SUMO's own driver drives the SDV."""


@dataclass(frozen=True)
class EpisodeConfig:
    """``duration_s`` of driving, replanning every ``replan_s``; ``reactive``: SUMO drives the others (else
    the scenario's actors replay the recording); ``radius_m``: the actors forecast and planned against."""

    duration_s: float = 8.0
    replan_s: float = 0.5
    reactive: bool = True
    radius_m: float = 60.0


@dataclass
class DriverContext:
    """What a driver sees at a replanning step: the live history (the last ``HISTORY_STEPS`` snapshots, the
    present last), the SDV's id and route, the simulation (for a look ahead), its step in the episode."""

    history: list[Snapshot]
    sdv: str
    route: tuple[int, ...]
    sim: LiveSimulation
    replan: int
    intent: np.ndarray | None  # [n, 2] the SDV's intended world positions every 0.1 s from now (its last plan)
    config: EpisodeConfig
    # non-reactive: where the others are placed j steps ahead, given the state before (None: SUMO drives them)
    others: Callable[[int, Snapshot], dict[str, tuple[np.ndarray, float]]] | None = None


Driver = Callable[[DriverContext], np.ndarray | None]
"""A replanning step -> the SDV's world poses ``[k, 3]`` (x, y, heading of the box centre) at the next ``k``
0.1 s steps (k = ``replan_s / dt``), or None: SUMO's driver drives it."""


@dataclass
class Episode:
    """One closed-loop episode: every step's ``Snapshot`` (the start first), the SDV's id and route, the
    plans (per replanning step: the SDV's planned world positions ``[T, 2]`` at the waypoint times), and
    where it came from."""

    scenario_id: str
    driver: str
    reactive: bool
    sdv: str
    route: tuple[int, ...]
    net: NetworkGraph
    snapshots: list[Snapshot]
    plans: list[np.ndarray] = field(default_factory=list)
    forecasts: list[np.ndarray] = field(default_factory=list)  # per replanning step: [S, B, T, 2] world frame

    @property
    def ended_early(self) -> bool:
        """The SDV left the network (its route ended) before the episode's duration."""
        return self.sdv not in self.snapshots[-1].ids


def live_scenario(
    history: Sequence[Snapshot],
    sdv: str,
    route: tuple[int, ...],
    net: NetworkGraph,
    radius_m: float,
    future: Sequence[Snapshot] = (),
    sdv_intent: np.ndarray | None = None,
    scenario_id: str = "live",
    horizon_s: float = FORECAST_S,
) -> Scenario:
    """The actors within ``radius_m`` of the SDV now (the last of ``history``) as a ``Scenario`` of the
    history steps then ``horizon_s`` of future, the SDV row 0: the future is ``future``'s snapshots
    (actors that appear there within the radius included) or, without them, every actor's constant-velocity
    path; the SDV's future is ``sdv_intent [n, 2]`` (world positions every step) where given."""
    dt = 0.1
    horizon = len(future) if future else round(horizon_s / dt)
    now = history[-1]
    here = now.xy[now.index()[sdv]]
    steps = list(history) + list(future)
    near: dict[str, None] = {sdv: None}  # in order of first appearance, the SDV first
    for snap in steps:
        inside = np.flatnonzero(np.linalg.norm(snap.xy - here, axis=-1) <= radius_m)
        near.update(dict.fromkeys(snap.ids[i] for i in inside))
    rows = list(near)
    row_of = {vid: r for r, vid in enumerate(rows)}
    T = len(history) + horizon
    A = len(rows)
    pos, head, speed = np.zeros((A, T, 2)), np.zeros((A, T)), np.zeros((A, T))
    valid = np.zeros((A, T), bool)
    vtype = {}
    for t, snap in enumerate(steps):
        pairs = [(r, i) for i, vid in enumerate(snap.ids) if (r := row_of.get(vid)) is not None]
        if not pairs:
            continue
        r, i = np.array(pairs).T
        pos[r, t], head[r, t], speed[r, t], valid[r, t] = snap.xy[i], snap.heading[i], snap.speed[i], True
        vtype.update({snap.ids[k]: snap.vtypes[k] for k in i})
    h = len(history)
    # the SDV under moveToXY: SUMO's speed lags the placements, its displacement is exact
    sdv_now = pos[0, h - 1] - pos[0, h - 2] if valid[0, h - 2] else None
    if sdv_now is not None:
        speed[0, h - 1] = float(np.linalg.norm(sdv_now)) / dt
    if not future:  # constant velocity along the present heading, from the present
        t = np.arange(1, horizon + 1) * dt
        present = valid[:, h - 1]
        u = np.stack([np.cos(head[:, h - 1]), np.sin(head[:, h - 1])], -1)
        pos[present, h:] = (
            pos[present, h - 1, None] + (speed[present, h - 1, None, None] * t[:, None]) * u[present, None]
        )
        head[present, h:] = head[present, h - 1, None]
        speed[present, h:] = speed[present, h - 1, None]
        valid[present, h:] = True
    if sdv_intent is not None:
        n = min(len(sdv_intent), horizon)
        pos[0, h : h + n] = sdv_intent[:n]
        valid[0, h : h + n] = True
        valid[0, h + n :] = False
        pos[0, h + n :] = 0.0
    # signals: as simulated, then held from the last known state
    codes = np.stack([s.signal_codes for s in steps] + [steps[-1].signal_codes] * (T - len(steps)))
    vel = speed[..., None] * np.stack([np.cos(head), np.sin(head)], -1)
    kinds = [ACTOR_KINDS[parse_type_id(vtype[v])[0]] for v in rows]
    pos[~valid], head[~valid], vel[~valid] = 0.0, 0.0, 0.0
    return Scenario(
        scenario_id=scenario_id,
        source="sumo",
        city="live",
        dt=dt,
        track_ids=rows,
        actor_types=np.array([k.actor_type for k in kinds], np.int8),
        positions=pos,
        headings=wrap_angle(head),
        velocities=vel,
        box_sizes=np.array([(k.length, k.width) for k in kinds]),
        valid=valid,
        sdv_index=0,
        lane_graph=net.graph,
        signal_states={sig: codes[:, sig].copy() for sig in net.graph.signals},
        observed_steps=h,
        sdv_route=route,
    )


class PlannerDriver:
    """The SDV driven by ``plan_scene`` on ``forecaster``'s forecasts (or ``PRIVILEGED``): module docstring."""

    def __init__(
        self,
        forecaster: Forecaster | PrivilegedForecasts,
        planner: PlannerConfig | None = None,
        samples: SampleConfig | None = None,
        keep_forecasts: bool = False,
        fine_collisions: bool = True,
        collision_dt: float | None = None,
        collision_margin_m: float = COLLISION_MARGIN_M,
        headway_s: float = HEADWAY_S,
    ) -> None:
        self.forecaster = forecaster
        self.planner = planner or PlannerConfig(proposals=CLOSED_LOOP_PROPOSALS)
        self.samples = samples or SampleConfig()
        self.keep_forecasts = keep_forecasts
        # collisions between the waypoints (module docstring); False: at the waypoints only, as open loop
        self.fine_collisions = fine_collisions
        privileged = isinstance(forecaster, PrivilegedForecasts)
        default_dt = PRIVILEGED_COLLISION_DT if privileged else FORECAST_COLLISION_DT
        self.collision_dt = default_dt if collision_dt is None else collision_dt
        self.collision_margin_m = collision_margin_m
        self.headway_s = headway_s
        self.last_plan: np.ndarray | None = None
        self.last_forecast: np.ndarray | None = None
        self._rasters: OrderedDict[tuple, np.ndarray] = OrderedDict()
        self._lateral: LateralCarry | None = None

    def _raster(
        self, graph: LaneGraph, signal_states: Mapping[int, SignalState], actor: ActorState, grid: RasterGrid
    ) -> np.ndarray:
        """``map_input_raster``, kept per pose and signal states: an actor standing still (queued at a red
        light) has the same raster at every replanning step."""
        key = (actor.position.tobytes(), actor.heading, tuple(sorted(signal_states.items())), grid)
        if key in self._rasters:
            self._rasters.move_to_end(key)
            return self._rasters[key]
        raster = self._rasters[key] = map_input_raster(graph, signal_states, actor, grid)
        if len(self._rasters) > RASTER_CACHE:
            self._rasters.popitem(last=False)
        return raster

    def __call__(self, ctx: DriverContext) -> np.ndarray:
        privileged = isinstance(self.forecaster, PrivilegedForecasts)
        now, i = ctx.history[-1], ctx.history[-1].index()[ctx.sdv]
        ahead = intent_moves(ctx.sdv, ctx.intent, now.xy[i], float(now.heading[i]), ctx.others)
        future = ctx.sim.lookahead(round(FORECAST_S / 0.1), ahead) if privileged else ()
        sc = live_scenario(ctx.history, ctx.sdv, ctx.route, ctx.sim.net, ctx.config.radius_m, future, ctx.intent)
        t0 = len(ctx.history) - 1
        scene = scene_from_scenario(sc, t0, self.samples.num_waypoints, self.samples.waypoint_dt)
        carry = self.planner.proposals.continue_lateral
        if carry and self._lateral is not None:
            scene = replace(scene, lateral0=self._lateral.at(scene, ctx.replan))
        if privileged:
            obstacles = Obstacles.ground_truth(scene)
            self.last_forecast = None
        else:
            batch, _ = build_samples(
                sc, self.samples, scenario_index=ctx.replan, mode="inference", raster_fn=self._raster
            )
            if batch is None:  # nothing to forecast: every actor as its constant-velocity path
                obstacles = Obstacles.ground_truth(scene)
                self.last_forecast = None
            else:
                batch.set(keys.RASTER, dequantize_raster(batch.get(keys.RASTER)))
                trajectories = as_samples(self.forecaster(batch), batch.batch_size[0])
                obstacles = Obstacles.from_forecasts(
                    scene, batch.get(keys.TRACK_INDEX), trajectories, batch.get(keys.WORLD_POSE)
                )
                if self.keep_forecasts:
                    world = actor_to_world(trajectories.double(), batch.get(keys.WORLD_POSE).double()[None, :, None])
                    self.last_forecast = world.numpy()
        plan = plan_scene(scene, obstacles, self.planner)
        if self.fine_collisions and self.collision_dt < scene.dt:
            r = round(scene.dt / self.collision_dt)
            fine_obs = true_fine_obstacles(sc, scene, t0, r) if privileged else fine_obstacles(obstacles, r)
            plan = recheck_collisions(
                plan, scene, fine_obs, self.collision_dt, self.planner, self.collision_margin_m, self.headway_s
            )
        pose = torch.as_tensor(scene.sdv_pose, dtype=torch.float64)
        self.last_plan = actor_to_world(plan.xy.double(), pose).numpy()
        if carry:
            self._lateral = LateralCarry.of(plan, scene, self.planner.proposals, ctx.config.replan_s, ctx.replan)
        # the chosen proposal at every simulation step of the next ``replan_s`` (the proposal grid is the same
        # at any times, so the chosen index names the same proposal)
        k = round(ctx.config.replan_s / 0.1)
        fine = torch.arange(k + 1, dtype=torch.float64) * 0.1
        p = make_scene_proposals(scene, self.planner.proposals, fine)
        xy = actor_to_world(p.xy[plan.chosen, 1:], pose).numpy()
        heading = wrap_angle(p.heading[plan.chosen, 1:].numpy() + scene.sdv_pose[2])
        return np.concatenate([xy, heading[:, None]], -1)


@dataclass(frozen=True)
class LateralCarry:
    """Where the chosen plan's lateral move stands after one replanning interval: its slope and curvature on
    the reference line then (``proposals.lateral_derivatives``), the line's world heading there, and the
    replanning step it was planned at. The next step starts its proposals' lateral moves from it
    (``CLOSED_LOOP_PROPOSALS``), where its new line runs as the old one did (within ``CARRY_HEADING_RAD``):
    the plan's own derivatives, not ones measured off the SDV's last positions, which at a junction lane's
    20-30 degree corners (SUMO's box centre swinging off them, the finite differences at a few metres a
    second) fed back into swerves across the lane beside (scenario 227 of the default data)."""

    slope: float
    curvature: float
    line_heading: float
    replan: int

    @classmethod
    def of(cls, plan: Plan, scene: PlanningScene, config: ProposalConfig, after_s: float, replan: int) -> LateralCarry:
        k = plan.chosen
        p = plan.proposals
        t = torch.tensor([after_s], dtype=torch.float64)
        travelled = speed_profile_arc(scene.sdv_speed, p.target_speed[k : k + 1], t, config.speed_time_constant)[0]
        length = lateral_length(scene.sdv_speed, config)
        slope, curvature = lateral_derivatives(scene.d0, p.target_offset[k : k + 1], travelled, length, *scene.lateral0)
        heading = tangent_heading(scene.reference, torch.tensor(scene.s0, dtype=torch.float64) + travelled)
        return cls(float(slope[0]), float(curvature[0]), float(heading[0]) + float(scene.sdv_pose[2]), replan)

    def at(self, scene: PlanningScene, replan: int) -> tuple[float, float]:
        """``(slope, curvature)`` for ``scene`` at replanning step ``replan``; ``(0, 0)`` unless it follows
        this one's step on a line running as this one's did."""
        heading = float(tangent_heading(scene.reference, torch.tensor(scene.s0, dtype=torch.float64)))
        turned = abs(float(wrap_angle(np.array(heading + scene.sdv_pose[2] - self.line_heading))))
        if replan != self.replan + 1 or turned > CARRY_HEADING_RAD:
            return 0.0, 0.0
        return self.slope, self.curvature


CARRY_HEADING_RAD = math.radians(5.0)
"""How far the reference line's heading may differ from the last plan's, where the SDV is, for that plan's
lateral move to go on (``LateralCarry.at``)."""


def intent_moves(
    sdv: str,
    intent: np.ndarray | None,
    position: np.ndarray,
    heading: float,
    others: Callable[[int, Snapshot], dict[str, tuple[np.ndarray, float]]] | None = None,
) -> Callable[[int, Snapshot], dict[str, tuple[np.ndarray, float]]] | None:
    """A look ahead's moves (``LiveSimulation.lookahead``): at step ``j`` ahead the SDV at ``intent[j]``
    (world box centres every 0.1 s from the next step), its heading that of its displacement from the step
    before (from ``position``, its present centre; the last heading, from ``heading`` on, while it moves
    under 1 cm), beside ``others``' moves; past the intent's end only ``others``'."""
    if intent is None or not len(intent):
        return others
    headings, h = [], heading
    for d in np.diff(np.concatenate([np.asarray(position, dtype=float)[None], intent]), axis=0):
        if np.hypot(*d) >= 0.01:
            h = float(np.arctan2(d[1], d[0]))
        headings.append(h)

    def moves(j: int, snap: Snapshot) -> dict[str, tuple[np.ndarray, float]]:
        out = {} if others is None else dict(others(j, snap))
        if j < len(intent) and sdv in snap.ids:
            out[sdv] = (intent[j], headings[j])
        return out

    return moves


def _intent(plan: np.ndarray | None, waypoint_dt: float, elapsed_s: float) -> np.ndarray | None:
    """The SDV's last plan ``[T, 2]`` (world, every ``waypoint_dt``) from ``elapsed_s`` after it was made on,
    every 0.1 s."""
    if plan is None:
        return None
    t_plan = np.arange(len(plan)) * waypoint_dt
    t = np.arange(elapsed_s + 0.1, t_plan[-1] + 1e-9, 0.1)
    return np.stack([np.interp(t, t_plan, plan[:, 0]), np.interp(t, t_plan, plan[:, 1])], -1)


@dataclass
class EpisodeStart:
    """A scenario's live simulation at its episodes' start (``START_STEP``): the last second of states and
    the SDV's route (``episode_route``). Every episode from it drives the simulation on: run each in a fork
    (``LiveSimulation.in_fork``) to start the next from the same state."""

    scenario: Scenario
    sim: LiveSimulation
    history: list[Snapshot]
    route: tuple[int, ...]


@contextmanager
def episode_start(scenario: Scenario, start: ScenarioStart, cfg: SumoConfig) -> Iterator[EpisodeStart]:
    """``scenario``'s simulation (from ``start`` with ``cfg``) run from step 0 to its episodes' start; SUMO
    is closed on leaving. Raises ``SumoError`` when the live simulation is not the scenario's."""
    with LiveSimulation(start.seed, cfg) as sim:
        history = [sim.run_to(start.first_step)]
        history += [sim.step() for _ in range(START_STEP)]
        check_start(scenario, history[-1], scenario.sdv_index, START_STEP)
        recorded = scenario.sdv_route or ()
        sdv = scenario.track_ids[scenario.sdv_index]
        yield EpisodeStart(scenario, sim, history, episode_route(recorded, sim.route_lanes(sdv, known=recorded)))


def run_episode(
    scenario: Scenario,
    start: ScenarioStart,
    cfg: SumoConfig,
    driver: Driver | None,
    config: EpisodeConfig = EpisodeConfig(),
    name: str = "",
) -> Episode:
    """One closed-loop episode from ``scenario`` (simulated from ``start`` with ``cfg``) with ``driver``
    driving its SDV (module docstring). Raises ``SumoError`` when the live simulation is not the scenario's."""
    with episode_start(scenario, start, cfg) as at:
        return drive_episode(at, driver, config, name)


def drive_episode(
    at: EpisodeStart, driver: Driver | None, config: EpisodeConfig = EpisodeConfig(), name: str = ""
) -> Episode:
    """The closed-loop episode from ``at`` with ``driver`` driving the SDV (module docstring); ``at.sim`` is
    left at the episode's end."""
    scenario, sim, history, route = at.scenario, at.sim, list(at.history), at.route
    per_replan = round(config.replan_s / sim.cfg.dt)
    steps = round(config.duration_s / sim.cfg.dt)
    sdv = scenario.track_ids[scenario.sdv_index]
    episode = Episode(
        scenario.scenario_id,
        name or ("expert" if driver is None else repr(driver)),
        config.reactive,
        sdv,
        route,
        sim.net,
        [history[-1]],
    )
    replay = None if config.reactive else _replay(scenario, sdv)
    poses = None
    logged_intent = scenario.positions[scenario.sdv_index, START_STEP + 1 :][
        scenario.valid[scenario.sdv_index, START_STEP + 1 :]
    ]
    for k in range(steps):
        if sdv not in history[-1].ids:
            break  # the route ended
        if k % per_replan == 0 and driver is not None:
            last = getattr(driver, "last_plan", None)
            intent = logged_intent if k == 0 else _intent(last, WAYPOINT_DT, config.replan_s)
            others = None
            if replay is not None:  # the others ahead as the recording has them (the privileged future)
                others = lambda j, snap, k=k: replay(START_STEP + k + 1 + j, set(snap.ids))  # noqa: E731
            ctx = DriverContext(history[-HISTORY_STEPS:], sdv, route, sim, k // per_replan, intent, config, others)
            poses = driver(ctx)
            if getattr(driver, "last_plan", None) is not None:
                episode.plans.append(driver.last_plan)
            if getattr(driver, "last_forecast", None) is not None:
                episode.forecasts.append(driver.last_forecast)
        moves = {} if poses is None else {sdv: (poses[k % per_replan, :2], float(poses[k % per_replan, 2]))}
        if replay is not None:
            moves.update(replay(START_STEP + k + 1, set(history[-1].ids)))
        snap = sim.step(moves)
        history.append(snap)
        episode.snapshots.append(snap)
    return episode


def episode_route(recorded: Sequence[int], planned: Sequence[int]) -> tuple[int, ...]:
    """The SDV's route in an episode: the lanes it drove in the recording (``Scenario.sdv_route``: its 6 s),
    then the rest of its SUMO route (``LiveSimulation.route_lanes``, read at the start, without the other
    lanes of the recorded lanes' edges). The recording's alone ran out within the 8 s, sooner for a planner
    faster than SUMO's driver, and past its end the reference line was a straight line along the SDV's
    heading: in a turn it drove off its lanes (the privileged floor, reactive, scenario 567 of the default
    data: FRONT after 6 s). With every lane of the recorded edges too, the reference line could take the
    other of two parallel left turns, into the lane beside the SDV's, and every row met the car standing
    there (scenario 227)."""
    seen = set(recorded)
    return tuple(recorded) + tuple(lane for lane in planned if lane not in seen)


def _replay(scenario: Scenario, sdv: str) -> Callable[[int, set[str]], dict[str, tuple[np.ndarray, float]]]:
    """Non-reactive mode: at scenario step ``t``, every other vehicle of the scenario still in the
    simulation is placed at its logged pose (pedestrians walk as SUMO has them)."""
    motor = [
        r
        for r, vid in enumerate(scenario.track_ids)
        if vid != sdv and scenario.actor_types[r] != ActorType.PEDESTRIAN  # persons are not vehicles
    ]

    def moves(t: int, live: set[str]) -> dict[str, tuple[np.ndarray, float]]:
        if t >= scenario.num_steps:
            return {}
        return {
            scenario.track_ids[r]: (scenario.positions[r, t], float(scenario.headings[r, t]))
            for r in motor
            if scenario.valid[r, t] and scenario.track_ids[r] in live
        }

    return moves
