"""rl_prior: prior knowledge for multimodal motion forecasting as a TorchRL policy-gradient problem.

Implements Casas et al., "The Importance of Prior Knowledge in Precise Multimodal Prediction" (IROS 2020).
See ``README.md`` for the paper -> code map.
"""

__version__ = "0.1.0"
