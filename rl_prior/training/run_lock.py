"""One training process per run directory: an advisory lock (``run_dir/run.lock``) held for the whole run.

Two ``rl-prior train`` into one run dir would both write ``checkpoint.pt.tmp`` and interleave their logs; the
second now fails at once naming the first (pid, host, start time). The kernel drops the lock when the holder
exits, ``kill -9`` included, so resuming after a crash is never blocked.
"""

from __future__ import annotations

from contextlib import ExitStack
from pathlib import Path

from rl_prior.locks import file_lock

RUN_LOCK = "run.lock"


class RunLock:
    """Holds the run directory's lock until ``release()`` (or until the process ends)."""

    def __init__(self, run_dir: str | Path) -> None:
        self._stack = ExitStack()
        self._stack.enter_context(file_lock(Path(run_dir) / RUN_LOCK, f"run directory {run_dir}", wait=False))

    def release(self) -> None:
        self._stack.close()

    def __del__(self) -> None:  # an exception unwinding train() releases it too
        self._stack.close()


def lock_run_dir(run_dir: str | Path) -> RunLock:
    """Take the run directory's lock or raise ``LockHeldError`` naming the process that holds it."""
    return RunLock(run_dir)
