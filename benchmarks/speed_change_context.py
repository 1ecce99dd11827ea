"""When fast vehicles change speed, per source: the signed 5 s speed change of moving vehicles at >= 9 m/s by
their context at the present (``rl_prior.data.speed_context``: straight or not, the distance to the next
junction, a red light ahead, the leader), mean +- s.e. and counts, sources side by side.

    python benchmarks/speed_change_context.py                       # SUMO held-out, AV2 sensor logs, AV2 forecasting
    python benchmarks/speed_change_context.py --source sumo --source av2_sensor --sumo-scenarios 120

The sources load as ``benchmarks/traffic_stats.py`` loads them (SUMO: the default training config's held-out
scenarios; AV2: every scenario under ``--root``). Where SUMO's fast vehicles brake and real ones do not, in
the same context, the simulator's drivers are the difference, not the layout.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))  # the sibling script (torchrl installs a package "benchmarks")
from traffic_stats import load  # noqa: E402

from rl_prior.data.sources import SOURCES  # noqa: E402
from rl_prior.data.speed_context import SpeedChangeContexts, context_masks, speed_change_contexts  # noqa: E402


def cell(change: np.ndarray) -> str:
    """``mean +- s.e. (n)`` of signed speed changes, m/s; ``- (0)`` when none."""
    n = len(change)
    if n == 0:
        return "- (0)"
    se = change.std(ddof=1) / math.sqrt(n) if n > 1 else float("nan")
    return f"{change.mean():+.2f} +- {se:.2f} ({n})"


def context_table(contexts: dict[str, SpeedChangeContexts]) -> list[str]:
    """Markdown: a row per context of ``context_masks``, a column per source."""
    names = list(contexts)
    masks = {k: context_masks(c) for k, c in contexts.items()}
    lines = [
        "| context (>= 9 m/s, moving) | " + " | ".join(names) + " |",
        "| --- |" + " ---: |" * len(names),
    ]
    for ctx in masks[names[0]]:
        lines.append(f"| {ctx} | " + " | ".join(cell(contexts[k].change[masks[k][ctx]]) for k in names) + " |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", action="append", choices=sorted(SOURCES), help="repeatable")
    parser.add_argument("--root", help="AV2 / WOMD data root (default: the source's)")
    parser.add_argument("--sumo-scenarios", type=int, help="SUMO: scenarios 0..N-1 instead of the held-out split")
    parser.add_argument("--min-speed", type=float, default=9.0, help="m/s")
    parser.add_argument("--range", type=float, default=60.0, help="red light and leader search, m")
    args = parser.parse_args()
    kinds = args.source or ["sumo", "av2_sensor", "av2_forecasting"]
    contexts = {}
    for kind in kinds:
        t0 = time.perf_counter()
        scenes, what, failed = load(kind, args.root, args.sumo_scenarios)
        contexts[kind] = speed_change_contexts(scenes, min_speed_mps=args.min_speed, range_m=args.range)
        skipped = f", {failed} failed to load (skipped)" if failed else ""
        print(f"{kind}: {what}{skipped}; {len(contexts[kind].change)} actor-samples ({time.perf_counter() - t0:.0f} s)")
    print(f"\nSigned speed change s(t0 + 5 s) - s(t0), m/s, mean +- s.e. (n); red and leader within {args.range:g} m\n")
    print("\n".join(context_table(contexts)))


if __name__ == "__main__":
    main()
