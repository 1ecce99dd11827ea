"""Advisory file locks (``fcntl.flock``) that name their holder: one writer per cache build or run directory.

The lock file holds the holder's pid, host and start time, so a second writer can say who it waits for or
who it refuses. The lock is released by the kernel when the holder exits, ``kill -9`` included, so a stale
lock file never blocks anyone (its text is only a name). Local filesystems only: ``flock`` over NFS is not
guaranteed.
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

log = logging.getLogger(__name__)


class LockHeldError(RuntimeError):
    """Another process holds the lock; the message names it and the lock file."""


def _holder(f: IO[str]) -> str:
    f.seek(0)
    try:
        h = json.loads(f.read() or "{}")
    except json.JSONDecodeError:
        return "an unknown process"
    return f"pid {h.get('pid')} on {h.get('host')} (since {h.get('since')})" if h else "an unknown process"


@contextmanager
def file_lock(path: str | Path, what: str, wait: bool = True, timeout_s: float | None = None) -> Iterator[None]:
    """Hold an exclusive lock on ``path`` (created if needed) for the ``with`` block.

    Args:
        what: what the lock guards, for messages ("sample cache /x", "run directory /y").
        wait: when another process holds it, wait for it (logging who), else raise ``LockHeldError`` at once.
        timeout_s: with ``wait``, give up after this long with ``LockHeldError`` (None: wait indefinitely).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(f)
            if not wait:
                raise LockHeldError(f"{what} is in use by {holder} (lock {path})") from None
            log.warning("%s is in use by %s: waiting for it (lock %s)", what, holder, path)
            deadline = None if timeout_s is None else time.monotonic() + timeout_s
            while True:
                try:
                    fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if deadline is not None and time.monotonic() > deadline:
                        raise LockHeldError(
                            f"{what} is still in use by {holder} after {timeout_s:g} s (lock {path})"
                        ) from None
                    time.sleep(0.2)
        f.seek(0)
        f.truncate()
        f.write(json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "since": time.strftime("%FT%T")}))
        f.flush()
        try:
            yield
        finally:
            f.seek(0)
            f.truncate()
            f.flush()
            fcntl.flock(f, fcntl.LOCK_UN)
