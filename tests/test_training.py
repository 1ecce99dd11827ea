"""End-to-end training on the simulator source: loss goes down, the prior lowers the final lane error,
resume after a kill is exact, 2 processes reproduce 1, bad configs and non-finite batches fail clearly."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from rl_prior import keys
from rl_prior.evaluate import load_run
from rl_prior.train import CONFIG_DIR, to_train_config
from rl_prior.training.checkpoint import load_checkpoint
from rl_prior.training.loop import CHECKPOINT, CURVE_METRICS, NonFiniteError, curve_index, curve_metrics, train

REPO = Path(__file__).parent.parent
TINY = [  # a CPU-sized run: a few simulated scenarios, a small model, few samples
    "data.num_scenarios=6",
    "data.sumo.scenarios_per_simulation=2",  # one short SUMO simulation: 2 windows x 6 SDVs (one per junction)
    "data.sumo.warmup_s=30",
    "data.batch_size=32",
    "data.workers=1",
    "model.width=32",
    "model.raster_depth=3",
    "objective.estimator.num_samples=16",
    "progress=false",
    "logger=none",
    "threads=2",
]


@pytest.fixture(scope="module")
def cache_root(tmp_path_factory) -> str:
    return str(tmp_path_factory.mktemp("cache"))


def config(run_dir, cache_root, *overrides):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("train", overrides=[*TINY, f"data.cache_root={cache_root}", f"run_dir={run_dir}", *overrides])
    return to_train_config(cfg)


def cli_overrides(run_dir, cache_root, *overrides):
    return [*TINY, f"data.cache_root={cache_root}", f"run_dir={run_dir}", *overrides]


@pytest.mark.slow
def test_short_training_lowers_the_total_loss(tmp_path, cache_root):
    result = train(
        config(tmp_path / "run", cache_root, "experiment=mtp_only", "optim.steps=40", "log_every=1", "evaluate=false")
    )
    losses = [row["loss"] for row in result.history]
    assert len(losses) == 40
    assert sum(losses[-5:]) / 5 < 0.5 * sum(losses[:5]) / 5


@pytest.mark.slow
def test_prior_lowers_final_lane_error_against_the_same_run_without_it(tmp_path, cache_root):
    common = ["optim.steps=120", "log_every=20", "seed=0"]
    fle = {}
    for experiment in ("mtp_only", "reinforce_reach_route"):
        result = train(config(tmp_path / experiment, cache_root, f"experiment={experiment}", *common))
        fle[experiment] = result.metrics["fle/all"]
        figures = sorted((tmp_path / experiment / "figures").glob("forecast_*.png"))
        assert len(figures) == 4 and all(f.stat().st_size > 10_000 for f in figures)
    print("final lane error (all moving actors, held-out scenarios):", fle)
    assert fle["reinforce_reach_route"] < fle["mtp_only"]


@pytest.mark.slow
def test_resume_after_kill_is_bit_for_bit(tmp_path, cache_root):
    # held-out curves every 10 steps: evaluating must not touch the training RNG (else resume would differ)
    steps = [
        "optim.steps=30",
        "checkpoint_every=5",
        "log_every=5",
        "evaluate=false",
        "eval_every=10",
        "optim.warmup_steps=0",
    ]
    uninterrupted = train(config(tmp_path / "a", cache_root, *steps))
    curves = {row["step"]: row for row in uninterrupted.history if "eval_mean_ade" in row}
    assert sorted(curves) == [10, 20, 30]
    assert all(0 <= row["eval_fle"] <= 100 and row["eval_min_ade"] <= row["eval_mean_ade"] for row in curves.values())
    rates = [row["lr"] for row in uninterrupted.history]
    assert rates == sorted(rates, reverse=True)  # past the warm-up the cosine schedule only decays
    run_b = tmp_path / "b"
    proc = subprocess.Popen(
        [sys.executable, "-m", "rl_prior.train", *cli_overrides(run_b, cache_root, *steps)],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.time() + 600
    killed_at = None
    while time.time() < deadline and proc.poll() is None:
        state = load_checkpoint(run_b / CHECKPOINT) if (run_b / CHECKPOINT).exists() else None
        if state is not None and state["step"] >= 10:
            proc.send_signal(signal.SIGKILL)
            killed_at = state["step"]
            break
        time.sleep(0.1)
    proc.wait()
    assert killed_at is not None and killed_at < 30, f"the run was not killed mid-way ({proc.stderr.read()[-2000:]})"
    resumed = train(config(run_b, cache_root, *steps))
    assert resumed.steps == 30
    a = load_checkpoint(tmp_path / "a" / CHECKPOINT)["model"]
    b = load_checkpoint(run_b / CHECKPOINT)["model"]
    for name in a:
        assert torch.equal(a[name], b[name]), name
    untimed = [{k: v for k, v in row.items() if k != "actors_per_s"} for row in resumed.history]
    assert untimed == [{k: v for k, v in row.items() if k != "actors_per_s"} for row in uninterrupted.history]


CRITIC_MEAN = pytest.mark.xfail(
    strict=True,
    reason="loss_value is each process's mean over its actors, averaged over processes (denominator 1): with "
    "unequal shards that is not the global mean (as before issue 21; a per-actor sum would change the row's numbers)",
)


@pytest.mark.slow
@pytest.mark.parametrize(
    "experiment",
    ["reinforce_reach_route", "centerline_reparam", pytest.param("estimator_waypoint_critic", marks=CRITIC_MEAN)],
)
def test_two_processes_match_one_on_the_same_global_batch(tmp_path, cache_root, experiment):
    """The default row; the reparameterised relaxation (its samples from the loop's per-actor noise); the
    critic's (DDP-wrapped before the losses are built), which runs but weighs the shards' critic losses equally."""
    # batches of several scenes (a simulated scene holds ~40 vehicles), so each process gets whole scenes
    steps = ["optim.steps=4", "checkpoint_every=4", "evaluate=false", "threads=1", "data.batch_size=160"]
    steps.append(f"experiment={experiment}")
    train(config(tmp_path / "one", cache_root, *steps))  # also builds the cache the two processes will share
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node=2",
        "-m",
        "rl_prior.train",
        *cli_overrides(tmp_path / "two", cache_root, *steps),
    ]
    done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    assert_same_run(load_checkpoint(tmp_path / "one" / CHECKPOINT), load_checkpoint(tmp_path / "two" / CHECKPOINT))


def assert_same_run(one: dict, two: dict, steps: int = 4) -> None:
    """Two checkpoints of one run, trained by one process and by two: the same global loss and gradient norm
    per step (to float tolerance), and the same weights but for a few (below)."""
    assert len(one["history"]) == len(two["history"]) > 0
    for r1, r2 in zip(one["history"], two["history"], strict=True):  # global loss and gradient norm per step
        assert abs(r1["loss"] - r2["loss"]) <= 1e-5 * abs(r1["loss"]), (r1, r2)
        assert abs(r1["grad_norm"] - r2["grad_norm"]) <= 1e-5 * r1["grad_norm"], (r1, r2)
    # Adam's first steps move each weight by about lr * sign(gradient): where a gradient is ~0, float
    # summation order (one process vs two) can flip that sign, so a few weights differ by up to 2 lr per step.
    diff = torch.cat(
        [(value.float() - two["model"][name].float()).abs().flatten() for name, value in one["model"].items()]
    )
    assert (diff > 1e-5).float().mean() < 0.005
    assert diff.max() <= 2 * 1e-3 * steps


@pytest.mark.slow
def test_processes_trains_one_run_as_several_processes(tmp_path, cache_root):
    """``processes=2`` (``rl_prior.training.launch``): rank 0 in this process, rank 1 spawned; the run matches
    one process's, records its count, and a resume with ``processes=0`` (auto) keeps it."""
    from rl_prior.training.launch import launch, resolve_processes

    steps = ["optim.steps=4", "checkpoint_every=2", "evaluate=false", "data.batch_size=160"]
    train(config(tmp_path / "one", cache_root, *steps, "threads=1"))
    result = launch(config(tmp_path / "two", cache_root, *steps, "threads=0", "processes=2"))
    assert result.steps == 4 and "WORLD_SIZE" not in os.environ  # the caller's environment as it was
    two = load_checkpoint(tmp_path / "two" / CHECKPOINT)
    assert (two["processes"], two["threads"]) == (2, 1)
    assert_same_run(load_checkpoint(tmp_path / "one" / CHECKPOINT), two)
    more = config(tmp_path / "two", cache_root, "optim.steps=6", *steps[1:], "threads=0", "processes=0")
    assert resolve_processes(more) == 2  # auto resumes with the checkpoint's count, whatever the cores
    assert resolve_processes(config(tmp_path / "new", cache_root, "threads=1")) == 1  # explicit threads: one


@pytest.mark.slow
def test_the_held_out_curve_is_shared_out_over_the_processes(tmp_path, cache_root):
    """Under ``processes=2`` each process scores its part of the held-out curve's scene batches and the sums
    are added: the logged curve is what one process computes alone on the same weights."""
    from rl_prior.data.batching import SceneBatchSampler
    from rl_prior.training.launch import launch

    run = config(tmp_path / "two", cache_root, "optim.steps=2", "evaluate=false", "eval_every=2", "processes=2")
    launch(run)
    logged = load_checkpoint(tmp_path / "two" / CHECKPOINT)["history"][-1]
    policy, cfg, data = load_run(tmp_path / "two")
    curve_at = curve_index(data.val_index, data.scene_of, cfg.eval_curve_actors)
    batches = SceneBatchSampler(data.scene_of[curve_at], cfg.data.batch_size, cfg.seed).epoch_batches(0)
    assert len(batches) >= 2  # both processes hold a part
    alone = curve_metrics(policy, data, curve_at, cfg, torch.device("cpu"))
    assert set(alone) == set(CURVE_METRICS) <= set(logged)
    for name, value in alone.items():
        assert abs(logged[name] - value) <= 1e-5 * abs(value), (name, logged[name], value)


@pytest.mark.slow
@pytest.mark.parametrize("rank", [0, 1])
def test_the_failing_process_error_reaches_the_caller(tmp_path, cache_root, rank):
    """A non-finite input in the samples of one rank's first batch: that rank's error, naming the sample, is
    raised in the calling process (rank 1's as a ``ProcessRaisedException``: rank 0's collective breaks when rank
    1 exits; rank 0's own error as itself, not the broken collective its worker then sees), no worker is left
    running and the environment is as before."""
    import torch.multiprocessing as mp
    from tensordict import TensorDict

    from rl_prior.data.batching import SceneBatchSampler, shard_by_scene
    from rl_prior.training.build import build_data
    from rl_prior.training.launch import launch
    from rl_prior.training.step import NonFiniteError

    poisoned = tmp_path / "poisoned_cache"
    train(config(tmp_path / "ok", cache_root, "optim.steps=1", "evaluate=false", "experiment=mtp_only"))
    shutil.copytree(cache_root, poisoned)
    bad = ["optim.steps=3", "evaluate=false", "experiment=mtp_only", "threads=0", "processes=2"]
    cfg = config(tmp_path / "bad", poisoned, *bad)
    data = build_data(cfg, progress=False)
    local = next(SceneBatchSampler(data.scene_of[data.train_index], cfg.data.batch_size, cfg.seed).iterate())[1]
    first = data.train_index[local]
    target = int(first[shard_by_scene(first, data.scene_of, rank, 2)][0])  # an actor of that rank's first batch
    samples = TensorDict.load_memmap(Path(data.cache_path) / "samples")
    history = samples.get(keys.HISTORY).clone()
    history[target, -1, 0] = float("nan")
    samples.set_(keys.HISTORY, history)
    track = int(samples.get(keys.TRACK_INDEX)[target])
    raised = NonFiniteError if rank == 0 else mp.ProcessRaisedException
    with pytest.raises(raised, match=f"'track_index': {track}") as err:
        launch(cfg)
    assert "NonFiniteError" in str(err.value) or isinstance(err.value, NonFiniteError)
    assert not mp.active_children() and "WORLD_SIZE" not in os.environ


def test_bad_config_keys_fail_with_hydra_errors(tmp_path):
    for override, message in (
        ("optim.lrr=1", "Could not override 'optim.lrr'"),
        ("+optim.lrr=1", "Key 'lrr' not in 'OptimSection'"),
        ("experiment=no_such_row", "Could not find 'experiment/no_such_row'"),
        ("objective.beta=abc", "Value 'abc' of type 'str' could not be converted to Float"),
    ):
        done = subprocess.run(
            [sys.executable, "-m", "rl_prior.train", override, f"run_dir={tmp_path}"],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode != 0
        assert message in done.stderr + done.stdout, (override, done.stderr[-1500:])


@pytest.mark.slow
def test_non_finite_batch_is_caught_with_the_sample_ids(tmp_path, cache_root):
    from tensordict import TensorDict

    from rl_prior.training.build import build_data

    train(config(tmp_path / "ok", cache_root, "optim.steps=1", "evaluate=false", "experiment=mtp_only"))
    poisoned = tmp_path / "poisoned_cache"
    shutil.copytree(cache_root, poisoned)
    data = build_data(config(tmp_path / "x", poisoned, "experiment=mtp_only"), progress=False)
    samples = TensorDict.load_memmap(Path(data.cache_path) / "samples")
    target = int(data.train_index[0])
    ids = {
        name: int(samples.get(key)[target])
        for name, key in (("scenario_index", keys.SCENARIO_INDEX), ("track_index", keys.TRACK_INDEX))
    }
    history = samples.get(keys.HISTORY).clone()
    history[target, -1, 0] = float("nan")  # the present x of one actor
    samples.set_(keys.HISTORY, history)  # written through to the memory-mapped file
    with pytest.raises(NonFiniteError) as err:
        train(config(tmp_path / "bad", poisoned, "optim.steps=200", "evaluate=false", "experiment=mtp_only"))
    text = str(err.value)
    assert f"'scenario_index': {ids['scenario_index']}" in text and f"'track_index': {ids['track_index']}" in text


def test_every_training_seed_is_judged_on_the_same_held_out_split(tmp_path, cache_root):
    """The held-out scenarios follow data.split_seed, not the training seed."""
    from rl_prior.training.data import build_data

    def held_out(*overrides):
        data = build_data(config(tmp_path / "run", cache_root, *overrides), progress=False)
        return set(data.scene_of[data.val_index].tolist()), data

    seed0, data = held_out("seed=0")
    seed1, _ = held_out("seed=1")
    assert seed0 == seed1 and seed0
    others = [held_out(f"data.split_seed={s}")[0] for s in (1, 2, 3)]
    assert any(o != seed0 for o in others)
    assert all(len(o) == len(seed0) for o in others)
