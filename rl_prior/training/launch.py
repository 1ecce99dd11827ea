"""One training run as several single-thread processes on one machine (``processes``; data parallel, gloo).

On a two-core machine the main job trains 1.39x faster as two processes of one thread than as one process of
two (BENCHMARKS.md, "Two processes, not two threads"): the raster convolutions barely gain from a second
thread, while two half-batches run side by side and meet once per step, in DDP's gradient all-reduce. The
gradient is the global batch's either way (``rl_prior.training.distributed``), to float tolerance.

``resolve_processes`` picks the count: ``processes=0`` (auto) is the usable cores on a CPU run whose ``threads``
is auto too, else 1 (an explicit ``threads=N`` keeps its meaning: one process of N threads, the same float sums as
before this option); a resumed run keeps its checkpoint's count (the same float sums, bit for bit). ``launch``
builds the sample cache once (with ``data.workers`` and the progress bar), starts ranks 1.. as spawned workers and
runs rank 0 in the calling process, so the progress bar, the evaluation, the result and any error of rank 0 stay
where the caller is; a worker's error is raised there too. Under ``torchrun`` (``WORLD_SIZE`` set) it starts
nothing: the run is already distributed.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import torch.distributed as dist
import torch.multiprocessing as mp

from rl_prior.config import TrainConfig
from rl_prior.training.checkpoint import CHECKPOINT, load_checkpoint
from rl_prior.training.resume import validate_config
from rl_prior.training.threads import AUTO, usable_cores

log = logging.getLogger(__name__)

RANK_ENV = ("RANK", "LOCAL_RANK", "WORLD_SIZE", "LOCAL_WORLD_SIZE", "MASTER_ADDR", "MASTER_PORT")
"""What ``torch.distributed``'s ``env://`` rendezvous (and ``rl_prior.training.threads``) read."""


def resolve_processes(cfg: TrainConfig) -> int:
    """The number of processes ``cfg`` trains with on this machine (see the module docstring)."""
    validate_config(cfg)  # processes >= 0 among the rest, before anything is built or started
    if cfg.processes != AUTO:
        return cfg.processes
    checkpoint = Path(cfg.run_dir) / CHECKPOINT
    if cfg.resume and checkpoint.is_file():
        return int(load_checkpoint(checkpoint).get("processes", 1))  # before this option: one process
    if cfg.threads != AUTO or cfg.device != "cpu":
        return 1
    return usable_cores()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rank_env(rank: int, world: int, port: int) -> dict[str, str]:
    values = (rank, rank, world, world, "127.0.0.1", port)
    return {name: str(value) for name, value in zip(RANK_ENV, values, strict=True)}


@contextmanager
def _as_rank(rank: int, world: int, port: int) -> Iterator[None]:
    """This process as ``rank`` of ``world`` for the duration (the environment as it was afterwards)."""
    saved = {name: os.environ.get(name) for name in RANK_ENV}
    os.environ.update(_rank_env(rank, world, port))
    try:
        yield
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _worker(index: int, cfg: TrainConfig, world: int, port: int) -> None:
    """Rank ``index + 1`` (``torch.multiprocessing`` numbers the workers from 0; rank 0 is the caller)."""
    from rl_prior.training.loop import train

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s (worker): %(message)s")
    with _as_rank(index + 1, world, port):
        train(cfg)


def launch(cfg: TrainConfig):  # noqa: ANN201 (a TrainResult; its module imports this one's callers)
    """Train ``cfg`` with ``resolve_processes(cfg)`` processes; rank 0's ``TrainResult``."""
    from rl_prior.training.data import build_data
    from rl_prior.training.loop import train

    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        return train(cfg)
    world = resolve_processes(cfg)
    if world == 1:
        return train(cfg)
    if cfg.device != "cpu":
        raise ValueError(f"processes={world} starts CPU processes; on device={cfg.device} use torchrun")
    log.info("processes=%d: one training run as %d single-thread processes (gloo)", world, world)
    build_data(cfg, progress=cfg.progress)  # once, before the workers read it
    cfg = replace(cfg, processes=world)  # the workers resolve nothing: they are the run's ranks 1..
    port = _free_port()
    workers = mp.start_processes(_worker, args=(cfg, world, port), nprocs=world - 1, join=False, daemon=True)
    try:
        with _as_rank(0, world, port):
            try:
                result = train(cfg)
            except Exception as err:  # the process group still up: a worker blocked on rank 0 stays blocked
                _raise_worker_error(workers, err)
                raise
    except BaseException:
        _terminate(workers)  # after rank 0's error they would wait on its next collective
        raise
    while not workers.join():
        pass
    return result


def _terminate(workers: mp.ProcessContext, timeout_s: float = 10.0) -> None:
    for process in workers.processes:
        if process.is_alive():
            process.terminate()
    for process in workers.processes:
        process.join(timeout_s)


def _raise_worker_error(workers: mp.ProcessContext, err: Exception, timeout_s: float = 5.0) -> None:
    """Rank 0 failed with ``err``. When a worker failed first (rank 0's collective then breaks, a gloo
    ``RuntimeError`` saying the peer closed the connection), raise the worker's error (``ProcessRaisedException``,
    with its traceback) from ``err``; a worker is still alive ``timeout_s`` later when rank 0's own error came
    first (it waits in the step's all-reduce for rank 0), and ``err`` is the one to raise."""
    try:
        workers.join(timeout=timeout_s)
    except (mp.ProcessRaisedException, mp.ProcessExitedException) as worker_err:
        raise worker_err from err
