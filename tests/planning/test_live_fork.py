"""``LiveSimulation.in_fork`` on the small layout (``SMALL``, simulation 0): a fork continues the exact
simulation and leaves the parent's where it was, the child's errors, crashes and stops reach the parent as
such, torch runs in the child after the parent ran a parallel op, the route file's offset stays the
parent's, and ``drive_scenario``'s rows (each a fork of one start) are the episodes driven from step 0."""

from __future__ import annotations

import faulthandler
import os
import signal

import numpy as np
import pytest
import torch
from sumo_configs import SMALL

from rl_prior.baselines import constant_velocity
from rl_prior.data.sumo import SumoError, simulate
from rl_prior.data.sumo.live import LiveSimulation, SumoCrash, reopen_private, scenario_start
from rl_prior.planning.closed_loop import EXPERT, PRIVILEGED, EpisodeConfig, PlannerDriver, run_episode
from rl_prior.planning.closed_loop_metrics import episode_metrics


def test_a_fork_continues_the_simulation_and_leaves_it_where_it_was() -> None:
    with LiveSimulation(0, SMALL) as sim:
        sim.run_to(600)
        ahead = sim.in_fork(lambda s: [s.step() for _ in range(20)])
        assert sim.step_index == 600 and [a.step for a in ahead] == list(range(601, 621))
        again = sim.in_fork(lambda s: [s.step() for _ in range(20)])  # the same start, the same future
        live = [sim.step() for _ in range(20)]  # and the parent's own future is the fork's
    for a, b, c in zip(ahead, again, live, strict=True):
        assert a.ids == b.ids == c.ids and len(a.ids) > 5
        assert np.array_equal(a.xy, b.xy) and np.array_equal(a.xy, c.xy) and np.array_equal(a.speed, c.speed)


def test_the_childs_errors_crashes_and_stops_reach_the_parent() -> None:
    def fails(_: LiveSimulation) -> None:
        raise SumoError("no such lane")

    def crashes(_: LiveSimulation) -> None:
        faulthandler.disable()  # pytest's, which would print the child's stack
        os.kill(os.getpid(), signal.SIGSEGV)  # as SUMO segfaults on some poses

    def stopped(_: LiveSimulation) -> None:
        os.kill(os.getpid(), signal.SIGTERM)

    with LiveSimulation(0, SMALL) as sim:
        sim.run_to(100)
        with pytest.raises(SumoError, match="no such lane"):
            sim.in_fork(fails)
        with pytest.raises(SumoCrash, match=r"SUMO crashed \(signal 11\) in the episode from step 100"):
            sim.in_fork(crashes, "episode")
        with pytest.raises(InterruptedError, match="was stopped"):  # not a crash: the scenario is driven again
            sim.in_fork(stopped)
        assert sim.step().step == 101  # the parent goes on


def test_torch_runs_in_the_child_after_a_parallel_op_in_the_parent() -> None:
    """libgomp's pool does not survive fork: without the child's one thread its next parallel op hangs
    (measured: a 2000^2 matmul at 2 threads in the parent, then one in the child). The alarm turns a hang
    into the child's death (signal 14), so the test fails instead of hanging."""

    def matmul(_: LiveSimulation) -> tuple[int, float]:
        signal.alarm(60)
        return torch.get_num_threads(), float((a @ a).sum())

    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        a = torch.randn(2000, 2000, generator=torch.Generator().manual_seed(0))
        (a @ a).sum()  # the parent's pool started
        with LiveSimulation(0, SMALL) as sim:
            n, total = sim.in_fork(matmul)
        assert n == 1 and np.isfinite(total)
    finally:
        torch.set_num_threads(threads)


def test_a_child_reading_on_leaves_the_parents_file_offset(tmp_path) -> None:
    path = tmp_path / "routes.xml"
    path.write_bytes(bytes(range(256)) * 64)
    for private in (False, True):
        fd = os.open(path, os.O_RDONLY)
        os.read(fd, 100)
        pid = os.fork()
        if pid == 0:  # read on as SUMO reads its routes
            if private:
                reopen_private(path)
            os.read(fd, 1000)
            os._exit(0 if os.lseek(fd, 0, os.SEEK_CUR) == 1100 else 1)
        assert os.waitpid(pid, 0)[1] == 0
        offset = os.lseek(fd, 0, os.SEEK_CUR)
        assert offset == (100 if private else 1100)  # shared without it: the parent's offset moved
        assert os.read(fd, 1) == bytes([offset % 256])
        os.close(fd)


def test_drive_scenarios_rows_are_the_episodes_driven_from_step_0() -> None:
    from rl_prior.drive import EXPERT_ROW, PRIVILEGED_ROW, drive_scenario, row_drivers

    n, config = 2, EpisodeConfig(duration_s=2.0)
    rows = drive_scenario(n, SMALL, row_drivers({"cv": lambda b: constant_velocity(b, 11)}), config)
    sc, start = simulate(0, SMALL).scenarios[n], scenario_start(n, SMALL)
    expert = episode_metrics(run_episode(sc, start, SMALL, EXPERT, config))
    fresh = {
        (EXPERT_ROW, None): {**expert, "progress_ratio": 1.0},
        ("cv", 0.2): episode_metrics(
            run_episode(sc, start, SMALL, PlannerDriver(lambda b: constant_velocity(b, 11)), config), expert["progress"]
        ),  # fmt: skip
        (PRIVILEGED_ROW, 0.2): episode_metrics(
            run_episode(sc, start, SMALL, PlannerDriver(PRIVILEGED), config), expert["progress"]
        ),
    }
    assert sorted(rows, key=str) == sorted(fresh, key=str)
    for key, metrics in fresh.items():
        forked = {k: v for k, v in rows[key].items() if k not in ("scenario", "progress_weight", "wall_s", "load_s")}
        assert forked == metrics, key
    assert rows[("cv", 0.2)]["progress"] != expert["progress"]
