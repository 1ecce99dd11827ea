"""The predictor (encoders, graph propagation, MTP head) as a TorchRL policy."""

from rl_prior.models.predictor import (
    POLICY_IN_KEYS,
    RECONSTRUCTION_LOGITS,
    ForecastNet,
    ModelConfig,
    make_actor,
    make_policy,
    scene_ids,
)

__all__ = [
    "POLICY_IN_KEYS",
    "RECONSTRUCTION_LOGITS",
    "ForecastNet",
    "ModelConfig",
    "make_actor",
    "make_policy",
    "scene_ids",
]
