"""Evaluation: forecasting metrics of trained policies on the held-out scenarios, as the paper's Table 1.

``rl-prior evaluate RUN_DIR [RUN_DIR ...] [--out DIR]`` loads each run's checkpoint, rebuilds its data split
from the config stored with it (the sample cache is reused), draws 50 smooth samples per actor and prints one
row per run, then the baselines' rows (``rl_prior.baselines``, on the first run's held-out split) and, with the
planning columns, the oracle row (``ORACLE_ROW``: every actor's logged future as the forecast, the planner's
own floor); the table is also written as Markdown and CSV. With ``--scenarios FIRST:COUNT`` a simulator run is
scored on scenarios it never saw instead (``unseen_scenarios``); with ``--data KEY=VALUE ...`` any run on other
data, e.g. a simulator run on real scenes (``data_overrides``, ``with_data``: the run's data section so changed,
its model and sample config kept, every sample held out); either way its rows and figures are kept apart
(``evaluation_tag``: ``metrics_file``, ``figure_folder``). On real data the planning columns plan every scene
whose SDV (AV2's ``AV`` track, the sensor logs' ego, WOMD's SDV) is logged at the prediction time (others are
skipped and counted); the violator recalls stay empty, real logs carry no violation labels.

A run is scored on exactly the held-out scenarios its checkpoint records (``recorded_split``): scenarios
added to the data root since are left out (and the log says so); a held-out scenario missing or changed, or
a moved data root, is refused naming it.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf
from tensordict.nn import TensorDictModule

from rl_prior.baselines import BASELINES, evaluate_baselines, fallback_note
from rl_prior.config import DataConfig, TrainConfig, schema, to_container, upgrade
from rl_prior.metrics import NUM_EVAL_SAMPLES, format_table, write_table
from rl_prior.metrics.evaluation import evaluate_policy
from rl_prior.metrics.figure import data_credit
from rl_prior.training.build import build_policy, model_config
from rl_prior.training.checkpoint import CHECKPOINT, load_checkpoint, module_weights
from rl_prior.training.curves import plot_training_curves
from rl_prior.training.data import RunData, build_data
from rl_prior.training.resume import check_model_config, flatten, recorded_split, scenario_fingerprints

ORACLE_ROW = "oracle_logged_future"
"""The planning table's oracle row (``rl_prior.planning.evaluate.ORACLE``): every actor's logged future as the
forecast; its forecasting columns are the ground truth's own (ADE 0, the FLE of the logged paths)."""


def unseen_scenarios(cfg: TrainConfig, first: int, count: int) -> TrainConfig:
    """``cfg`` with its data moved to simulator scenarios ``first .. first + count - 1`` (new simulations, as
    ``rl_prior.data.sumo.generate.locate`` numbers them), all held out; an error names any overlap with the
    scenarios the run was trained on (``data.scenario_seed``, ``data.num_scenarios``)."""
    d = cfg.data
    if d.source != "sumo":
        raise ValueError(f"--scenarios: only the simulator makes new scenarios; this run's source is {d.source!r}")
    if first < 0 or count < 1:
        raise ValueError(f"--scenarios: want FIRST:COUNT with FIRST >= 0 and COUNT >= 1, got {first}:{count}")
    trained = range(d.scenario_seed, d.scenario_seed + d.num_scenarios)
    overlap = range(max(first, trained.start), min(first + count, trained.stop))
    if len(overlap):
        raise ValueError(
            f"--scenarios {first}:{count}: scenarios {overlap.start}..{overlap.stop - 1} are the run's own "
            f"({trained.start}..{trained.stop - 1}, training and held-out); start at {trained.stop} or later"
        )
    return replace(cfg, data=replace(d, scenario_seed=first, num_scenarios=count))


SAMPLE_KEYS = frozenset(
    {
        "samples.history_steps",
        "samples.history_dt",
        "samples.num_waypoints",
        "samples.waypoint_dt",
        "samples.raster_dtype",
        "samples.grid",
    }
)
"""Keys of ``data.samples`` that define the model's input (``samples.grid`` with its fields): a run is scored on
other data only through the inputs it was trained on, so ``--data`` refuses them (the others, e.g.
``samples.prediction_stride_s``, choose which samples are drawn and are accepted)."""


def _data_keys() -> list[str]:
    """The dotted keys of the data section (``sumo.*`` nested), as ``--data`` accepts them."""
    return sorted(flatten(OmegaConf.to_container(OmegaConf.structured(DataConfig))))


