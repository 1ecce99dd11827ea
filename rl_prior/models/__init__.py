"""The predictor (encoders, graph propagation, MTP head) as a TorchRL policy, and the critic baseline."""

from rl_prior.models.critic import HistoryCritic, make_critic
from rl_prior.models.predictor import (
    POLICY_IN_KEYS,
    RECONSTRUCTION_LOGITS,
    ForecastNet,
    ModelConfig,
    make_actor,
    make_policy,
    policy_in_keys,
    scene_ids,
)

__all__ = [
    "POLICY_IN_KEYS",
    "RECONSTRUCTION_LOGITS",
    "ForecastNet",
    "HistoryCritic",
    "ModelConfig",
    "make_actor",
    "make_critic",
    "make_policy",
    "policy_in_keys",
    "scene_ids",
]
