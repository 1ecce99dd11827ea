"""Two closed-loop evidence logs side by side on the scenarios both finished (issue 22): a change to the
episode code (``closed_loop.CLOSED_LOOP_VERSION``) read row by row on the same starts.

For each row and progress weight both logs drove (the trained runs, the baselines, the references), on the
(mode, scenario) pairs where both logs hold that row: episodes, at-fault collisions (all, and with vehicles:
counts and rate), and mean progress, before and after, and the paired change of the at-fault rate with its
standard error over the episodes. Reads ``OUT/episodes*.jsonl`` of each (``closed_loop_evidence.py``).

    python benchmarks/closed_loop_compare.py runs/closed-loop-evidence-reactive runs/closed-loop-v2
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))  # the sibling script (torchrl installs a package "benchmarks")
from closed_loop_evidence import EpisodeLog  # noqa: E402

Key = tuple[str, float | None]


def episodes(out: Path) -> dict[Key, dict[tuple[str, int], dict]]:
    """(row, weight) -> (mode, scenario) -> metrics, from every ``episodes*.jsonl`` under ``out``, read as the
    evidence script reads them (``EpisodeLog``: whole lines up to a torn one, markers and skips apart)."""
    files = sorted(out.glob("episodes*.jsonl"))
    if not files:
        raise SystemExit(f"closed_loop_compare: no episodes*.jsonl under {out}")
    rows: dict[Key, dict[tuple[str, int], dict]] = defaultdict(dict)
    for where, done in EpisodeLog(None, files).done.items():
        for key, metrics in done.items():
            rows[key][where] = metrics
    return rows


def paired_change(a: list[float], b: list[float]) -> tuple[float, float]:
    """Mean of ``b - a`` over the pairs, in points (x100), and its standard error."""
    d = [100.0 * (y - x) for x, y in zip(a, b, strict=True)]
    n = len(d)
    mean = sum(d) / n
    var = sum((x - mean) ** 2 for x in d) / (n - 1) if n > 1 else 0.0
    return mean, math.sqrt(var / n)


def compare(before: Path, after: Path) -> list[dict]:
    a, b = episodes(before), episodes(after)
    table = []
    for key in sorted(set(a) & set(b), key=lambda k: (k[0], -1.0 if k[1] is None else k[1])):
        common = sorted(set(a[key]) & set(b[key]))
        if not common:
            continue
        row = {"row": key[0], "weight": key[1], "episodes": len(common)}
        for name, log in (("before", a[key]), ("after", b[key])):
            for metric in ("at_fault_collision", "at_fault_vehicle_collision"):
                row[f"{metric} {name}"] = int(sum(log[c][metric] for c in common))
            row[f"progress {name}"] = sum(log[c]["progress"] for c in common) / len(common)
        row["change"] = paired_change(
            [a[key][c]["at_fault_collision"] for c in common], [b[key][c]["at_fault_collision"] for c in common]
        )
        table.append(row)
    return table


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path, help="an evidence --out")
    parser.add_argument("after", type=Path, help="another evidence --out")
    args = parser.parse_args(argv)
    table = compare(args.before, args.after)
    if not table:
        raise SystemExit("closed_loop_compare: the two logs share no row on any scenario")
    print(f"{args.before} -> {args.after}, on the scenarios both finished (per row)\n")
    print("| row | weight | episodes | at fault before -> after (vehicles) | change, points +- s.e. | progress m |")
    print("| --- | ---: | ---: | --- | ---: | --- |")
    for r in table:
        n = r["episodes"]
        fault = (
            f"{r['at_fault_collision before']} ({r['at_fault_vehicle_collision before']}) -> "
            f"{r['at_fault_collision after']} ({r['at_fault_vehicle_collision after']}) of {n}"
        )
        change, se = r["change"]
        weight = "-" if r["weight"] is None else f"{r['weight']:g}"
        print(
            f"| {r['row']} | {weight} | {n} | {fault} | {change:+.2f} +- {se:.2f} | "
            f"{r['progress before']:.1f} -> {r['progress after']:.1f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
