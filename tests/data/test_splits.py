"""Official AV2 splits and held-out scenarios (issue rows 12, 14): train on train, evaluate on val; a source
with one scenario says why nothing is evaluated instead of failing deep in the evaluation."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from rl_prior import keys
from rl_prior.data import SampleDataset, ScenarioSource, build_cache
from rl_prior.data.splits import official_split, split_samples

from .test_samples import PRODUCERS

VAL = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
TRAIN = "0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca"
TEST = "0a0af725-fbc3-41de-b969-3be718f694e2"


def _full_download(av2_root: Path, dest: Path) -> Path:
    for split, sid in (("train", TRAIN), ("val", VAL), ("test", TEST)):
        (dest / split).mkdir(parents=True)
        (dest / split / sid).symlink_to(av2_root / "forecasting" / sid, target_is_directory=True)
    return dest


@pytest.mark.av2
def test_train_on_train_evaluate_on_val(av2_root, tmp_path):
    """Row 14: the three splits of a full download were all loaded and split at random."""
    root = _full_download(av2_root, tmp_path / "av2")
    info = build_cache(
        ScenarioSource("av2_forecasting", root=str(root)), cache_root=tmp_path / "c", progress=False, **PRODUCERS
    )
    scenario = SampleDataset(info.path).samples.get(keys.SCENARIO_INDEX)
    items = info.manifest["items"]
    assert [official_split(i) for i in items] == ["test", "train", "val"]
    assert info.manifest["counts"]["skipped_no_future"] == 1  # the test split logs no future
    train, val, why = split_samples(scenario, items, ["train", "val"], 0.25, seed=0)
    assert why == "" and len(train) and len(val) and len(train) + len(val) == len(scenario)
    assert {official_split(items[int(s)]) for s in scenario[train]} == {"train"}
    assert {official_split(items[int(s)]) for s in scenario[val]} == {"val"}
    # issue 20 row 6: without data.splits the same official split, not a random mix of train and val
    default = split_samples(scenario, items, None, 0.25, seed=0)
    assert torch.equal(default[0], train) and torch.equal(default[1], val) and default[2] == ""
    with pytest.raises(ValueError, match=r"data.splits must be \[train split, evaluation split\]"):
        split_samples(scenario, items, ["train", "validation"], 0.25, seed=0)
    with pytest.raises(ValueError, match=r"no training samples from split 'test'; .* in \['train', 'val'\]"):
        split_samples(scenario, items, ["test", "val"], 0.25, seed=0)


@pytest.mark.av2
def test_one_scenario_says_why_there_is_no_evaluation(av2_root, tmp_path, caplog):
    """Row 12: exit 0 with no metrics and no message, then ``evaluate`` failing on an empty batch."""
    from rl_prior.config import TrainConfig
    from rl_prior.evaluate import load_run
    from rl_prior.training.checkpoint import save_checkpoint
    from rl_prior.training.loop import CHECKPOINT

    one = tmp_path / "one"
    one.mkdir()
    (one / VAL).symlink_to(av2_root / "forecasting" / VAL, target_is_directory=True)
    scenario = torch.zeros(5, dtype=torch.long)
    with caplog.at_level(logging.WARNING, logger="rl_prior.data.splits"):
        train, val, why = split_samples(scenario, [str(one / VAL)], None, 0.25, seed=0)
    assert len(train) == 5 and len(val) == 0
    assert "yielded 1 scenario(s) with samples; holding one out needs at least 2" in why
    assert f"no evaluation will be made: {why}" in caplog.text

    cfg = TrainConfig()
    cfg.data.source, cfg.data.root, cfg.data.cache_root = "av2_forecasting", str(one), str(tmp_path / "c")
    cfg.data.workers = 1
    run = tmp_path / "run"
    save_checkpoint(run / CHECKPOINT, {"config": OmegaConf.to_container(OmegaConf.structured(cfg))})
    with pytest.raises(ValueError, match=f"{run}: nothing to evaluate on: no held-out samples"):
        load_run(run)


def test_a_download_without_train_and_val_is_refused_not_mixed_at_random():
    """Row 6: the official splits of a full download were mixed at random when data.splits was not set. Without
    both train and val there is no official default: refused, naming the option."""
    scenario = torch.tensor([0, 0, 1, 1, 2])
    items = ["/av2/train/a", "/av2/test/b", "/av2/train/c"]
    with pytest.raises(ValueError, match=r"official splits \['test', 'train'\]: set data.splits=\[train split"):
        split_samples(scenario, items, None, 0.5, seed=0)
    # one official split (or none) is not a full download: held out at random, by scenario
    train, val, why = split_samples(scenario, ["/av2/train/a", "/av2/train/b", "/av2/train/c"], None, 0.5, seed=0)
    assert why == "" and len(torch.unique(scenario[val])) == 2 and len(torch.unique(scenario[train])) == 1
