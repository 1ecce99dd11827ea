"""Scene batching, sharding across processes, atomic checkpoints, and the data-parallel noise."""

from __future__ import annotations

import pytest
import torch

from rl_prior.data.batching import BatchPosition, SceneBatchSampler, shard_by_scene
from rl_prior.distributions import TrajectoryMixture
from rl_prior.training.checkpoint import load_checkpoint, save_checkpoint
from rl_prior.training.distributed import GlobalNoiseSampler

SCENES = torch.tensor([0, 0, 0, 1, 1, 2, 3, 3, 3, 3, 4, 5, 5])  # 6 scenes, 13 samples


def test_batches_hold_whole_scenes_and_cover_an_epoch():
    sampler = SceneBatchSampler(SCENES, batch_size=5, seed=0)
    batches = sampler.epoch_batches(0)
    seen = torch.cat(batches)
    assert sorted(seen.tolist()) == list(range(13))  # every sample once per epoch
    for b in batches:
        scenes = SCENES[b].unique()
        for s in scenes:  # whole scenes only
            assert (SCENES[b] == s).sum() == (SCENES == s).sum()
        assert len(b) <= 5 or len(scenes) == 1  # packed up to the budget unless one scene is larger


def test_order_is_seeded_per_epoch_and_resumes_exactly():
    a = SceneBatchSampler(SCENES, 5, seed=3)
    assert all(
        torch.equal(x, y)
        for x, y in zip(a.epoch_batches(1), SceneBatchSampler(SCENES, 5, 3).epoch_batches(1), strict=True)
    )
    assert any(not torch.equal(x, y) for x, y in zip(a.epoch_batches(0), a.epoch_batches(1), strict=False))
    it = a.iterate()
    first = [next(it) for _ in range(7)]
    resumed = a.iterate(BatchPosition(first[4][0].epoch, first[4][0].index))
    assert all(torch.equal(next(resumed)[1], idx) for _, idx in first[4:])


def test_shard_by_scene_splits_scenes_between_processes():
    indices = torch.arange(13)
    parts = [shard_by_scene(indices, SCENES, r, 2) for r in range(2)]
    assert sorted(torch.cat(parts).tolist()) == list(range(13))
    assert set(SCENES[parts[0]].tolist()).isdisjoint(SCENES[parts[1]].tolist())
    one_scene = torch.tensor([0, 1, 2])
    parts = [shard_by_scene(one_scene, SCENES, r, 2) for r in range(2)]
    assert sorted(torch.cat(parts).tolist()) == [0, 1, 2]  # fewer scenes than processes: split actors


def test_shard_by_scene_balances_actor_counts():
    """Scenes of 5, 4, 3, 3 and 1 actors on 2 processes: largest first to the lighter one gives 5+3 | 4+3+1
    (8 | 8), where taking them in turn gives 5+3+1 | 4+3 (9 | 7); on 3 processes 5 | 4+1 | 3+3."""
    scenes = torch.tensor([0] * 5 + [1] * 4 + [2] * 3 + [3] * 3 + [4])
    indices = torch.randperm(len(scenes), generator=torch.Generator().manual_seed(0))
    for world, loads in ((2, [8, 8]), (3, [5, 5, 6])):
        parts = [shard_by_scene(indices, scenes, r, world) for r in range(world)]
        assert sorted(torch.cat(parts).tolist()) == list(range(len(scenes)))
        assert [len(p) for p in parts] == loads
        for a in range(world):  # whole scenes
            for b in range(a + 1, world):
                assert set(scenes[indices[parts[a]]].tolist()).isdisjoint(scenes[indices[parts[b]]].tolist())


def test_checkpoint_is_atomic_and_corruption_is_named(tmp_path):
    path = tmp_path / "run" / "checkpoint.pt"
    assert load_checkpoint(path) is None
    save_checkpoint(path, {"step": 1, "w": torch.ones(3)})
    save_checkpoint(path, {"step": 2, "w": torch.zeros(3)})
    assert load_checkpoint(path)["step"] == 2
    assert not list(path.parent.glob("*.tmp"))
    path.write_bytes(path.read_bytes()[:20])  # truncated, as by a crash of a non-atomic writer
    with pytest.raises(RuntimeError, match="unreadable checkpoint"):
        load_checkpoint(path)


def test_global_noise_gives_each_actor_the_same_samples_whatever_the_split():
    torch.manual_seed(0)
    b, k, t = 6, 4, 5
    dist = TrajectoryMixture(torch.randn(b, k), torch.randn(b, k, t, 2), torch.eye(2).expand(b, k, t, 2, 2) * 0.5)
    sampler = GlobalNoiseSampler(seed=7)
    sampler.set_batch(step=3, global_batch_size=b)
    whole, modes = sampler.draw(dist, torch.arange(b), 8, False)
    rows = torch.tensor([4, 1, 5])
    part_dist = TrajectoryMixture(dist.logits[rows], dist.loc[rows], dist.scale_tril[rows])
    part, part_modes = sampler.draw(part_dist, rows, 8, False)
    assert torch.equal(part, whole[:, rows]) and torch.equal(part_modes, modes[:, rows])
    strat, strat_modes = sampler.draw(dist, torch.arange(b), 8, True)
    strat_part, _ = sampler.draw(part_dist, rows, 8, True)
    assert torch.equal(strat_part, strat[:, rows])
    assert torch.equal(strat_modes, (torch.arange(8) % k)[:, None].expand(8, b))  # sample s from mode s % K
    sampler.set_batch(step=4, global_batch_size=b)
    assert not torch.equal(sampler.draw(dist, torch.arange(b), 8, False)[0], whole)
    # the modes returned are those the samples were drawn from: each sample is its mode's mean + scaled noise
    means = dist.loc.expand(8, b, k, t, 2).gather(2, modes[..., None, None, None].expand(8, b, 1, t, 2))[:, :, 0]
    assert ((whole - means).abs().amax((-2, -1)) < 5.0).all()
