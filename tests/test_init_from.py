"""``init_from=RUN`` (issue 18 part 5): a fresh run starts from a trained run's weights, its optimiser fresh; a
model that differs from RUN's is refused naming the fields; a run so started resumes bit-for-bit."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import pytest
import torch

from rl_prior.training.build import build_policy
from rl_prior.training.checkpoint import CHECKPOINT, load_checkpoint
from rl_prior.training.data import build_data
from rl_prior.training.init_from import init_from_run
from rl_prior.training.loop import train

COMMON = ("experiment=estimator_waypoint_critic", "evaluate=false", "checkpoint_every=1")


def test_a_run_starts_from_the_weights_of_another(tiny_config, tmp_path) -> None:
    source = tiny_config(*COMMON, "optim.steps=2")
    train(source)
    theirs = load_checkpoint(Path(source.run_dir) / CHECKPOINT)
    fine = tmp_path / "fine"
    # before any step: the model a run builds, started from RUN, is RUN's policy to the bit (no critic here)
    cfg = tiny_config("experiment=mtp_only", f"init_from={source.run_dir}", f"run_dir={fine}")
    data = build_data(cfg, progress=False)
    policy = build_policy(cfg, data.samples[data.train_index[:2]])
    record = init_from_run(torch.nn.ModuleDict({"policy": policy}), source.run_dir, asdict(policy.module.config))
    assert record["loaded"] == ["policy"]
    for name, value in policy.state_dict().items():
        assert torch.equal(value, theirs["model"][f"policy.{name}"]), name
    # lr 0: Adam's first step moves nothing, so the saved weights are the ones the run started from
    cfg = tiny_config(*COMMON, f"init_from={source.run_dir}", f"run_dir={fine}", "optim.steps=1", "optim.lr=0")
    train(cfg)
    mine = load_checkpoint(fine / CHECKPOINT)
    assert mine["model"].keys() == theirs["model"].keys() and any(k.startswith("critic.") for k in mine["model"])
    for name, value in theirs["model"].items():
        assert torch.equal(mine["model"][name], value), name
    assert mine["init_from"] == {
        "run_dir": source.run_dir,
        "step": 2,
        "experiment": "estimator_waypoint_critic",
        "loaded": ["policy", "critic"],
    }
    assert mine["config"]["init_from"] == source.run_dir
    steps = {int(s["step"]) for s in mine["optimizer"]["state"].values()}
    assert steps == {1}  # a fresh optimiser: one step of its own, not the source's two after it
    scratch = tiny_config(*COMMON, f"run_dir={tmp_path / 'scratch'}", "optim.steps=1", "optim.lr=0")
    train(scratch)
    fresh = load_checkpoint(Path(scratch.run_dir) / CHECKPOINT)["model"]
    assert not all(torch.equal(fresh[k], v) for k, v in theirs["model"].items())  # the init is not the default


def test_a_different_model_is_refused_naming_the_fields(tiny_config, tmp_path) -> None:
    source = tiny_config(*COMMON, "optim.steps=1")
    train(source)
    cfg = tiny_config(*COMMON, f"init_from={source.run_dir}", f"run_dir={tmp_path / 'fine'}", "model.width=8")
    with pytest.raises(ValueError, match=r"init_from=.*the model differs from the checkpoint's \(width: 16 -> 8\)"):
        train(cfg)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        train(tiny_config(*COMMON, f"init_from={tmp_path / 'nothing'}", f"run_dir={tmp_path / 'fine2'}"))


def test_a_run_started_from_another_resumes_bit_for_bit(tiny_config, tmp_path) -> None:
    source = tiny_config(*COMMON, "optim.steps=1")
    train(source)
    common = (*COMMON, f"init_from={source.run_dir}", "optim.schedule=constant")  # lr independent of optim.steps
    whole = tiny_config(*common, f"run_dir={tmp_path / 'whole'}", "optim.steps=2")
    train(whole)
    parts = (f"run_dir={tmp_path / 'parts'}",)
    train(tiny_config(*common, *parts, "optim.steps=1"))
    train(tiny_config(*common, *parts, "optim.steps=2"))  # resumed: its own step-1 weights, not RUN's again
    a = load_checkpoint(tmp_path / "whole" / CHECKPOINT)
    b = load_checkpoint(tmp_path / "parts" / CHECKPOINT)
    assert b["step"] == 2 and b["init_from"] == a["init_from"]
    for name, value in a["model"].items():
        assert torch.equal(b["model"][name], value), name