def data_overrides(pairs: Sequence[str]) -> dict[str, Any]:
    """``["KEY=VALUE", ...]`` (keys of the data section, ``data.`` optional, ``sumo.x`` nested; values as Hydra
    reads them: ``splits=[val]``, ``root=null``) -> ``{key: value}``. A malformed pair, an unknown key (named,
    with the valid ones listed) or a key of ``SAMPLE_KEYS`` raises ``ValueError``."""
    valid = _data_keys()
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        key = key.strip().removeprefix("data.")
        if not sep or not key:
            raise ValueError(f"--data: want KEY=VALUE, got {pair!r}")
        if key not in valid:
            raise ValueError(f"--data: {key!r} is not a key of the data section; valid keys: {', '.join(valid)}")
        if key in SAMPLE_KEYS or key.rpartition(".")[0] in SAMPLE_KEYS:
            raise ValueError(
                f"--data {key}: part of the run's sample config (what defines the model's input: "
                f"{', '.join(sorted(SAMPLE_KEYS))}); a run is scored on the inputs it was trained on"
            )
        out[key] = OmegaConf.to_container(OmegaConf.from_dotlist([f"v={value}"]))["v"]
    return out


def with_data(cfg: TrainConfig, overrides: Mapping[str, Any]) -> TrainConfig:
    """``cfg`` with ``overrides`` (``data_overrides``) merged onto its data section, type-checked by the schema;
    a new ``source`` reads that source's default root and all its splits unless ``root`` / ``splits`` are given
    (the run's are another source's layout)."""
    overrides = dict(overrides)
    if overrides.get("source", cfg.data.source) != cfg.data.source:
        overrides = {"root": None, "splits": None, **overrides}
    node = OmegaConf.merge(schema(), to_container(cfg))
    for key, value in overrides.items():
        try:
            OmegaConf.update(node, f"data.{key}", value, merge=False)
        except Exception as err:  # OmegaConf's validation errors: a value of the wrong type
            raise ValueError(f"--data {key}={value!r}: {str(err).splitlines()[0]}") from err
    return OmegaConf.to_object(node)


def _refuse_trained_on(state: Mapping, cfg: TrainConfig, data: RunData, run_dir: str | Path) -> None:
    """Raise ``ValueError`` naming the scenarios of ``data`` the run trained on (by name and fingerprint; a
    simulator scenario by number, under the same simulator config), so that held out means unseen."""
    recorded = state.get("data")
    if recorded is None or recorded["kind"] != data.samples.manifest["source"]["kind"]:
        return
    if cfg.data.source == "sumo" and to_container(cfg)["data"]["sumo"] != upgrade(state["config"])["data"]["sumo"]:
        return  # another simulation: the same numbers are other scenarios
    now = scenario_fingerprints(data, torch.arange(len(data.samples)))
    seen = sorted(k for k, v in now.items() if recorded["train"].get(k) == v)
    if seen:
        more = f" and {len(seen) - 3} more" if len(seen) > 3 else ""
        raise ValueError(
            f"{run_dir}: --data holds {len(seen)} scenario(s) the run trained on ({', '.join(seen[:3])}{more}); "
            "point it at data the run did not train on"
        )


