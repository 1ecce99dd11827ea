"""The one-step forecasting environments.

- ``PriorForecastEnv``: TorchRL ``EnvBase``, stateless and batched (``[B]`` actors or ``[S, B]`` samples).
- ``PriorForecastGymEnv``: one actor as a ``gymnasium.Env``, registered on import as
  ``rl_prior/PriorForecast-v0``; it shares the reward function and the sample checks of the TorchRL env.
"""

from envs.gym_env import GYM_ID, PriorForecastGymEnv, register_gym_env
from envs.prior_forecast import PriorForecastEnv, broadcast_to_samples
from envs.sample_contract import SampleContract
from rl_prior.rewards import WaypointReward

register_gym_env()

__all__ = [
    "GYM_ID",
    "PriorForecastEnv",
    "PriorForecastGymEnv",
    "SampleContract",
    "WaypointReward",
    "broadcast_to_samples",
    "register_gym_env",
]
