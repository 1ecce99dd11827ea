"""Corruption sweep of a real AV2 file: zero ``--width`` bytes at every ``--stride``-th offset and sort what
the reader makes of each copy, printed as a table (issue 20, probes 1 and 4).

``--target forecasting`` (the default) corrupts a scenario's parquet and reads it with
``rl_prior.data.av2_forecasting.read_tracks`` (the tracks and their checks; the map is another file, left
intact); ``--target sensor`` corrupts a sensor log's annotations feather and reads the log with
``load_av2_sensor_log``. Each sensor-log copy (each copy with ``--isolate``) is read in a forked child, so a
reader that kills its process (the C++ abort of probe 4) is counted instead of ending the sweep; forecasting
copies are read in this process (no parquet copy ever crashed it; forking costs ~0.1 s a copy). Each result
is compared with the intact file's:

- *refused*: the reader raised ``DataFormatError`` naming the file (told apart by which check refused it);
- *unchanged*: the same tracks, types, validity and values to the bit (the zeroed bytes were padding,
  statistics or slack);
- *silent wrong*: it loaded and something differs; the table gives the largest position, velocity and heading
  errors over the valid steps, how many copies are wrong by more than ``--tolerance`` (0.5 m, m/s or rad),
  and how many changed the track ids, types, validity or the scenario's ids (the structure);
- *process died*, *other exception*: a reader crash or bug.

``--calibrate`` prints instead what the tolerances of ``rl_prior.data.validation`` are measured against: per
sample file and actor type, the largest value of each checked quantity on the intact real files.

    PYTHONPATH=. python benchmarks/corruption_sweep.py [--scenario 0a0a2bb7-...] [--stride 64] [--width 64]
    PYTHONPATH=. python benchmarks/corruption_sweep.py --target sensor --stride 2048   # 314 offsets
    PYTHONPATH=. python benchmarks/corruption_sweep.py --calibrate
"""

from __future__ import annotations

import argparse
import shutil
import signal
import tempfile
import time
from collections.abc import Callable
from multiprocessing import get_context
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from rl_prior.data import find_av2_forecasting, find_av2_sensor_logs, load_av2_forecasting, load_av2_sensor_log
from rl_prior.data.av2_forecasting import read_tracks, scenario_files
from rl_prior.data.av2_sensor import ANNOTATION_FILES
from rl_prior.data.scenario import ActorType, DataFormatError, Scenario
from rl_prior.data.validation import plausibility_measures
from rl_prior.paths import av2_root

TRAIN_SAMPLE = "0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca"  # the probe 1: 97,426 bytes, 1,522 offsets at 64
SENSOR_LOG = "adcf7d18-0510-35b0-a2fa-b4cea13a6d76"  # probe 4: its annotations.feather, 314 offsets at 2048
# what refused a copy, told by its message (the first match; the last takes the rest)
REFUSALS = {
    "the decoder or the table's layout": (
        "unreadable",
        "damaged feather",
        "missing columns",
        "not constant",
        "timesteps",
        "two rows",
        "two cuboids",
        "no SDV",
        "object_type",
        "non-finite",
        "no track rows",
        "no rows",
        "not on a",
        "no ego pose",
        "unknown categories",
        "box size",
    ),
    "the decoding-artifact checks": (
        "repeated exactly",
        "exactly one component",
        "subnormal",
        "unprintable",
        "not a UUID",
        "not the file",
        "focal track",
        "quaternion norm",
    ),
    "the physical checks (check_tracks)": (),
}
ERRORS = ("position", "velocity", "heading")


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def compare(ref: Any, got: Any) -> dict[str, float] | None:
    """None when ``got`` is ``ref`` to the bit, else its largest errors and whether the structure differs
    (tracks of a ``ForecastingTracks`` or a ``Scenario``; errors ``inf`` where the tracks differ)."""
    same = (
        got.track_ids == ref.track_ids
        and got.valid.shape == ref.valid.shape
        and (got.valid == ref.valid).all()
        and (got.actor_types == ref.actor_types).all()
    )
    if not same:
        return dict.fromkeys(ERRORS, np.inf) | {"structure": 1.0}
    m = ref.valid
    err = {
        "position": float(np.linalg.norm(got.positions - ref.positions, axis=-1)[m].max(initial=0)),
        "velocity": float(np.linalg.norm(got.velocities - ref.velocities, axis=-1)[m].max(initial=0)),
        "heading": float(np.abs(_wrap(got.headings - ref.headings))[m].max(initial=0)),
    }
    ids = [n for n in ("scenario_id", "city", "focal_track_id") if hasattr(ref, n)]
    changed = any(getattr(got, n) != getattr(ref, n) for n in ids)
    if hasattr(ref, "box_sizes"):
        err["position"] = max(err["position"], float(np.abs(got.box_sizes - ref.box_sizes).max()))
    if max(err.values()) == 0 and not changed:
        return None
    return err | {"structure": float(changed)}


