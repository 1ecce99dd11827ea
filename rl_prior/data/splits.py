"""Which scenarios train and which evaluate: the official AV2 splits of a full download, or a random split.

``data.splits=[train, val]`` trains on the scenarios of the first official split and evaluates on those of the
second (the split of a scenario is its folder's parent: ``<root>/<split>/<id>/``). Without it, a full download
(scenarios with samples from more than one official split) uses the official ``[train, val]`` (logged), and
refuses, naming ``data.splits``, when it lacks either: a random split would mix the official ones. Otherwise
scenarios are held out at random (``val_fraction``, split by scenario, not actor). When nothing can be held
out the reason is returned and logged, so a run without evaluation says why.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import Tensor

from rl_prior.data.av2_layout import SPLITS
from rl_prior.data.womd.reader import split_of as womd_split_of

log = logging.getLogger(__name__)


def official_split(item: str) -> str:
    """The official split of an item: an AV2 scenario folder's parent's name when official, a WOMD record's
    split folder (``training/`` -> ``train``, ``validation/`` -> ``val``, ``testing/`` -> ``test``), else ``""``."""
    parent = Path(str(item)).parent.name
    return parent if parent in SPLITS else womd_split_of(str(item))


def split_samples(
    scenario_index: Tensor,
    items: Sequence[str],
    splits: Sequence[str] | None,
    val_fraction: float,
    seed: int,
) -> tuple[Tensor, Tensor, str]:
    """``(train sample indices, evaluation sample indices, why there is no evaluation or "")``.

    Args:
        scenario_index: ``[N]`` each sample's scenario (an index into ``items``).
        items: the cache's items (``manifest["items"]``), one per scenario.
        splits: ``(train split, evaluation split)`` of a full AV2 download, or None: the official
            ``(train, val)`` when the scenarios come from several official splits, else a random split.
    """
    scenarios = torch.unique(scenario_index)
    if not splits:
        present = sorted({official_split(items[int(s)]) for s in scenarios} - {""})
        if len(present) > 1:  # a full download: a random split would mix its official splits
            if not {"train", "val"} <= set(present):
                raise ValueError(
                    f"the scenarios with samples come from the official splits {present}: set data.splits=[train "
                    f"split, evaluation split] (a random split would mix them)"
                )
            splits = ("train", "val")
            log.info("a full AV2 download: training on its official 'train' split, evaluating on 'val' (data.splits)")
    if splits:
        if len(splits) != 2 or any(s not in SPLITS for s in splits):
            raise ValueError(f"data.splits must be [train split, evaluation split] out of {SPLITS}, got {list(splits)}")
        of = [official_split(items[int(s)]) for s in scenarios]
        chosen = [scenarios[[o == name for o in of]] for name in splits]
        found = sorted({o or "<none>" for o in of})
        if len(chosen[0]) == 0:
            raise ValueError(
                f"data.splits={list(splits)}: no training samples from split {splits[0]!r}; the cached scenarios "
                f"with samples are in {found} (a full download is laid out <root>/train|val|test/<id>/, "
                "WOMD's <root>/training|validation/*.tfrecord-*)"
            )
        train_scenarios, val_scenarios = chosen
    else:
        g = torch.Generator().manual_seed(seed)
        perm = scenarios[torch.randperm(len(scenarios), generator=g)]
        n_val = max(1, round(val_fraction * len(scenarios))) if len(scenarios) > 1 and val_fraction > 0 else 0
        val_scenarios, train_scenarios = perm[:n_val], perm[n_val:]
    is_val = torch.isin(scenario_index, val_scenarios)
    is_train = torch.isin(scenario_index, train_scenarios)
    why = ""
    if not is_val.any():
        if splits:
            why = f"split {splits[1]!r} has no scenario with samples (found {found})"
        elif val_fraction <= 0:
            why = "data.val_fraction is 0"
        else:
            why = (
                f"the source yielded {len(scenarios)} scenario(s) with samples; holding one out needs at least 2 "
                "(or data.splits=[train,val] on a full AV2 download)"
            )
        log.warning("no evaluation will be made: %s", why)
    return torch.nonzero(is_train).squeeze(-1), torch.nonzero(is_val).squeeze(-1), why
