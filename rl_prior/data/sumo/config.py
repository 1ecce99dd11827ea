"""What the SUMO source generates: network, demand, violators, recording. Part of the sample-cache key."""

from __future__ import annotations

from dataclasses import dataclass, replace

from rl_prior.data.sumo.networks import DEFAULT_LAYOUTS, NETWORK_VERSION

LAYOUT_MIN_GAP = 2.0  # m, the standstill gap every vehicle type had before ``DriverConfig`` (SUMO's: 2.5)
CAR_FOLLOW_MODELS: tuple[str, ...] = ("Krauss", "KraussPS", "IDM", "EIDM", "ACC", "W99", "Wiedemann")
"""SUMO car-following models a ``DriverConfig`` may name (SUMO's ``carFollowModel``; its default is Krauss)."""


@dataclass(frozen=True)
class DriverConfig:
    """How the motor vehicles (cars, trucks, buses; not cyclists) drive: SUMO vType attributes.

    None leaves an attribute unwritten, so SUMO's default for the vehicle class applies (a passenger car:
    speedFactor 1, speedDev 0.1, accel 2.6 m/s^2, decel 4.5 m/s^2, sigma 0.5, tau 1 s, Krauss); the
    defaults here are the simulations before these fields existed, bit for bit. A value set applies to every
    motor vehicle kind alike.
    """

    speed_factor: float | None = None  # mean desired speed over the lane's limit (SUMO ``speedFactor``)
    speed_dev: float | None = None  # its standard deviation across vehicles (``speedDev``)
    accel: float | None = None  # m/s^2, maximum acceleration
    decel: float | None = None  # m/s^2, comfortable deceleration
    sigma: float | None = None  # driver imperfection in [0, 1] (Krauss-family dawdling)
    tau: float | None = None  # s, desired time headway
    min_gap: float = LAYOUT_MIN_GAP  # m, standstill gap to the leader (always written)
    car_follow_model: str | None = None  # one of ``CAR_FOLLOW_MODELS``; None: SUMO's default (Krauss)

    def __post_init__(self) -> None:
        for name in ("speed_factor", "accel", "decel", "tau"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ValueError(f"DriverConfig.{name} must be positive or None, got {value}")
        if self.speed_dev is not None and not 0 <= self.speed_dev <= 1:
            raise ValueError(f"DriverConfig.speed_dev must be in [0, 1] or None, got {self.speed_dev}")
        if self.sigma is not None and not 0 <= self.sigma <= 1:
            raise ValueError(f"DriverConfig.sigma must be in [0, 1] or None, got {self.sigma}")
        if not self.min_gap >= 0:
            raise ValueError(f"DriverConfig.min_gap must be >= 0, got {self.min_gap}")
        if self.car_follow_model is not None and self.car_follow_model not in CAR_FOLLOW_MODELS:
            raise ValueError(
                f"DriverConfig.car_follow_model must be one of {CAR_FOLLOW_MODELS} or None, got "
                f"{self.car_follow_model!r}"
            )

    def vtype_attributes(self) -> dict[str, str]:
        """The SUMO vType attributes of the values set (``min_gap`` always)."""
        names = {
            "speed_factor": "speedFactor",
            "speed_dev": "speedDev",
            "accel": "accel",
            "decel": "decel",
            "sigma": "sigma",
            "tau": "tau",
            "min_gap": "minGap",
            "car_follow_model": "carFollowModel",
        }
        return {sumo: str(getattr(self, name)) for name, sumo in names.items() if getattr(self, name) is not None}


# the pick of ``benchmarks/calibrate_sumo.py`` at its defaults (fit to the AV2 sensor logs; BENCHMARKS.md, issue
# 18 item 3): Krauss drivers dawdling less (sigma 0.27) with gentler acceleration and braking and longer headways,
# greens 1.9x as long, three-quarters of the demand and fewer turns. The default source takes all of it but the
# turns (``SumoConfig.calibrated_drivers``)
CALIBRATED_DRIVER = DriverConfig(
    speed_factor=0.97,
    speed_dev=0.148,
    accel=1.252,
    decel=3.056,
    sigma=0.272,
    tau=2.075,
    min_gap=1.844,
    car_follow_model="Krauss",
)
CALIBRATED_ENTRY_RATE = 0.155  # vehicles per second per entry road
CALIBRATED_GREEN_SCALE = 1.929
CALIBRATED_TURNS = (0.226, 0.051)  # left, right: the fit's, too few right-turners for per-action evidence


@dataclass(frozen=True)
class SumoConfig:
    """One simulation per seed on ``layouts[seed % len(layouts)]`` (or ``network_files``), cut into scenarios.

    The defaults are the source calibrated against real logs with turns enough for per-action evidence
    (``calibrated_drivers``: the fitted drivers, signal timing and density, 45 % left and 45 % right turns);
    ``uncalibrated`` and ``calibrated`` are the others of ``NAMED_CONFIGS``.

    Every scenario has ``scenario_s`` at ``dt`` (the AV2 length: 1 s of history before the first prediction
    time, 5 s after the last), taken every ``scenario_stride_s`` after ``warmup_s``; each window yields
    ``sdvs_per_window`` scenarios around different SDVs (None: one per junction of the network, a node with
    3+ roads), each actor in the one of its nearest SDV (within ``crop_radius_m``), so no actor is in two
    scenarios; with the stride equal to the window no actor-step is either.
    """

    layouts: tuple[str, ...] = DEFAULT_LAYOUTS
    network_files: tuple[str, ...] = ()  # user networks (.net.xml, e.g. from ``import_osm``): replace layouts
    network_version: int = NETWORK_VERSION
    dt: float = 0.1  # s, simulation and recording step (the AV2 rate)
    # s, how often each driver decides (SUMO's action step: speed and lane-change decisions, held in between;
    # positions still move every ``dt``): a reaction interval, still below a human's ~1 s; a multiple of dt,
    # None: every dt. 0.2 for the simulation's speed: see BENCHMARKS.md, "Data: the SUMO default and AV2"
    action_step_s: float | None = 0.2
    warmup_s: float = 60.0  # simulated before the first scenario, so the network fills
    scenario_s: float = 11.0  # recorded per scenario (110 steps)
    scenario_stride_s: float = 11.0  # between scenario starts (no overlap in time)
    scenarios_per_simulation: int = 20  # windows per simulation
    # scenarios per window, around SDVs at different junctions; None: one per junction (6 on grid3x2, 4 on
    # grid2x2). A network with junctions few vehicles cross (an OSM import) may want a number.
    sdvs_per_window: int | None = None
    crop_radius_m: float = 60.0  # actors farther from every SDV are left out
    # demand
    entry_rate: float = CALIBRATED_ENTRY_RATE  # vehicles per second per entry road (Poisson; uncalibrated 0.2)
    # on a user network (network_files): vehicles per second per km of lane cars may use, shared among its entry
    # roads (a city has hundreds of entry roads: a rate per road would flood it); 0.28 is the layouts' mean at the
    # uncalibrated 0.2 per road (entry_rate over their motor-lane km). None: entry_rate per entry road there too.
    # The layouts keep entry_rate
    entry_rate_per_lane_km: float | None = 0.28
    driver: DriverConfig = CALIBRATED_DRIVER  # how the motor vehicles drive (SUMO vTypes; frozen, so shared)
    # every signal's green phases last this many times as long as the layout's (yellow and red clearance kept)
    green_scale: float = CALIBRATED_GREEN_SCALE
    turn_left: float = 0.45  # share of left turns at each junction where one is possible
    turn_right: float = 0.45  # share of right turns
    max_route_edges: int = 14
    car_share: float = 0.84  # vehicle mix (normalised): passenger cars, trucks, buses, cyclists
    truck_share: float = 0.07
    bus_share: float = 0.05
    bicycle_share: float = 0.04
    # pedestrians: persons per second per junction (a node with 3+ roads), each walking from a random sidewalk
    # to another over SUMO's crossings (neighbours in the samples, never predicted); > 0 builds the layouts
    # with sidewalks and crossings, 0 without (a user network needs sidewalks of its own). Pedestrians per
    # scenario and their cost in simulation speed: see BENCHMARKS.md, "Data: the SUMO default and AV2"
    pedestrian_rate: float = 0.01
    red_light_runner_fraction: float = 0.05  # motor vehicles that drive through red lights
    solid_line_crosser_fraction: float = 0.05  # motor vehicles that change lanes across solid lines

    def __post_init__(self) -> None:
        for name in ("layouts", "network_files"):  # Hydra hands lists (or one string); a frozen config keeps tuples
            value = getattr(self, name)
            object.__setattr__(self, name, (value,) if isinstance(value, str) else tuple(value))
        for name in ("turn_left", "turn_right", "red_light_runner_fraction", "solid_line_crosser_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"SumoConfig.{name} must be in [0, 1], got {getattr(self, name)}")
        steps = None if self.action_step_s is None else self.action_step_s / self.dt
        if steps is not None and not (round(steps) >= 1 and abs(steps - round(steps)) < 1e-6):
            raise ValueError(f"SumoConfig.action_step_s must be a positive multiple of dt, got {self.action_step_s}")
        for name in ("entry_rate", "green_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SumoConfig.{name} must be positive, got {getattr(self, name)}")
        if not self.pedestrian_rate >= 0:
            raise ValueError(f"SumoConfig.pedestrian_rate must be >= 0, got {self.pedestrian_rate}")
        if self.entry_rate_per_lane_km is not None and not self.entry_rate_per_lane_km > 0:
            raise ValueError(
                f"SumoConfig.entry_rate_per_lane_km must be > 0 or None, got {self.entry_rate_per_lane_km}"
            )
        if self.sdvs_per_window is not None and self.sdvs_per_window < 1:
            raise ValueError(f"SumoConfig.sdvs_per_window must be >= 1 or None, got {self.sdvs_per_window}")
        if self.turn_left + self.turn_right > 1.0:
            raise ValueError(f"SumoConfig: turn_left + turn_right = {self.turn_left + self.turn_right} > 1")
        if not (self.layouts or self.network_files):
            raise ValueError("SumoConfig: no layouts and no network files")

    @property
    def networks(self) -> tuple[str, ...]:
        return tuple(self.network_files) or tuple(self.layouts)

    @classmethod
    def uncalibrated(cls, **overrides: object) -> SumoConfig:
        """The source before its calibration (issue 18; the default until it): SUMO's default drivers (Krauss,
        sigma 0.5, ...) with the layouts' 2 m gap, the layouts' signal timing, 0.2 vehicles/s per entry road,
        45 % left and 45 % right turns; ``overrides``: any other field."""
        driver = DriverConfig(None, None, None, None, None, None, LAYOUT_MIN_GAP, None)
        base = cls(driver=driver, entry_rate=0.2, green_scale=1.0, turn_left=0.45, turn_right=0.45)
        return replace(base, **overrides)

    @classmethod
    def calibrated(cls, **overrides: object) -> SumoConfig:
        """Drivers, signal timing, demand and turn shares fitted to the AV2 sensor logs by
        ``benchmarks/calibrate_sumo.py`` (BENCHMARKS.md, issue 18 item 3); ``overrides``: any other field."""
        left, right = CALIBRATED_TURNS
        return replace(cls(turn_left=left, turn_right=right), **overrides)

    @classmethod
    def calibrated_drivers(cls, **overrides: object) -> SumoConfig:
        """The default: ``calibrated`` with 45 % left and 45 % right turns, turns enough for per-action evidence
        (the fitted 23 % / 5 % leave under 100 right-turners in a held-out split); ``overrides``: any other
        field. BENCHMARKS.md, the real-data table."""
        return cls(**overrides)


NAMED_CONFIGS: dict[str, SumoConfig] = {
    "uncalibrated": SumoConfig.uncalibrated(),
    "calibrated": SumoConfig.calibrated(),
    "calibrated_drivers": SumoConfig.calibrated_drivers(),
}
"""The SUMO sources by name (Hydra: ``data/sumo=<name>``)."""
