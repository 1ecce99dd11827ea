"""Where things live: the Hydra configs, the sample cache, the real data.

A source checkout (``pyproject.toml`` beside the package) keeps its configs in the top-level ``configs/`` and its
cache in ``.cache/``; an install from a wheel reads the copy of the configs the wheel carries
(``rl_prior/configs/``, see ``setup.py``) and caches under ``$XDG_CACHE_HOME/rl_prior``.

The Argoverse 2 samples are read in place, never copied: the data root is ``$RL_PRIOR_DATA_ROOT`` when set,
else ``../shared/data/av2`` relative to the repository root (the layout of this project's workplace), and any
config may override it. The Waymo Open Motion data likewise: ``$RL_PRIOR_WOMD_ROOT``, else
``../shared/data/womd``.
"""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_AV2_ROOT = REPO_ROOT.parent / "shared" / "data" / "av2"
DEFAULT_WOMD_ROOT = REPO_ROOT.parent / "shared" / "data" / "womd"
SOURCE_CHECKOUT = (REPO_ROOT / "pyproject.toml").is_file()


def config_dir() -> Path:
    """The Hydra config directory: the checkout's ``configs/``, else the installed package's copy."""
    path = REPO_ROOT / "configs" if SOURCE_CHECKOUT else Path(__file__).resolve().parent / "configs"
    if not (path / "train.yaml").is_file():
        raise FileNotFoundError(f"{path}: no train.yaml; the install is incomplete (reinstall rl_prior)")
    return path


def cache_home() -> Path:
    """Where caches go by default: the checkout's ``.cache/``, else ``$XDG_CACHE_HOME/rl_prior`` (a wheel's
    install directory may be read-only)."""
    if SOURCE_CHECKOUT:
        return REPO_ROOT / ".cache"
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "rl_prior"


def av2_root(override: str | os.PathLike | None = None) -> Path:
    """The Argoverse 2 data root: ``override``, else ``$RL_PRIOR_DATA_ROOT``, else ``../shared/data/av2``."""
    if override is not None:
        return Path(override).expanduser().resolve()
    env = os.environ.get("RL_PRIOR_DATA_ROOT")
    if env:
        return Path(env).expanduser().resolve()
    return DEFAULT_AV2_ROOT


def womd_root(override: str | os.PathLike | None = None) -> Path:
    """The WOMD data root (a download, a folder of shards or one file): ``override``, else
    ``$RL_PRIOR_WOMD_ROOT``, else ``../shared/data/womd``."""
    if override is not None:
        return Path(override).expanduser().resolve()
    env = os.environ.get("RL_PRIOR_WOMD_ROOT")
    return Path(env).expanduser().resolve() if env else DEFAULT_WOMD_ROOT
