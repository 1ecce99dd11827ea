"""Checks before a run starts or resumes: a config that can run, the same config and data as the checkpoint
(naming what differs, allowing what is harmless), and logs cut back to the resumed step.

- ``validate_config``: steps and intervals >= 1, the estimator's sample count S within what it needs.
- ``check_resume``: the config keys that differ from the checkpoint's, except ``HARMLESS_KEYS`` and more
  ``optim.steps``; the data: its identity (below), then the sample cache's key (the sample config too).
- The data identity, one concept for resume and evaluate: ``data_identity`` records the scenarios a run
  trained on and held out (each named by its folder under the data root, or its simulator number, with the
  cache's fingerprint of its files: names, sizes, modification times) and the data root; ``data_changes``
  compares a recorded identity with the data now, naming a new root and the scenarios missing, changed or
  added. Resume refuses any change; ``recorded_split`` (evaluate) scores exactly the recorded held-out
  scenarios, ignoring added ones (and saying so), and refuses when one of them is missing or changed.
- ``check_model_config``: a model built now against a checkpoint's (evaluate on other data, ``init_from``).
- ``truncate_csv_logs``: a resumed run re-logs the steps after its checkpoint; the rows past it are dropped.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import torch

from rl_prior import keys
from rl_prior.config import upgrade
from rl_prior.training.data import RunData
from rl_prior.training.schedule import SCHEDULES

log = logging.getLogger(__name__)

# Keys a resumed run may change: display, evaluation at the end, cache-building processes, where the cache
# lives (the data itself is checked by its key), whether to resume, and the training processes (auto resumes
# with the checkpoint's count; another count continues the same run with other float sums, as threads do).
HARMLESS_KEYS = frozenset(
    {"progress", "evaluate", "eval_samples", "eval_figures", "resume", "data.workers", "data.cache_root", "processes"}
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
        ("threads", cfg.threads),
        ("processes", cfg.processes),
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


def check_model_config(saved: Mapping, built: Mapping, what: str) -> None:
    """Raise ``ValueError`` naming every field where the model config ``built`` (``asdict`` of the
    ``ModelConfig`` a run builds, its input shapes included) differs from ``saved`` (a checkpoint's
    ``model_config``): the weights of one cannot be loaded into the other. ``what`` says who asks."""
    diff = config_diff(saved, built)
    if diff:
        named = ", ".join(f"{k}: {old!r} -> {new!r}" for k, (old, new) in diff.items())
        raise ValueError(f"{what}: the model differs from the checkpoint's ({named}); its weights do not fit")


def _scenario_names(data: RunData) -> list[str]:
    """Per cache item, the name a data identity gives it: its folder relative to the data root (the same
    scenario under a moved root keeps its name), or the simulator's scenario number."""
    manifest = data.samples.manifest
    root = manifest["source"].get("root")
    names = []
    for item in manifest["items"]:
        path = Path(item)
        names.append(str(path.relative_to(root)) if root and path.is_relative_to(root) else str(item))
    return names


def scenario_fingerprints(data: RunData, index: torch.Tensor) -> dict[str, str]:
    """``{scenario name: fingerprint of its files}`` of the scenarios with samples among ``index`` (the
    fingerprint is ``""`` for a generated source: its config identifies it)."""
    manifest = data.samples.manifest
    names = _scenario_names(data)
    inputs = manifest.get("inputs") or [""] * len(names)
    scenarios = torch.unique(data.samples.get(keys.SCENARIO_INDEX)[index]).tolist()
    return {names[s]: inputs[s] for s in scenarios}


def data_identity(data: RunData) -> dict[str, Any]:
    """What a checkpoint records of its data: the source kind and root, and ``{scenario: fingerprint}`` of
    the scenarios trained on (``"train"``) and held out (``"held_out"``)."""
    source = data.samples.manifest["source"]
    return {
        "kind": source["kind"],
        "root": source.get("root"),
        "train": scenario_fingerprints(data, data.train_index),
        "held_out": scenario_fingerprints(data, data.val_index),
    }


@dataclass(frozen=True)
class DataChanges:
    """How the data now differs from a recorded identity (each list: scenario names, sorted)."""

    root: tuple[str | None, str | None] | None  # (recorded, now) when the data root moved
    missing: list[str]  # recorded scenarios with no samples now (deleted, renamed, or now failing to load)
    changed: list[str]  # recorded scenarios whose files changed (size or modification time)
    added: list[str]  # scenarios with samples now that the run neither trained on nor held out

    def describe(self) -> str:
        """What changed, in words: the root, then up to 3 names per kind of change."""
        parts = [f"the data root was {self.root[0]}, now {self.root[1]}"] if self.root else []
        for what, names in (("missing", self.missing), ("changed", self.changed), ("added", self.added)):
            if names:
                more = f" and {len(names) - 3} more" if len(names) > 3 else ""
                parts.append(f"{len(names)} scenario(s) {what} ({', '.join(names[:3])}{more})")
        return "; ".join(parts)