def _child(conn: Connection, load: Callable[[Path], Any], target: Path, ref: Any) -> None:
    conn.send(_read_here(load, target, ref))


def _read_in_child(load: Callable[[Path], Any], target: Path, ref: Any) -> tuple[str, Any]:
    """What ``load(target)`` gives, in a forked child: a reader that kills its process is ``("died", ...)``."""
    ctx = get_context("fork")
    receiver, sender = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(sender, load, target, ref))
    proc.start()
    sender.close()
    try:
        out = receiver.recv()
    except EOFError:
        proc.join()
        code = proc.exitcode or 0
        return "died", signal.Signals(-code).name if code < 0 else f"exit code {code}"
    proc.join()
    return out


def _read_here(load: Callable[[Path], Any], target: Path, ref: Any) -> tuple[str, Any]:
    try:
        got = load(target)
    except DataFormatError as err:
        return "refused", str(err)
    except Exception as err:  # a reader bug, not a refusal: counted apart
        return "other", f"{type(err).__name__}: {err}"
    return "loaded", compare(ref, got)


def sweep(
    file: Path,
    load: Callable[[Path], Any],
    target: Path,
    stride: int,
    width: int,
    tolerance: float,
    isolate: bool,
) -> list[tuple[str, str]]:
    """Zero ``width`` bytes of ``file`` at offsets ``0, stride, ...``, read ``target`` after each, tabulate."""
    ref = load(target)
    intact = file.read_bytes()
    counts = dict.fromkeys(("refused", "unchanged", "wrong", "died", "other"), 0)
    refused_by = dict.fromkeys(REFUSALS, 0)
    worst = dict.fromkeys(ERRORS, 0.0)
    above: dict[str, list[int]] = {k: [] for k in ERRORS}
    structure, first_other, deaths = 0, "", set()
    start = time.perf_counter()
    for offset in range(0, len(intact), stride):
        file.write_bytes(intact[:offset] + bytes(min(width, len(intact) - offset)) + intact[offset + width :])
        kind, value = (_read_in_child if isolate else _read_here)(load, target, ref)
        if kind == "refused":
            assert str(file) in value, value  # the error names the file
            refused_by[next(k for k, marks in REFUSALS.items() if not marks or any(m in value for m in marks))] += 1
        elif kind == "died":
            deaths.add(value)
        elif kind == "other":
            first_other = first_other or f"(first: offset {offset}: {value})"
        elif value is None:
            kind = "unchanged"
        else:
            kind = "wrong"
            structure += int(value["structure"])
            for k in ERRORS:
                worst[k] = max(worst[k], value[k]) if np.isfinite(value[k]) else worst[k]
                if value[k] > tolerance:
                    above[k].append(offset)
        counts[kind] += 1
    file.write_bytes(intact)
    wrong_above = sorted({o for v in above.values() for o in v})
    return [
        ("file", f"{file.name} ({len(intact):,} bytes)"),
        ("copies", f"{sum(counts.values()):,} ({width} bytes zeroed at every {stride}th offset)"),
        ("refused (DataFormatError naming the file)", f"{counts['refused']:,}"),
        *((f"  by {k}", f"{v:,}") for k, v in refused_by.items()),
        ("unchanged (bit-identical tracks)", f"{counts['unchanged']:,}"),
        ("silent wrong", f"{counts['wrong']:,}"),
        (f"  of which wrong by > {tolerance:g} m, m/s or rad", f"{len(wrong_above):,} (offsets {wrong_above[:6]})"),
        ("  of which tracks, types, validity or ids changed", f"{structure:,}"),
        ("  max position (or box size) error (m)", f"{worst['position']:.3g}"),
        ("  max velocity error (m/s)", f"{worst['velocity']:.3g}"),
        ("  max heading error (rad)", f"{worst['heading']:.3g}"),
        ("process died (C++ abort, segfault)", f"{counts['died']:,} {sorted(deaths) if deaths else ''}"),
        ("other exceptions (reader bugs)", f"{counts['other']:,} {first_other}"),
        ("seconds", f"{time.perf_counter() - start:.1f}"),
    ]


