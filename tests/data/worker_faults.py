"""Workers that die, for the crash-safe pool's tests: module-level (spawned workers import them by name) and
light (no import beyond what the sample producers need)."""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator
from contextlib import contextmanager

DIES_BY_SIGKILL = 3
DIES_BY_ABORT = 5
TRAIN_LANE_SEGMENTS = 53  # the AV2 train sample's map: its scenario is the one whose worker dies


def square_or_die(x: int) -> int:
    """``x * x``, except that the process kills itself on one item (as the OOM killer) and aborts on another
    (as pyarrow's C++ ``std::length_error`` did)."""
    if x == DIES_BY_SIGKILL:
        os.kill(os.getpid(), signal.SIGKILL)
    if x == DIES_BY_ABORT:
        os.abort()
    return x * x


def priors_or_die(graph, signal_states, sdv, sdv_future, grid):  # noqa: ANN001, ANN201 (a PriorFactory)
    """``empty_priors``, except that the worker building the AV2 train sample is killed (SIGKILL)."""
    from .test_samples import empty_priors  # here: the other helpers' workers need not import it

    if len(graph.segments) == TRAIN_LANE_SEGMENTS:
        os.kill(os.getpid(), signal.SIGKILL)
    return empty_priors(graph, signal_states, sdv, sdv_future, grid)


@contextmanager
def deadline(seconds: int) -> Iterator[None]:
    """Fail with ``TimeoutError`` instead of hanging (the build hung forever on main when a worker died)."""

    def expire(signum: int, frame: object) -> None:
        raise TimeoutError(f"still running after {seconds} s: hung")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