def data_changes(recorded: Mapping[str, str], recorded_root: str | None, data: RunData) -> DataChanges:
    """Compare the recorded ``{scenario: fingerprint}`` (and root) with the scenarios of ``data`` now."""
    now = scenario_fingerprints(data, torch.arange(len(data.samples)))
    root = data.samples.manifest["source"].get("root")
    return DataChanges(
        root=(recorded_root, root) if recorded_root != root else None,
        missing=sorted(recorded.keys() - now.keys()),
        changed=sorted(k for k in recorded.keys() & now.keys() if recorded[k] != now[k]),
        added=sorted(now.keys() - recorded.keys()),
    )


def recorded_split(data: RunData, state: Mapping, checkpoint: str | Path) -> RunData:
    """``data`` split as the checkpoint ``state`` records: exactly its held-out scenarios are held out, and
    only its training ones train. Scenarios added since are left out (logged); a new data root, or a held-out
    scenario missing or changed, raises ``ValueError`` naming it. A checkpoint written before identities were
    recorded is accepted only on the very sample cache it trained on (its split is then redrawn the same)."""
    recorded = state.get("data")
    if recorded is None:
        saved = state.get("cache_path")
        if saved is not None and Path(saved).name != Path(data.cache_path).name:
            raise ValueError(
                f"{checkpoint}: trained on the samples of {saved}, but the data now make {data.cache_path} (input "
                "files added, removed or changed), and this checkpoint (older than recorded held-out scenarios) "
                "cannot say which it held out; restore the data it trained on"
            )
        return data
    held_out, train = recorded["held_out"], recorded["train"]
    changes = data_changes({**train, **held_out}, recorded["root"], data)
    bad = DataChanges(
        changes.root, [m for m in changes.missing if m in held_out], [c for c in changes.changed if c in held_out], []
    )
    if bad.root or bad.missing or bad.changed:
        raise ValueError(
            f"{checkpoint}: the held-out data changed since training: {bad.describe()}; the run can only be "
            "scored on the scenarios it held out: restore them (or point RL_PRIOR_DATA_ROOT / data.root back)"
        )
    if changes.added or changes.missing or changes.changed:
        log.warning(
            "%s: scoring exactly the %d held-out scenario(s) recorded in the checkpoint, not the data as it is now: %s",
            checkpoint,
            len(held_out),
            changes.describe(),
        )
    names = _scenario_names(data)
    scenario = data.samples.get(keys.SCENARIO_INDEX)

    def where(wanted: Mapping[str, str]) -> torch.Tensor:
        chosen = torch.tensor([i for i, name in enumerate(names) if name in wanted], dtype=scenario.dtype)
        return torch.nonzero(torch.isin(scenario, chosen)).squeeze(-1)

    return replace(data, train_index=where(train), val_index=where(held_out))


def check_resume(
    state: Mapping, config: Mapping, cache_path: str, checkpoint: str | Path, data: RunData | None = None
) -> None:
    """Raise ``ValueError`` if the run in ``config`` (a plain dict) cannot continue the checkpoint ``state``:
    a differing key other than ``HARMLESS_KEYS``, ``optim.steps`` below the step reached, or other data: any
    ``data_changes`` against the recorded identity (when ``data`` is given and the checkpoint has one), or
    another sample cache (its folder's name is ``<source>-<key>``, so the same data under another cache root
    is accepted)."""
    diff = config_diff(upgrade(state["config"]), config)  # an older run: its keys where they are now
    steps = diff.pop("optim.steps", None)
    if steps is not None and steps[1] is not None and steps[1] < state["step"]:
        raise ValueError(f"{checkpoint}: optim.steps={steps[1]} but the checkpoint is already at step {state['step']}")
    bad = {k: v for k, v in diff.items() if k not in HARMLESS_KEYS}
    if bad:
        named = ", ".join(f"{k}: {old!r} -> {new!r}" for k, (old, new) in bad.items())
        raise ValueError(f"{checkpoint}: written by a different config ({named}); use another run_dir or resume=false")
    recorded = state.get("data")
    if data is not None and recorded is not None:
        changes = data_changes({**recorded["train"], **recorded["held_out"]}, recorded["root"], data)
        if changes.root or changes.missing or changes.changed or changes.added:
            raise ValueError(
                f"{checkpoint}: the data changed since this run started: {changes.describe()}; use another "
                "run_dir or resume=false"
            )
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