def load_run(
    run_dir: str | Path,
    device: torch.device | str = "cpu",
    scenarios: tuple[int, int] | None = None,
    data: Mapping[str, Any] | None = None,
) -> tuple[TensorDictModule, TrainConfig, RunData]:
    """``(policy, config, data)`` of a finished or interrupted run (its critic, if any, is not needed); with
    ``scenarios = (first, count)``, the data are those unseen simulator scenarios (``unseen_scenarios``), with
    ``data`` (``data_overrides``) the run's data section so changed (``with_data``): every sample held out
    (the config returned says so). The run's own model and sample config score them; other data that make
    other input shapes, or hold scenarios the run trained on, are refused naming them."""
    if scenarios is not None and data:
        raise ValueError("--scenarios and --data: pick one (--data source=sumo scenario_seed=... does both)")
    path = Path(run_dir) / CHECKPOINT
    state = load_checkpoint(path)
    if state is None:
        raise FileNotFoundError(f"{path}: no checkpoint (train first: rl-prior train run_dir={run_dir})")
    cfg: TrainConfig = OmegaConf.to_object(OmegaConf.merge(schema(), upgrade(state["config"])))
    if scenarios is not None:
        cfg = unseen_scenarios(cfg, *scenarios)
    elif data:
        cfg = with_data(cfg, data)
    elsewhere = scenarios is not None or bool(data)
    run_data = build_data(cfg, progress=False, all_held_out=elsewhere)  # nothing of other data was trained on
    if data:
        _refuse_trained_on(state, cfg, run_data, run_dir)
    elif scenarios is None:  # the split the run recorded, not one redrawn over data that may have changed since
        run_data = recorded_split(run_data, state, path)
    if len(run_data.val_index) == 0:  # say why, rather than fail deep in the policy on an empty batch
        raise ValueError(
            f"{run_dir}: nothing to evaluate on: no held-out samples in {run_data.cache_path} (logged above why)"
        )
    example = run_data.samples[run_data.val_index[:2]]
    if elsewhere and "model_config" in state:  # other data may make other input shapes: name them
        check_model_config(state["model_config"], asdict(model_config(cfg, example)), f"{run_dir} on this data")
    policy = build_policy(cfg, example)
    policy.load_state_dict(module_weights(state, "policy"))
    return policy.to(device), cfg, run_data


def evaluation_tag(scenarios: tuple[int, int] | None = None, data: Mapping[str, Any] | None = None) -> str:
    """What keeps an evaluation's files apart: ``""`` on a run's own split, ``"-scenarios-FIRST-COUNT"`` on
    unseen scenarios (``--scenarios``), ``"-<source>-<hash>"`` on other data (``--data``: its source, or
    ``data`` when it keeps the run's, and 8 hex digits of the overrides, so two differ by name)."""
    if scenarios is not None:
        return "-scenarios-{}-{}".format(*scenarios)
    if data:
        digest = hashlib.sha1(json.dumps(dict(data), sort_keys=True, default=str).encode()).hexdigest()[:8]
        return f"-{data.get('source', 'data')}-{digest}"
    return ""


def metrics_file(scenarios: tuple[int, int] | None = None, data: Mapping[str, Any] | None = None) -> str:
    """Where ``evaluate`` writes a run's rows: ``metrics.json`` (its own held-out split), else
    ``metrics<evaluation_tag>.json`` (``--scenarios``, ``--data``)."""
    return f"metrics{evaluation_tag(scenarios, data)}.json"


def figure_folder(scenarios: tuple[int, int] | None = None, data: Mapping[str, Any] | None = None) -> str:
    """Where in a run ``evaluate`` draws its figures: ``figures`` (the training run's own), else
    ``figures<evaluation_tag>`` (``--scenarios``, ``--data``), so those do not replace the run's own."""
    return f"figures{evaluation_tag(scenarios, data)}"


