"""Where scenarios come from: a source lists its items (scenario folders or simulator seeds) and loads one.

``ScenarioSource`` is plain, picklable data so worker processes can load items themselves. A directory scan
(``load_all``) reports a bad scenario (its error names the file) and skips it; the rest still load.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

from rl_prior.data.av2_forecasting import find_av2_forecasting, load_av2_forecasting
from rl_prior.data.av2_layout import SPLITS
from rl_prior.data.av2_sensor import find_av2_sensor_logs, load_av2_sensor_log
from rl_prior.data.scenario import Scenario
from rl_prior.data.sumo.config import SumoConfig
from rl_prior.data.sumo.generate import load_scenario
from rl_prior.data.womd.reader import find_womd, load_womd
from rl_prior.paths import av2_root, womd_root

log = logging.getLogger(__name__)
SOURCES = ("sumo", "av2_forecasting", "av2_sensor", "womd")


@dataclass(frozen=True)
class ScenarioSource:
    """A set of scenarios.

    Attributes:
        kind: ``"sumo"`` (the simulator, the default), ``"av2_forecasting"``, ``"av2_sensor"`` or ``"womd"``.
        root: AV2 data root (a full download ``train|val|test/<id>/`` or the samples), default ``av2_root()``;
            WOMD: a download (``training|validation|testing/`` shards), a folder of shards or one file,
            default ``womd_root()``.
        splits: AV2 forecasting splits / WOMD split folders (``train`` = ``training/`` ...) to read when
            ``root`` has them.
        num_scenarios: simulator: how many scenarios (numbers ``seed .. seed + num_scenarios - 1``).
        seed: simulator: the first scenario number.
        sumo: the simulator's configuration.
    """

    kind: str = "sumo"
    root: str | None = None
    splits: tuple[str, ...] = SPLITS
    num_scenarios: int = 200  # training's default too (``DataConfig.num_scenarios`` takes it from here)
    seed: int = 0
    sumo: SumoConfig = field(default_factory=SumoConfig)

    def __post_init__(self) -> None:
        if self.kind not in SOURCES:
            raise ValueError(f"ScenarioSource: unknown kind {self.kind!r}; known: {SOURCES}")

    def items(self) -> list[str | int]:
        """Scenario folders (as strings, sorted), WOMD records ``"<file>#<record>"`` or simulator numbers."""
        if self.kind == "sumo":
            return list(range(self.seed, self.seed + self.num_scenarios))
        if self.kind == "womd":
            return find_womd(womd_root(self.root), self.splits)
        root = av2_root(self.root)
        if self.kind == "av2_forecasting":
            return [str(p) for p in find_av2_forecasting(root, self.splits)]
        return [str(p) for p in find_av2_sensor_logs(root)]

    def load(self, item: str | int) -> Scenario:
        if self.kind == "sumo":
            return load_scenario(int(item), self.sumo)
        if self.kind == "av2_forecasting":
            return load_av2_forecasting(item)
        if self.kind == "womd":
            return load_womd(str(item))
        return load_av2_sensor_log(item)

    def describe(self) -> dict:
        """What identifies the scenarios (for the cache key): kind, settings and the item list."""
        d = asdict(self)
        if self.kind == "womd":  # records are named by their file's path under the root and their index
            d.pop("sumo")
            root = womd_root(self.root)
            d["root"] = str(root)
            d["items"] = [str(Path(i).relative_to(root)) if root.is_dir() else Path(i).name for i in self.items()]
        elif self.kind != "sumo":
            d.pop("sumo")
            d["root"] = str(av2_root(self.root))
            d["items"] = [Path(i).name for i in self.items()]
        return d


@dataclass
class ScanFailure:
    item: str
    error: str


def load_all(source: ScenarioSource) -> tuple[list[Scenario], list[ScanFailure]]:
    """Every scenario of ``source``; one that fails to load (``ValueError``: ``DataFormatError`` or
    ``MapFormatError``, naming the file) is logged, listed in the failures and skipped."""
    scenarios, failures = [], []
    for item, result in iter_scenarios(source):
        if isinstance(result, Scenario):
            scenarios.append(result)
        else:
            failures.append(ScanFailure(str(item), result))
    return scenarios, failures


def iter_scenarios(source: ScenarioSource) -> Iterator[tuple[str | int, Scenario | str]]:
    """``(item, scenario)`` for each item, or ``(item, error message)`` for one that failed (logged)."""
    for item in source.items():
        try:
            yield item, source.load(item)
        except ValueError as err:
            log.warning("skipping scenario %s: %s", item, err)
            yield item, f"{type(err).__name__}: {err}"
