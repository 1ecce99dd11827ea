"""The forecasting results table: rows = models/configs, columns as in the paper's Table 1, plus extras.

Table 1's columns are final lane error (%), meanADE (m) and minADE (m), each for straight / left / right;
the extras are the point forecast's ADE by action, then minFDE, NLL and route precision/recall over all
moving actors, and the actor count. Cells read ``ForecastMetrics.compute()`` results; an empty cell
(count 0) prints as ``NaN (n=0)``.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from rl_prior.actions import MOVING_ACTIONS

Result = Mapping[str, float | int]
"""One row's metrics: a ``ForecastMetrics.compute()`` dict."""


@dataclass(frozen=True)
class Column:
    """One table column: ``metric`` in ``cell`` (see ``rl_prior.metrics.forecasting``), times ``scale``."""

    header: str
    metric: str
    cell: str
    scale: float = 1.0
    decimals: int = 2

    @property
    def key(self) -> str:
        return f"{self.metric}/{self.cell}"

    def value(self, result: Result) -> tuple[float, int]:
        """``(scaled value or NaN, count)``; a result without the count key is not a metrics result."""
        count_key = f"count/{self.key}"
        if count_key not in result:
            raise KeyError(f"results table: the row has no {count_key!r} (not a ForecastMetrics.compute() result?)")
        count = int(result[count_key])
        return (float(result[self.key]) * self.scale if count else math.nan), count


def _by_action(title: str, metric: str, scale: float = 1.0) -> tuple[Column, ...]:
    return tuple(Column(f"{title} {a.label}", metric, a.label, scale) for a in MOVING_ACTIONS)


TABLE1_COLUMNS: tuple[Column, ...] = (
    *_by_action("FLE (%)", "fle", 100.0),
    *_by_action("meanADE (m)", "mean_ade"),
    *_by_action("minADE (m)", "min_ade"),
)
"""The paper's Table 1: final lane error, meanADE, minADE by ground-truth action."""

POINT_COLUMNS: tuple[Column, ...] = _by_action("pointADE (m)", "point_ade")
"""The point forecast's ADE (the most likely mode's mean) by action: the issue's precision target."""

EXTRA_COLUMNS: tuple[Column, ...] = (
    Column("minFDE (m) all", "min_fde", "all"),
    Column("NLL (nats/waypoint) all", "nll_waypoint", "all"),
    Column("NLL (nats/trajectory) all", "nll_trajectory", "all"),
    Column("route precision (%) all", "route_precision", "all", 100.0, 1),
    Column("route recall (%) all", "route_recall", "all", 100.0, 1),
)
"""Beyond Table 1, over all moving actors."""

DEFAULT_COLUMNS: tuple[Column, ...] = TABLE1_COLUMNS + POINT_COLUMNS + EXTRA_COLUMNS


def _rows(rows: Mapping[str, Result] | Sequence[tuple[str, Result]]) -> list[tuple[str, Result]]:
    items = list(rows.items()) if isinstance(rows, Mapping) else list(rows)
    if not items:
        raise ValueError("results table: no rows")
    return items


def format_table(
    rows: Mapping[str, Result] | Sequence[tuple[str, Result]], columns: Sequence[Column] = DEFAULT_COLUMNS
) -> str:
    """Markdown table, one row per model/config (in order), plus an ``actors`` column (moving actors evaluated)."""
    header = ["model", *(c.header for c in columns), "actors"]
    lines = ["| " + " | ".join(header) + " |", "| --- |" + " ---: |" * (len(header) - 1)]
    for name, result in _rows(rows):
        cells = [name]
        for column in columns:
            value, count = column.value(result)
            cells.append(f"{value:.{column.decimals}f}" if count else "NaN (n=0)")
        cells.append(str(int(result["count/mean_ade/all"])))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_table(
    rows: Mapping[str, Result] | Sequence[tuple[str, Result]],
    path_stem: str | Path,
    columns: Sequence[Column] = DEFAULT_COLUMNS,
) -> tuple[Path, Path]:
    """Write ``<path_stem>.md`` (``format_table``) and ``<path_stem>.csv``; returns both paths.

    The CSV has, per column, the scaled value at full precision (``nan`` when empty) and its count
    (``"<header> n"``), so an empty cell is always next to its count of 0.
    """
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    items = _rows(rows)
    md_path, csv_path = stem.with_name(stem.name + ".md"), stem.with_name(stem.name + ".csv")
    md_path.write_text(format_table(items, columns))
    with csv_path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["model", *(h for c in columns for h in (c.header, f"{c.header} n"))])
        for name, result in items:
            cells: list[str | float | int] = [name]
            for column in columns:
                value, count = column.value(result)
                cells += [repr(value) if count else "nan", count]
            writer.writerow(cells)
    return md_path, csv_path
