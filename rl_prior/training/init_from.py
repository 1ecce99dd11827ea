"""``init_from=RUN``: a new run starts from a trained run's weights (fine-tuning, e.g. a simulator run on real
logs), with its own optimiser and learning-rate schedule, fresh.

The policy's weights are RUN's, so the model must be RUN's: every field of the built ``ModelConfig`` (input
shapes included) must equal the one RUN's checkpoint records, else the fields are named and nothing runs. The
critic (``baseline=critic``) is RUN's where RUN has one of the same shapes, else freshly initialised (logged).
The start is applied only when a run starts fresh; a resumed run continues its own checkpoint.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from rl_prior.training.checkpoint import CHECKPOINT, load_checkpoint, module_weights
from rl_prior.training.resume import check_model_config

log = logging.getLogger(__name__)


def init_from_run(model: torch.nn.ModuleDict, run_dir: str | Path, built: Mapping[str, Any]) -> dict[str, Any]:
    """Load RUN's (``run_dir``) policy weights, and its critic's where the shapes match, into ``model`` (a
    ``{"policy", "critic"?}`` ``ModuleDict``); ``built`` is ``asdict`` of the new run's ``ModelConfig``.
    Returns what the new run's checkpoint records: RUN's directory, step, experiment and what was loaded."""
    path = Path(run_dir) / CHECKPOINT
    state = load_checkpoint(path)
    if state is None:
        raise FileNotFoundError(f"init_from={run_dir}: no checkpoint at {path} (train that run first)")
    if "model_config" not in state:
        raise ValueError(f"init_from={run_dir}: {path} records no model config, so its weights cannot be checked")
    check_model_config(state["model_config"], built, f"init_from={run_dir}")
    model["policy"].load_state_dict(module_weights(state, "policy"))
    loaded = ["policy"]
    if "critic" in model:
        own, theirs = model["critic"].state_dict(), module_weights(state, "critic")
        if theirs.keys() == own.keys() and all(theirs[k].shape == own[k].shape for k in own):
            model["critic"].load_state_dict(theirs)
            loaded.append("critic")
        else:
            log.info("init_from=%s: no critic of the same shapes there; the critic starts fresh", run_dir)
    log.info("init_from=%s: started from its step-%d %s weights; optimiser fresh", run_dir, state["step"], loaded)
    experiment = state["config"].get("experiment")
    return {"run_dir": str(run_dir), "step": int(state["step"]), "experiment": experiment, "loaded": loaded}
