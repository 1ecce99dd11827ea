"""Corruption sweep of a real AV2 forecasting parquet: zero ``--width`` bytes at every ``--stride``-th offset
and sort what the reader makes of each copy, printed as a table (issue 20, probe 1).

Each copy is read with ``rl_prior.data.av2_forecasting.read_tracks`` (the tracks and their plausibility
checks; the map is another file, left intact) and compared with the intact file:

- *refused*: the reader raised ``DataFormatError`` naming the file;
- *unchanged*: the same tracks, types, validity and values to the bit (the zeroed bytes were padding,
  statistics or the footer's slack);
- *silent wrong*: it loaded and something differs; the table gives the largest position, velocity and heading
  errors over the valid steps, how many copies are wrong by more than ``--tolerance`` (0.5 m, m/s or rad),
  and how many changed the track ids, types or validity (the structure).

``--calibrate`` prints instead what the plausibility tolerances of ``rl_prior.data.validation`` are measured
against: per sample file and actor type, the largest value of each checked quantity on the intact real files.

    PYTHONPATH=. python benchmarks/corruption_sweep.py [--scenario 0a0a2bb7-...] [--stride 64] [--width 64]
    PYTHONPATH=. python benchmarks/corruption_sweep.py --calibrate
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from rl_prior.data import find_av2_forecasting, find_av2_sensor_logs, load_av2_forecasting, load_av2_sensor_log
from rl_prior.data.av2_forecasting import ForecastingTracks, read_tracks, scenario_files
from rl_prior.data.scenario import ActorType, DataFormatError, Scenario
from rl_prior.data.validation import plausibility_measures
from rl_prior.paths import av2_root

# what refused a copy, told by its message (the first match; the last takes the rest)
REFUSALS = {
    "the parquet decoder or the table's layout": (
        "unreadable",
        "missing columns",
        "not constant",
        "timesteps",
        "two rows",
        "no SDV",
        "object_type",
        "non-finite",
        "no track rows",
    ),
    "the decoding-artifact checks": (
        "repeated exactly",
        "exactly one component",
        "subnormal",
        "unprintable",
        "not the file",
    ),
    "the physical checks (check_tracks)": (),
}
TRAIN_SAMPLE = "0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca"  # the probe: 97,426 bytes, 1,522 offsets at 64


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def compare(ref: ForecastingTracks, got: ForecastingTracks) -> dict[str, float] | None:
    """None when ``got`` is ``ref`` to the bit, else its largest errors (``inf`` where the structure differs)."""
    same_structure = (
        got.track_ids == ref.track_ids
        and got.valid.shape == ref.valid.shape
        and (got.valid == ref.valid).all()
        and (got.actor_types == ref.actor_types).all()
    )
    if not same_structure:
        return {"position": np.inf, "velocity": np.inf, "heading": np.inf, "structure": 1.0}
    m = ref.valid
    err = {
        "position": float(np.linalg.norm(got.positions - ref.positions, axis=-1)[m].max(initial=0)),
        "velocity": float(np.linalg.norm(got.velocities - ref.velocities, axis=-1)[m].max(initial=0)),
        "heading": float(np.abs(_wrap(got.headings - ref.headings))[m].max(initial=0)),
        "structure": 0.0,
    }
    meta = (got.scenario_id, got.city, got.focal_track_id) != (ref.scenario_id, ref.city, ref.focal_track_id)
    if max(err.values()) == 0 and not meta:
        return None
    return err | {"structure": float(meta)}


def sweep(parquet: Path, stride: int, width: int, tolerance: float) -> list[tuple[str, str]]:
    ref = read_tracks(parquet)
    intact = parquet.read_bytes()
    counts = {"refused": 0, "unchanged": 0, "wrong": 0, "other": 0}
    refused_by = dict.fromkeys(REFUSALS, 0)
    worst = {"position": 0.0, "velocity": 0.0, "heading": 0.0}
    above = {"position": [], "velocity": [], "heading": []}
    structure = 0
    first_other = ""
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / parquet.name
        for offset in range(0, len(intact), stride):
            copy.write_bytes(intact[:offset] + bytes(min(width, len(intact) - offset)) + intact[offset + width :])
            try:
                got = read_tracks(copy)
            except DataFormatError as err:
                counts["refused"] += 1
                assert str(copy) in str(err), err
                refused_by[
                    next(k for k, marks in REFUSALS.items() if not marks or any(m in str(err) for m in marks))
                ] += 1
                continue
            except Exception as err:  # a reader bug, not a refusal: counted apart
                counts["other"] += 1
                first_other = first_other or f"offset {offset}: {type(err).__name__}: {err}"
                continue
            err = compare(ref, got)
            if err is None:
                counts["unchanged"] += 1
                continue
            counts["wrong"] += 1
            structure += int(err["structure"])
            for k in worst:
                if np.isfinite(err[k]):
                    worst[k] = max(worst[k], err[k])
                if err[k] > tolerance:
                    above[k].append(offset)
    seconds = time.perf_counter() - start
    n = sum(counts.values())
    wrong_above = sorted({o for v in above.values() for o in v})
    rows = [
        ("file", f"{parquet.name} ({len(intact):,} bytes)"),
        ("copies (offsets 0, stride, ...)", f"{n:,} ({width} bytes zeroed, stride {stride})"),
        ("refused (DataFormatError naming the file)", f"{counts['refused']:,}"),
        *((f"  by {k}", f"{v:,}") for k, v in refused_by.items()),
        ("unchanged (bit-identical tracks)", f"{counts['unchanged']:,}"),
        ("silent wrong", f"{counts['wrong']:,}"),
        (f"  of which wrong by > {tolerance:g} m, m/s or rad", f"{len(wrong_above):,} (offsets {wrong_above[:8]})"),
        ("  of which track ids / types / validity / ids changed", f"{structure:,}"),
        ("  max position error (m)", f"{worst['position']:.3g} ({len(above['position'])} > {tolerance:g})"),
        ("  max velocity error (m/s)", f"{worst['velocity']:.3g} ({len(above['velocity'])} > {tolerance:g})"),
        ("  max heading error (rad)", f"{worst['heading']:.3g} ({len(above['heading'])} > {tolerance:g})"),
        ("other exceptions (reader bugs)", f"{counts['other']:,} {first_other}"),
        ("seconds", f"{seconds:.1f}"),
    ]
    return rows


def calibrate(root: Path) -> list[tuple[str, ...]]:
    """Per file and actor type, the largest value of each quantity ``plausibility_measures`` checks."""
    scenarios: list[Scenario] = [load_av2_forecasting(d) for d in find_av2_forecasting(root)]
    scenarios += [load_av2_sensor_log(d) for d in find_av2_sensor_logs(root)]
    rows = []
    for s in scenarios:
        logged = s.source == "av2_forecasting"
        measures = plausibility_measures(s.positions, s.headings, s.valid, s.dt, s.velocities if logged else None)
        for t in ActorType:
            of = s.actor_types == t
            if not of.any():
                continue
            row = [s.scenario_id[:8], s.source.removeprefix("av2_"), t.name.lower(), str(int(of.sum()))]
            for values in measures.values():
                v = values[of]
                row.append(f"{v[np.isfinite(v)].max():.3g}" if np.isfinite(v).any() else "-")
            rows.append(tuple(row))
    return [("file", "source", "type", "tracks", *plausibility_measures_names()), *rows]


def plausibility_measures_names() -> list[str]:
    z = np.zeros((1, 3, 2))
    return list(plausibility_measures(z, z[..., 0], np.ones((1, 3), bool), 0.1, z))


def _table(rows: list[tuple[str, ...]]) -> str:
    header, *body = rows
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in body])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--root", default=None, help="AV2 samples (default: $RL_PRIOR_DATA_ROOT or ../shared/data/av2)")
    p.add_argument("--scenario", default=TRAIN_SAMPLE, help="forecasting scenario id to corrupt")
    p.add_argument("--stride", type=int, default=64, help="bytes between corrupted offsets (64: the whole file)")
    p.add_argument("--width", type=int, default=64, help="bytes zeroed per copy")
    p.add_argument("--tolerance", type=float, default=0.5, help="an error above this is counted apart")
    p.add_argument("--calibrate", action="store_true", help="print the real files' maxima instead")
    args = p.parse_args()
    root = av2_root(args.root)
    if args.calibrate:
        print(_table(calibrate(root)))
        return
    src = next(d for d in find_av2_forecasting(root) if d.name == args.scenario)
    with tempfile.TemporaryDirectory() as tmp:  # a private copy: the shared samples are read-only
        parquet = Path(tmp) / scenario_files(src)[0].name
        shutil.copyfile(scenario_files(src)[0], parquet)
        rows = sweep(parquet, args.stride, args.width, args.tolerance)
    print(_table([("measure", "value"), *rows]))


if __name__ == "__main__":
    main()
