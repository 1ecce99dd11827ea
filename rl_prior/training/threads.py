"""How many torch CPU threads a run uses, and how they wait: ``threads=0`` (the default, "auto") is the cores
this process may use, and OpenMP's threads sleep rather than spin between parallel regions.

Two intra-op threads on a two-core machine where another process keeps one core busy ran 5-10x slower than
one thread (issue 20 row 7): at the end of every parallel region OpenMP's threads spin-wait, against the busy
core. ``import rl_prior`` therefore sets ``OMP_WAIT_POLICY=PASSIVE`` (unless it is set, or torch was imported
first: OpenMP reads it once, when torch loads it), and the threads sleep instead; the thread count stays the
usable cores (the CPU affinity mask, capped by a cgroup CPU quota; shared out among torchrun's processes on
the machine), so a quiet two-core machine runs the main job with 2 threads, as before, and its digits are
unchanged. The count does not follow the load: another
count gives other float sums, and a run's digits would then depend on what else ran when it started.
Measured: ``python benchmarks/train_step.py --load`` (BENCHMARKS.md).
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path

import rl_prior

log = logging.getLogger(__name__)

AUTO = 0
"""``TrainConfig.threads`` value asking for ``usable_cores()``."""


def usable_cores() -> int:
    """The cores this process may run on: its affinity mask, capped by a cgroup v2 CPU quota (a container's
    ``--cpus``), at least 1."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    quota = Path("/sys/fs/cgroup/cpu.max")
    if quota.is_file():
        limit, _, period = quota.read_text().partition(" ")
        if limit != "max" and period.strip():
            cores = min(cores, math.ceil(int(limit) / int(period)))
    return max(1, cores)


def passive_wait() -> bool:
    """Whether OpenMP's threads in this process sleep between parallel regions (``OMP_WAIT_POLICY`` was
    PASSIVE when torch loaded OpenMP)."""
    return rl_prior.OMP_WAIT_POLICY_AT_TORCH_LOAD.upper() == "PASSIVE"


def resolve_threads(requested: int) -> int:
    """``requested`` (>= 1) as is, or for ``AUTO`` the usable cores shared out among the processes torchrun
    started on this machine (``LOCAL_WORLD_SIZE``; at least 1 each); warns when several threads will
    spin-wait (torch was loaded with another wait policy)."""
    threads = requested
    if requested == AUTO:
        processes = int(os.environ.get("LOCAL_WORLD_SIZE", "1"))
        threads = max(1, usable_cores() // processes)
        log.info(
            "threads=auto: %d torch thread(s) of %d usable core(s), %d process(es)", threads, usable_cores(), processes
        )
    if threads > 1 and not passive_wait():
        log.warning(
            "%d torch threads with OMP_WAIT_POLICY=%s: they spin-wait, and run several times slower while another "
            "process keeps a core busy; start with OMP_WAIT_POLICY=PASSIVE (import rl_prior before torch sets "
            "it), or threads=1 on a shared machine",
            threads,
            rl_prior.OMP_WAIT_POLICY_AT_TORCH_LOAD or "<unset>",
        )
    return threads