def scenario_range(text: str) -> tuple[int, int]:
    """``--scenarios FIRST:COUNT`` (``evaluate``, ``drive``) as ``(first, count)``."""
    first, sep, count = text.partition(":")
    if not sep or not first.isdigit() or not count.isdigit() or int(count) < 1:
        raise argparse.ArgumentTypeError(f"want FIRST:COUNT (two integers, COUNT >= 1), got {text!r}")
    return int(first), int(count)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rl-prior evaluate", description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run directories (with checkpoint.pt)")
    parser.add_argument(
        "--out",
        default=None,
        help="where to write forecasting.md/.csv and the figures across runs (default: the first run; with "
        "--scenarios or --data its figures-<tag> folder, so the run's own stay)",
    )
    parser.add_argument("--samples", type=int, default=NUM_EVAL_SAMPLES)
    parser.add_argument("--figures", type=int, default=4, help="forecast figures per run (run_dir/figures)")
    parser.add_argument("--no-planning", action="store_true", help="skip the planning columns and figures")
    parser.add_argument("--no-baselines", action="store_true", help="skip the baseline and oracle rows")
    elsewhere = parser.add_mutually_exclusive_group()
    elsewhere.add_argument(
        "--scenarios",
        metavar="FIRST:COUNT",
        type=scenario_range,
        help="simulator runs: evaluate on scenarios FIRST .. FIRST+COUNT-1 instead, new simulations none of the "
        "runs saw (all held out); e.g. 200:400 after the default 200",
    )
    elsewhere.add_argument(
        "--data",
        metavar="KEY=VALUE",
        nargs="+",
        help="evaluate on other data: these keys of each run's data section changed (data. optional), e.g. "
        "source=av2_forecasting root=/path/to/av2; every sample held out, the run's own model and sample config",
    )
    args = parser.parse_args(argv)
    try:
        overrides = data_overrides(args.data) if args.data else None
    except ValueError as err:
        parser.error(str(err))
    out = Path(args.out or args.runs[0])
    if args.out is None and (args.scenarios is not None or overrides):  # the run's own tables stay as they are
        out = out / figure_folder(args.scenarios, overrides)
    if overrides:
        tag = (metrics_file(data=overrides), figure_folder(data=overrides))
        print(f"--data {json.dumps(overrides)}: rows in <run>/{tag[0]}, figures in <run>/{tag[1]}/, tables in {out}")
    rows, sources, baselines = {}, set(), {}
    from rl_prior.metrics import DEFAULT_COLUMNS
    from rl_prior.planning import PlanningReport
    from rl_prior.planning.evaluate import ORACLE

    planning = None if args.no_planning else PlanningReport(args.samples)
    for run in args.runs:
        policy, cfg, data = load_run(run, scenarios=args.scenarios, data=overrides)
        sources.add(cfg.data.source)
        if overrides:  # what of the other data is scored, and what its cache left out
            manifest = data.samples.manifest
            c = manifest.get("counts", {})
            print(
                f"{run}: {c.get('scenarios', '?')} {cfg.data.source} scenario(s) read, {len(data.val_index)} samples, "
                f"all held out; left out: {c.get('skipped_no_future', 0)} without a logged future, "
                f"{c.get('scenarios_without_samples', 0)} without an eligible actor, "
                f"{len(manifest.get('failures', []))} failing the readers' checks (listed in {data.cache_path})"
            )
        credit = data_credit(cfg.data.source)  # the source scored (--data: not the one trained on)
        name = f"{cfg.experiment} ({run})"  # one row per run: two seeds of one experiment are two rows
        figure_dir = Path(run) / figure_folder(args.scenarios, overrides)
        rows[name] = evaluate_policy(
            policy,
            data.samples,
            data.val_index,
            data.scene_of,
            data.grid,
            args.samples,
            cfg.data.batch_size,
            seed=cfg.seed,  # the run's own evaluation seed: the figures the training run wrote, reproduced
            figures=args.figures,
            figure_dir=figure_dir,
            credit=credit,
        )
        if planning is not None:
            rows[name].update(planning.add_run(run, name, policy, cfg, data, figure_dir=figure_dir))
            plot_training_curves(run, figure_dir / "training_curves.png")
        path = Path(run) / metrics_file(args.scenarios, overrides)  # updated, not replaced: what else was added stays
        saved = json.loads(path.read_text()) if path.exists() else {}
        path.write_text(json.dumps({**saved, **rows[name]}, indent=1, default=str))
        if not baselines and not args.no_baselines:  # on the first run's held-out split, planned like the runs
            baselines = evaluate_baselines(data.samples, data.val_index, data.grid)
            forecasters = dict(BASELINES)
            if planning is not None:  # the planner on the logged future of every actor: its own floor
                forecasters[ORACLE_ROW] = ORACLE
                split = (data.samples, data.val_index, data.grid)
                baselines.update(evaluate_baselines(*split, (ORACLE_ROW,), forecasters=forecasters))
            for baseline, row in baselines.items():
                if planning is not None:
                    folder = out / "baselines" / baseline
                    row.update(planning.add_run(folder, baseline, policy, cfg, data, forecaster=forecasters[baseline]))
    rows.update(baselines)
    columns = DEFAULT_COLUMNS + (planning.columns if planning is not None else ())
    print(format_table(rows, columns) + fallback_note(baselines))
    for credit in sorted({data_credit(source) for source in sources} - {None}):
        print(credit)  # the data licences ask derived tables to carry it
    md, csv = write_table(rows, out / "forecasting", columns)
    print(f"wrote {md} and {csv}")
    if planning is not None:
        if planning.reference_progress is not None:
            at = f"{planning.reference_progress:.2f} m"
            print(f"@ equal progress: each row's planning metrics at {at}, the first run's progress at 5 s, read off")
            print("its progress frontier (rl_prior.planning.frontier; progress_frontier.png)")
        for figure in planning.finish(out):
            print(f"wrote {figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
