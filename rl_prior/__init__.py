"""rl_prior: prior knowledge for multimodal motion forecasting as a TorchRL policy-gradient problem.

Implements Casas et al., "The Importance of Prior Knowledge in Precise Multimodal Prediction" (IROS 2020).
See ``README.md`` for the paper -> code map.
"""

import os
import sys

__version__ = "0.1.0"

# OpenMP reads its wait policy once, when torch loads it: passive threads sleep between parallel regions
# instead of spinning against a core another process keeps busy (rl_prior.training.threads). A policy the
# user set stands; after torch is loaded, setting it would change nothing here and only mislead children.
if "torch" not in sys.modules:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
OMP_WAIT_POLICY_AT_TORCH_LOAD: str = os.environ.get("OMP_WAIT_POLICY", "")
"""The ``OMP_WAIT_POLICY`` torch's OpenMP runs with in this process (as far as this import can tell)."""
