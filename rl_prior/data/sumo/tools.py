"""SUMO's command-line tools (netgenerate, netconvert) from the ``eclipse-sumo`` wheel, with clear errors.

The wheel ships the binaries under ``sumo.SUMO_HOME/bin``; ``$SUMO_HOME`` overrides it (a system install).
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path


class SumoError(ValueError):
    """SUMO rejected its input (a bad network, a route it cannot drive, a failed tool run); the message names
    the tool, the input and SUMO's own error. A ``ValueError``, so a failed scenario is skipped and counted."""


class SumoNotInstalledError(RuntimeError):
    """The SUMO binaries or Python bindings are missing: nothing can be simulated, so this is not skipped."""


def sumo_home() -> Path:
    """``$SUMO_HOME`` when set, else the ``eclipse-sumo`` wheel's data directory."""
    if os.environ.get("SUMO_HOME"):
        return Path(os.environ["SUMO_HOME"])
    try:
        import sumo
    except ImportError as err:
        raise SumoNotInstalledError(
            "SUMO is not installed: `pip install eclipse-sumo libsumo sumolib` (or set $SUMO_HOME)"
        ) from err
    return Path(sumo.SUMO_HOME)


def binary(name: str) -> Path:
    """Path of SUMO tool ``name`` (``netgenerate``, ``netconvert``, ``sumo``, ...)."""
    path = sumo_home() / "bin" / name
    if not path.is_file():
        raise SumoNotInstalledError(f"SUMO binary {name!r} not found at {path} (SUMO_HOME={sumo_home()})")
    return path


def run_tool(name: str, args: list[str], what: str) -> None:
    """Run SUMO tool ``name`` with ``args``; a failure raises ``SumoError`` naming ``what`` and SUMO's message."""
    cmd = [str(binary(name)), *args]
    env = {**os.environ, "SUMO_HOME": str(sumo_home())}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if proc.returncode != 0:
        msg = "\n".join(line for line in (proc.stderr + proc.stdout).splitlines() if "Error" in line) or proc.stderr
        raise SumoError(f"{name} failed on {what} (exit {proc.returncode}): {msg.strip()[:2000]}")
