"""Evaluation of trained runs: metrics on held-out scenes, seeded, from a checkpoint; no import cycle with
the training loop."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from rl_prior import keys
from rl_prior.evaluate import load_run, main
from rl_prior.metrics import CELLS
from rl_prior.metrics.evaluation import evaluate_policy, forecast_metrics
from rl_prior.paths import REPO_ROOT
from rl_prior.training.build import build_policy
from rl_prior.training.data import build_data
from rl_prior.training.loop import train


def test_evaluate_does_not_import_the_training_loop() -> None:
    code = "import sys, rl_prior.evaluate; print('rl_prior.training.loop' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "False"


def test_evaluate_policy_is_seeded_and_in_range(tiny_config) -> None:
    cfg = tiny_config("experiment=mtp_only")
    data = build_data(cfg, progress=False)
    policy = build_policy(cfg, data.samples[data.val_index[:2]])
    args = (policy, data.samples, data.val_index, data.scene_of, data.grid, 8, 16)
    first, again = evaluate_policy(*args, seed=3), evaluate_policy(*args, seed=3)
    assert first == again
    assert first != evaluate_policy(*args, seed=4)  # the samples, not only the seed's name, change
    assert 0.0 <= first["fle/all"] <= 1.0 and first["min_ade/all"] <= first["mean_ade/all"]
    assert all(f"count/fle/{c}" in first for c in CELLS)
    assert policy.training  # evaluation restores the mode it found


def test_the_parts_of_a_held_out_evaluation_add_up_to_the_whole(tiny_config) -> None:
    """``forecast_metrics(part=(p, n))`` (each data-parallel process's share of the curves): the totals of
    parts 0 and 1 of 2 equal part 0 of 1's, whose batches draw from their own seeds, so not from
    ``evaluate_policy``'s one stream; a part outside ``0 <= p < n`` is refused."""
    cfg = tiny_config("experiment=mtp_only")
    data = build_data(cfg, progress=False)
    policy = build_policy(cfg, data.samples[data.val_index[:2]])
    args = (policy, data.samples, data.val_index, data.scene_of, data.grid, 8, 4)  # batches of whole scenes
    whole = forecast_metrics(*args, seed=3, part=(0, 1))
    halves = [forecast_metrics(*args, seed=3, part=(p, 2)) for p in (0, 1)]
    assert min(h.num_batches for h in halves) >= 1  # both parts hold batches
    assert sum(h.num_batches for h in halves) == whole.num_batches
    torch.testing.assert_close(halves[0].totals + halves[1].totals, whole.totals, rtol=1e-12, atol=1e-9)
    assert whole.compute()["min_ade/all"] != evaluate_policy(*args, seed=3)["min_ade/all"]
    with pytest.raises(ValueError, match="part must be"):
        forecast_metrics(*args, seed=3, part=(2, 2))


def test_a_run_is_loaded_and_evaluated_from_its_checkpoint(tiny_config, tmp_path, capsys) -> None:
    cfg = tiny_config("experiment=estimator_waypoint_critic", "optim.steps=1", "evaluate=false")
    train(cfg)
    policy, loaded, data = load_run(cfg.run_dir)
    assert loaded == cfg
    state = torch.load(f"{cfg.run_dir}/checkpoint.pt", weights_only=False)["model"]
    for name, value in policy.state_dict().items():
        assert torch.equal(value, state[f"policy.{name}"]), name
    assert main([cfg.run_dir, "--samples", "8", "--figures", "0", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "forecasting.md").read_text().count(cfg.experiment) == 1
    assert cfg.experiment in capsys.readouterr().out
    assert math.isfinite(len(data.val_index))


def test_evaluate_reproduces_the_training_runs_own_metrics(tiny_config, tmp_path) -> None:
    """``rl-prior evaluate`` on a finished run samples with the run's seed: it rewrites ``metrics.json`` with the
    values the training run computed (a seed-1 run is not re-scored with another seed's samples), and keeps the
    keys it does not compute."""
    import json

    cfg = tiny_config("optim.steps=1", "seed=1", "eval_samples=8", "eval_figures=0")
    result = train(cfg)
    path = Path(cfg.run_dir) / "metrics.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), "added_by_a_benchmark": 1}))
    assert main([cfg.run_dir, "--samples", "8", "--figures", "0", "--no-planning", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "forecasting.md").exists()
    again = json.loads((Path(cfg.run_dir) / "metrics.json").read_text())
    keys = [k for k, v in result.metrics.items() if isinstance(v, float) and math.isfinite(v)]
    assert len(keys) > 10
    for k in keys:
        assert again[k] == result.metrics[k], k
    assert again["added_by_a_benchmark"] == 1


def test_unseen_scenarios_are_all_held_out_and_never_the_runs_own(tiny_config, tmp_path) -> None:
    """``--scenarios FIRST:COUNT``: simulator scenarios the run never saw, every one evaluated, its rows and
    figures beside (not over) the run's own; a range that touches the run's own scenarios is refused."""
    import json
    from dataclasses import replace

    import pytest

    from rl_prior.evaluate import figure_folder, metrics_file, unseen_scenarios

    cfg = tiny_config("experiment=mtp_only", "optim.steps=1", "evaluate=false")
    train(cfg)
    with pytest.raises(ValueError, match=r"scenarios 1\.\.1 are the run's own \(0\.\.1"):
        unseen_scenarios(cfg, 1, 3)
    moved = unseen_scenarios(cfg, 2, 1)
    assert (moved.data.scenario_seed, moved.data.num_scenarios) == (2, 1) and moved.data.sumo == cfg.data.sumo
    with pytest.raises(ValueError, match="only the simulator"):
        unseen_scenarios(replace(cfg, data=replace(cfg.data, source="av2_forecasting")), 2, 1)

    _, _, own = load_run(cfg.run_dir)
    _, loaded, data = load_run(cfg.run_dir, scenarios=(2, 1))
    assert loaded.data.scenario_seed == 2 and data.cache_path != own.cache_path
    assert len(data.train_index) == 0 and len(data.val_index) == len(data.scene_of) > 0
    before = (Path(cfg.run_dir) / "metrics.json").read_text() if (Path(cfg.run_dir) / "metrics.json").exists() else None
    args = ["--samples", "8", "--figures", "1", "--no-baselines", "--out", str(tmp_path)]
    assert main([cfg.run_dir, "--scenarios", "2:1", *args]) == 0
    written = json.loads((Path(cfg.run_dir) / metrics_file((2, 1))).read_text())
    assert written["count/mean_ade/all"] > 0 and written["count/planning_collision/all"] > 0
    figures = Path(cfg.run_dir) / figure_folder((2, 1))
    assert (figures / "scene_forecasts.png").exists() and len(list(figures.glob("forecast_*.png"))) == 1
    assert not (Path(cfg.run_dir) / "figures" / "scene_forecasts.png").exists()  # the run's own stay as they were
    after = (Path(cfg.run_dir) / "metrics.json").read_text() if (Path(cfg.run_dir) / "metrics.json").exists() else None
    assert after == before
    rows = (tmp_path / "forecasting.md").read_text()
    assert "constant_velocity" not in rows  # --no-baselines
    with pytest.raises(SystemExit):
        main([cfg.run_dir, "--scenarios", "2-1", *args])


def _scenario_folder(root: Path, scenario: Path, name: str | None = None) -> Path:
    """``root/<name or id>/`` holding links to the files of a real AV2 scenario (replaceable one by one, the
    shared data untouched)."""
    folder = root / (name or scenario.name)
    folder.mkdir(parents=True)
    for file in scenario.iterdir():
        (folder / file.name).symlink_to(file)
    return folder


def test_evaluate_scores_the_recorded_held_out_scenarios_or_names_what_changed(
    av2_root, tiny_config, tmp_path, monkeypatch, caplog
) -> None:
    """Issue 20 row 2: a scenario added to the root redrew the split, so the held-out set held a scenario the
    run trained on. Now: exactly the recorded held-out scenarios are scored (the added one left out, and
    logged); a changed held-out file, or a moved root, is refused naming it; resume refuses the added one."""
    import logging
    import shutil

    import pytest

    from rl_prior.training.checkpoint import load_checkpoint

    scenarios = sorted((av2_root / "forecasting").iterdir())
    root = tmp_path / "root"
    for scenario in scenarios:  # the samples: two of the three scenarios yield samples
        _scenario_folder(root, scenario)
    monkeypatch.setenv("RL_PRIOR_DATA_ROOT", str(root))
    overrides = ("experiment=mtp_only", "data.source=av2_forecasting", f"data.cache_root={tmp_path / 'cache'}")
    cfg = tiny_config(*overrides, "optim.steps=1")
    result = train(cfg)
    recorded = load_checkpoint(Path(cfg.run_dir) / "checkpoint.pt")["data"]
    assert recorded["root"] == str(root.resolve())
    assert len(recorded["held_out"]) == 1 and len(recorded["train"]) == 1
    (held_out,) = recorded["held_out"]

    added = _scenario_folder(root, scenarios[0], "added").name  # a scenario folder the run never saw
    with caplog.at_level(logging.WARNING, logger="rl_prior.training.resume"):
        policy, loaded, data = load_run(cfg.run_dir)
    said = "scoring exactly the 1 held-out scenario(s) recorded in the checkpoint, not the data as it is now"
    said += ": 1 scenario(s) added"
    assert f"{said} ({added})" in caplog.text
    items = data.samples.manifest["items"]
    scored = {Path(items[s]).name for s in data.samples.get(keys.SCENARIO_INDEX)[data.val_index].tolist()}
    assert scored == {held_out} and len(items) == len(scenarios) + 1
    again = evaluate_policy(
        policy, data.samples, data.val_index, data.scene_of, data.grid, cfg.eval_samples, 16, seed=cfg.seed
    )
    assert again == result.metrics  # the run's own held-out score, to the bit
    with pytest.raises(
        ValueError, match=f"the data changed since this run started: 1 scenario\\(s\\) added \\({added}\\)"
    ):
        train(tiny_config(*overrides, "optim.steps=2"))

    parquet = next((root / held_out).glob("scenario_*.parquet"))
    target = parquet.resolve()
    parquet.unlink()
    shutil.copy(target, parquet)  # the same bytes, a new modification time: the cache sees a changed file
    with pytest.raises(
        ValueError, match=f"held-out data changed since training: 1 scenario\\(s\\) changed \\({held_out}\\)"
    ):
        load_run(cfg.run_dir)
    parquet.unlink()
    parquet.symlink_to(target)

    moved = tmp_path / "moved"
    root.rename(moved)
    monkeypatch.setenv("RL_PRIOR_DATA_ROOT", str(moved))
    with pytest.raises(ValueError, match=f"the data root was {root.resolve()}, now {moved.resolve()}"):
        load_run(cfg.run_dir)


@pytest.mark.av2
def test_a_simulator_run_is_scored_on_real_av2_scenes_apart_from_its_own(av2_root, tiny_config, capsys) -> None:
    """``--data source=av2_forecasting root=...`` (issue 18 part 1): a SUMO-trained run scored on the shared real
    scenes, every sample held out, with its own model and sample config and the baselines beside; its rows and
    figures go to ``metrics-<tag>.json`` / ``figures-<tag>/``, the run's own untouched; the AV2 credit printed."""
    import json

    from rl_prior.evaluate import data_overrides, figure_folder, metrics_file
    from rl_prior.metrics.figure import AV2_CREDIT

    cfg = tiny_config("experiment=mtp_only", "optim.steps=1", "eval_figures=1")
    train(cfg)
    own = (Path(cfg.run_dir) / "metrics.json").read_text()
    args = ["--data", "source=av2_forecasting", f"root={av2_root}"]
    overrides = data_overrides(args[1:])
    assert overrides == {"source": "av2_forecasting", "root": str(av2_root)}
    _, loaded, data = load_run(cfg.run_dir, data=overrides)
    assert loaded.data.source == "av2_forecasting" and loaded.model == cfg.model
    assert loaded.data.samples == cfg.data.samples
    assert len(data.train_index) == 0 and len(data.val_index) == len(data.scene_of) > 0
    scored = {data.samples.manifest["items"][s] for s in data.samples.get(keys.SCENARIO_INDEX).tolist()}
    assert len(scored) == 2  # the two shared scenes with a logged future (the test split's has none)

    assert main([cfg.run_dir, *args, "--samples", "8", "--figures", "1"]) == 0
    out = capsys.readouterr().out
    assert metrics_file(data=overrides) in out and AV2_CREDIT in out
    assert f"3 av2_forecasting scenario(s) read, {len(data.val_index)} samples, all held out" in out
    assert "left out: 1 without a logged future" in out  # the test split's scene, said
    tag = metrics_file(data=overrides)
    assert tag.startswith("metrics-av2_forecasting-") and tag != metrics_file((2, 1))
    written = json.loads((Path(cfg.run_dir) / tag).read_text())
    assert written["count/mean_ade/all"] > 0
    figures = Path(cfg.run_dir) / figure_folder(data=overrides)
    assert len(list(figures.glob("forecast_*.png"))) == 1 and (figures / "scene_forecasts.png").exists()
    assert (Path(cfg.run_dir) / "metrics.json").read_text() == own  # the run's own rows stay as they were
    assert not (Path(cfg.run_dir) / "forecasting.md").exists()  # the table too goes beside, into figures-<tag>
    rows = (figures / "forecasting.md").read_text()
    assert "constant_velocity" in rows and cfg.experiment in rows
    # another source's overrides never share its files
    assert metrics_file(data={"source": "womd"}) != tag and metrics_file(data={**overrides, "splits": ["val"]}) != tag


def test_data_overrides_refuse_a_misspelt_key_and_the_sample_config(tiny_config) -> None:
    from rl_prior.evaluate import data_overrides, with_data

    with pytest.raises(ValueError, match=r"'sourse' is not a key of the data section; valid keys: .*source"):
        data_overrides(["sourse=av2_forecasting"])
    with pytest.raises(ValueError, match="history_steps: part of the run's sample config"):
        data_overrides(["data.samples.history_steps=5"])
    with pytest.raises(ValueError, match="samples.grid.resolution: part of the run's sample config"):
        data_overrides(["samples.grid.resolution=0.25"])
    assert data_overrides(["data.samples.prediction_stride_s=2"]) == {"samples.prediction_stride_s": 2}
    with pytest.raises(ValueError, match="want KEY=VALUE"):
        data_overrides(["av2_forecasting"])
    assert data_overrides(["data.splits=[val]", "root=null", "sumo.entry_rate=0.2"]) == {
        "splits": ["val"],
        "root": None,
        "sumo.entry_rate": 0.2,
    }
    cfg = tiny_config("data.root=/somewhere", "data.splits=[train,val]")
    moved = with_data(cfg, {"source": "womd"})
    assert moved.data.source == "womd" and moved.data.root is None and moved.data.splits is None  # its own layout
    assert with_data(cfg, {"source": "womd", "splits": ["validation"]}).data.splits == ["validation"]
    assert with_data(cfg, {"batch_size": 8}).data.root == "/somewhere"
    with pytest.raises(ValueError, match="batch_size='many': Value 'many' of type 'str' could not be converted"):
        with_data(cfg, {"batch_size": "many"})
    with pytest.raises(SystemExit):
        main(["some_run", "--data", "sourse=womd"])
    with pytest.raises(SystemExit):
        main(["some_run", "--data", "source=womd", "--scenarios", "2:1"])

    train(cfg := tiny_config("experiment=mtp_only", "optim.steps=1", "evaluate=false"))
    with pytest.raises(ValueError, match=r"--data holds 1 scenario\(s\) the run trained on \(\d\); point it at"):
        load_run(cfg.run_dir, data={"split_seed": 1})  # the run's own data, every sample held out: refused