def calibrate(root: Path) -> list[tuple[str, ...]]:
    """Per file and actor type, the largest value of each quantity ``plausibility_measures`` gives."""
    scenarios: list[Scenario] = [load_av2_forecasting(d) for d in find_av2_forecasting(root)]
    scenarios += [load_av2_sensor_log(d) for d in find_av2_sensor_logs(root)]
    header: tuple[str, ...] = ()
    rows = []
    for s in scenarios:
        logged = s.source == "av2_forecasting"
        measures = plausibility_measures(s.positions, s.headings, s.valid, s.dt, s.velocities if logged else None)
        header = ("file", "source", "type", "tracks", *measures)
        for t in ActorType:
            of = s.actor_types == t
            if not of.any():
                continue
            row = [s.scenario_id[:8], s.source.removeprefix("av2_"), t.name.lower(), str(int(of.sum()))]
            for values in measures.values():
                v = values[of]
                row.append(f"{v[np.isfinite(v)].max():.3g}" if np.isfinite(v).any() else "-")
            rows.append(tuple(row))
    return [header, *rows]


def _table(rows: list[tuple[str, ...]]) -> str:
    header, *body = rows
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in body])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--root", default=None, help="AV2 samples (default: $RL_PRIOR_DATA_ROOT or ../shared/data/av2)")
    p.add_argument("--target", choices=("forecasting", "sensor"), default="forecasting")
    p.add_argument("--scenario", default=None, help=f"scenario or log id (default {TRAIN_SAMPLE} / {SENSOR_LOG})")
    p.add_argument("--stride", type=int, default=64, help="bytes between corrupted offsets (64: the whole file)")
    p.add_argument("--width", type=int, default=64, help="bytes zeroed per copy")
    p.add_argument("--tolerance", type=float, default=0.5, help="an error above this is counted apart")
    p.add_argument("--isolate", action="store_true", help="read forecasting copies in forked children too")
    p.add_argument("--calibrate", action="store_true", help="print the real files' maxima instead")
    args = p.parse_args()
    root = av2_root(args.root)
    if args.calibrate:
        print(_table(calibrate(root)))
        return
    with tempfile.TemporaryDirectory() as tmp:  # a private copy: the shared samples are read-only
        if args.target == "forecasting":
            src = next(d for d in find_av2_forecasting(root) if d.name == (args.scenario or TRAIN_SAMPLE))
            target = file = Path(tmp) / scenario_files(src)[0].name
            shutil.copyfile(scenario_files(src)[0], file)
            load: Callable[[Path], Any] = read_tracks
        else:
            src = next(d for d in find_av2_sensor_logs(root) if d.name == (args.scenario or SENSOR_LOG))
            target = Path(tmp) / src.name
            shutil.copytree(src, target, copy_function=shutil.copyfile)  # writable copies
            file = next(target / f for f in ANNOTATION_FILES if (target / f).is_file())
            load = load_av2_sensor_log
        isolate = args.isolate or args.target == "sensor"
        rows = sweep(file, load, target, args.stride, args.width, args.tolerance, isolate)
    print(_table([("measure", "value"), *rows]))


if __name__ == "__main__":
    main()
