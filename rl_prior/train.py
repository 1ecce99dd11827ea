"""``python -m rl_prior.train [overrides]`` / ``rl-prior train [overrides]`` / ``torchrun ... -m rl_prior.train``.

Hydra composes ``configs/train.yaml`` with an ``experiment=<row>`` file (``configs/experiment/``) onto the typed
schema ``rl_prior.config.TrainConfig``; any field can be overridden, e.g.
``rl-prior train experiment=mtp_only optim.steps=500 data.num_scenarios=200``.
"""

from __future__ import annotations

import logging
import sys

import hydra
from omegaconf import DictConfig, OmegaConf

from rl_prior.config import TrainConfig, register_configs, schema
from rl_prior.paths import config_dir

CONFIG_DIR = str(config_dir())
register_configs()


def to_train_config(cfg: DictConfig) -> TrainConfig:
    """The typed config. Merging onto the schema rejects keys that ``+key=value`` overrides force-added
    (Hydra lets those past the struct flag) with "Key 'x' not in '<Section>'"."""
    plain = OmegaConf.to_container(cfg, resolve=False)  # a plain dict, so the schema checks every key again
    return OmegaConf.to_object(OmegaConf.merge(schema(), plain))


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="train")
def _main(cfg: DictConfig) -> None:
    from rl_prior.training.launch import launch

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    result = launch(to_train_config(cfg))  # one process, or one per core (``processes``)
    if result.metrics is not None:
        from rl_prior.baselines import fallback_note
        from rl_prior.metrics import format_table

        baselines = result.baselines or {}  # constant velocity (and along the lane) beside the trained row
        print(format_table({cfg.experiment: result.metrics, **baselines}) + fallback_note(baselines))


def main(argv: list[str] | None = None) -> int:
    if argv is not None:
        sys.argv = [sys.argv[0], *argv]
    _main()
    return 0


if __name__ == "__main__":
    main()
