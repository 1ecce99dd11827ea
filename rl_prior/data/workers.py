"""``crash_safe_map``: a function over jobs in spawned worker processes that survives a worker's death (a C++
abort, a segfault, the out-of-memory killer), naming the job that killed it (``WorkerDeath``). The sample cache
builds with it (``rl_prior.data.cache``).
"""

from __future__ import annotations

import logging
import pickle
import signal
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context
from multiprocessing.connection import Connection
from typing import Any

import torch

log = logging.getLogger(__name__)


class WorkerDeath(str):
    """What ``crash_safe_map`` yields for a job whose worker process died: how it died, as a message."""


def _describe_exit(code: int | None) -> str:
    if code is not None and code < 0:
        name = signal.Signals(-code).name if -code in signal.valid_signals() else "?"
        why = " (the out-of-memory killer sends it)" if -code == signal.SIGKILL else ""
        return f"worker died: signal {-code} ({name}){why}"
    return f"worker died: exit code {code}"


def _call_pickled(fn: Callable[[Any], Any], job: Any) -> bytes:
    """``fn(job)`` as plain pickle bytes: tensors travel by value, not as file descriptors that the parent
    fetches from the worker later (torch's sharing), which fails once the worker has exited or died."""
    return pickle.dumps(fn(job), protocol=pickle.HIGHEST_PROTOCOL)


def _run_isolated(fn: Callable[[Any], Any], job: Any, conn: Connection) -> None:
    torch.set_num_threads(1)
    try:
        conn.send_bytes(pickle.dumps((True, _call_pickled(fn, job))))
    except BaseException as err:  # noqa: BLE001 (an error of fn, re-raised in the parent)
        conn.send_bytes(pickle.dumps((False, err)))
    conn.close()


def _isolated(fn: Callable[[Any], Any], job: Any) -> Any:
    """``fn(job)`` alone in a fresh process: its result, or a ``WorkerDeath`` when the process dies."""
    ctx = get_context("spawn")
    receiver, sender = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_run_isolated, args=(fn, job, sender), daemon=True)
    proc.start()
    sender.close()
    try:
        ok, value = pickle.loads(receiver.recv_bytes())  # before join: a large result blocks the child's send
    except EOFError:  # the child died before sending
        proc.join()
        return WorkerDeath(_describe_exit(proc.exitcode))
    proc.join()
    if not ok:
        raise value
    return pickle.loads(value)


def crash_safe_map(fn: Callable[[Any], Any], jobs: list, workers: int) -> Iterator[tuple[Any, Any]]:
    """``(job, fn(job))`` for each job, in completion order, computed in ``workers`` spawned processes.

    A worker that dies (a C++ abort, a segfault, the out-of-memory killer) breaks the pool; the jobs then in
    flight (at most ``workers``: no more are queued) are run again one by one, each alone in a fresh
    process, so the one that kills its process is identified and yielded as ``(job, WorkerDeath(...))``
    naming the signal or exit code; the others' results are kept, and a fresh pool takes the remaining jobs.
    ``fn`` and the jobs must be picklable; an exception ``fn`` raises is re-raised here.
    """
    ctx = get_context("spawn")
    pending = list(reversed(jobs))
    while pending:
        suspects: list = []
        pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=torch.set_num_threads, initargs=(1,))
        in_flight: dict[Future, Any] = {}
        try:
            while (pending or in_flight) and not suspects:
                while pending and len(in_flight) < workers:
                    job = pending.pop()
                    in_flight[pool.submit(_call_pickled, fn, job)] = job
                done, _ = wait(in_flight, return_when=FIRST_COMPLETED)
                for future in done:
                    job = in_flight.pop(future)
                    try:
                        result = pickle.loads(future.result())
                    except BrokenProcessPool:
                        suspects.append(job)
                        continue
                    yield job, result
            if suspects:  # the pool is broken: every job still in flight fails with it, some completed first
                for future in wait(in_flight).done:
                    try:
                        yield in_flight[future], pickle.loads(future.result())
                    except BrokenProcessPool:
                        suspects.append(in_flight[future])
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        for job in suspects:
            result = _isolated(fn, job)
            if isinstance(result, WorkerDeath):
                log.warning("%s on job %s", result, _job_name(job))
            yield job, result


def _job_name(job: Any) -> str:
    return str(job[1]) if isinstance(job, tuple) and len(job) > 1 else str(job)
