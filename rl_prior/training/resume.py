"""Checks before a run starts or resumes: a config that can run, the same config and data as the checkpoint
(naming what differs, allowing what is harmless), and logs cut back to the resumed step.

- ``validate_config``: steps and intervals >= 1, the estimator's sample count S within what it needs.
- ``check_resume``: the config keys that differ from the checkpoint's, except ``HARMLESS_KEYS`` and more
  ``optim.steps``; the data: the sample cache's key (the input files' sizes and times, the sample config).
- ``truncate_csv_logs``: a resumed run re-logs the steps after its checkpoint; the rows past it are dropped.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rl_prior.training.schedule import SCHEDULES

# Keys a resumed run may change: display, evaluation at the end, cache-building processes, where the cache
# lives (the data itself is checked by its key), and whether to resume.
HARMLESS_KEYS = frozenset(
    {"progress", "evaluate", "eval_samples", "eval_figures", "resume", "data.workers", "data.cache_root"}
)


def validate_config(cfg: Any) -> None:
    """Raise ``ValueError`` naming every field of a ``TrainConfig`` that cannot run, before any work."""
    problems = []
    for name, value in (
        ("optim.steps", cfg.optim.steps),
        ("checkpoint_every", cfg.checkpoint_every),
        ("log_every", cfg.log_every),
        ("data.batch_size", cfg.data.batch_size),
        ("eval_samples", cfg.eval_samples),
    ):
        if value < 1:
            problems.append(f"{name}={value} must be >= 1")
    for name, value in (
        ("optim.warmup_steps", cfg.optim.warmup_steps),
        ("eval_every", cfg.eval_every),
    ):
        if value < 0:
            problems.append(f"{name}={value} must be >= 0")
    for name, value in (("eval_curve_actors", cfg.eval_curve_actors), ("eval_curve_samples", cfg.eval_curve_samples)):
        if value < 1:
            problems.append(f"{name}={value} must be >= 1")
    if cfg.optim.schedule not in SCHEDULES:
        problems.append(f"optim.schedule={cfg.optim.schedule!r} must be one of {SCHEDULES}")
    if not 0 < cfg.optim.min_lr_ratio <= 1:
        problems.append(f"optim.min_lr_ratio={cfg.optim.min_lr_ratio} must be in (0, 1]")
    for name in ("prior_logit_weight", "prior_scale_tril_weight"):
        if not 0 <= getattr(cfg.objective, name) <= 1:
            problems.append(f"objective.{name}={getattr(cfg.objective, name)} must be in [0, 1]")
    if not 0 <= cfg.data.val_fraction < 1:
        problems.append(f"data.val_fraction={cfg.data.val_fraction} must be in [0, 1)")
    # The estimator's own options are checked by ``EstimatorConfig``; here what spans sections.
    e = cfg.objective.estimator
    if cfg.objective.prior == "reinforce" and e.rao_blackwell_modes and e.num_samples % cfg.model.num_modes:
        problems.append(
            f"rao_blackwell_modes needs num_samples a multiple of model.num_modes={cfg.model.num_modes}, "
            f"got {e.num_samples}"
        )
    if problems:
        raise ValueError("invalid config: " + "; ".join(problems))


def flatten(d: Mapping, prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}} -> {"a.b": 1}``."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def config_diff(saved: Mapping, current: Mapping) -> dict[str, tuple[Any, Any]]:
    """Dotted keys whose values differ: ``{key: (saved, current)}`` (a key missing on one side is ``None``)."""
    a, b = flatten(saved), flatten(current)
    return {k: (a.get(k), b.get(k)) for k in sorted(a.keys() | b.keys()) if a.get(k) != b.get(k)}


def check_resume(state: Mapping, config: Mapping, cache_path: str, checkpoint: str | Path) -> None:
    """Raise ``ValueError`` if the run in ``config`` (a plain dict) cannot continue the checkpoint ``state``:
    a differing key other than ``HARMLESS_KEYS``, ``optim.steps`` below the step reached, or other data (the
    cache folder's name is ``<source>-<key>``, so the same data under another cache root is accepted)."""
    diff = config_diff(state["config"], config)
    steps = diff.pop("optim.steps", None)
    if steps is not None and steps[1] is not None and steps[1] < state["step"]:
        raise ValueError(f"{checkpoint}: optim.steps={steps[1]} but the checkpoint is already at step {state['step']}")
    bad = {k: v for k, v in diff.items() if k not in HARMLESS_KEYS}
    if bad:
        named = ", ".join(f"{k}: {old!r} -> {new!r}" for k, (old, new) in bad.items())
        raise ValueError(f"{checkpoint}: written by a different config ({named}); use another run_dir or resume=false")
    saved = state.get("cache_path")
    if saved is not None and Path(saved).name != Path(cache_path).name:
        raise ValueError(
            f"{checkpoint}: trained on the samples of {saved}, but this run's data is {cache_path} (the input "
            "files or the sample config changed); use another run_dir or resume=false"
        )


def truncate_csv_logs(run_dir: str | Path, step: int) -> int:
    """Drop the rows after ``step`` from the CSV scalar logs under ``run_dir`` (``step,value`` lines, as
    TorchRL's ``CSVLogger`` writes them); returns how many rows were dropped."""
    dropped = 0
    for csv in Path(run_dir).rglob("scalars/*.csv"):
        lines = csv.read_text().splitlines(keepends=True)
        keep = [line for line in lines if line.strip() and int(float(line.split(",", 1)[0])) <= step]
        if len(keep) != len(lines):
            dropped += len(lines) - len(keep)
            tmp = csv.with_name(csv.name + ".tmp")
            tmp.write_text("".join(keep))
            tmp.replace(csv)
    return dropped
