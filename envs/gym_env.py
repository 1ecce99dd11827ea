"""One actor as a ``gymnasium.Env``: for tools that speak gymnasium, and for TorchRL's ``GymEnv`` wrapper.

Same contract as ``PriorForecastEnv`` (``envs.sample_contract``) and the same reward callable; the ground
truth and the prior stay inside the env. An episode: ``reset`` draws an actor (seeded, uniformly) from the
given samples and returns its observation (what the policy reads: ``context`` and ``keys.OBSERVED_META``) as
a nested ``spaces.Dict``; ``step(trajectory [T, 2])`` returns the scalar
reward ``sum_t r_t`` and ``terminated=True``; ``info["waypoint_reward"]`` holds the ``[T]`` terms.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from tensordict import TensorDictBase

from envs.sample_contract import SampleContract, WaypointReward
from rl_prior.grid import RasterGrid
from rl_prior.rewards import REACHABLE_LANES_ONLY, PriorReward

GYM_ID = "rl_prior/PriorForecast-v0"


def register_gym_env() -> None:
    """Register ``PriorForecastGymEnv`` as ``rl_prior/PriorForecast-v0`` (idempotent)."""
    if GYM_ID not in gym.registry:
        gym.register(id=GYM_ID, entry_point="envs.gym_env:PriorForecastGymEnv")


def _box(shape: torch.Size, dtype: torch.dtype) -> spaces.Box:
    np_dtype = torch.empty((), dtype=dtype).numpy().dtype
    if dtype == torch.bool:
        return spaces.Box(low=0, high=1, shape=tuple(shape), dtype=np.bool_)
    if dtype.is_floating_point:
        return spaces.Box(low=-np.inf, high=np.inf, shape=tuple(shape), dtype=np_dtype)
    info = np.iinfo(np_dtype)
    return spaces.Box(low=info.min, high=info.max, shape=tuple(shape), dtype=np_dtype)


class PriorForecastGymEnv(gym.Env):
    """One-step forecasting of one actor drawn from ``samples``.

    Args:
        samples: per-actor samples ``[N]`` (see ``envs.sample_contract``) the actors are drawn from.
        T: number of waypoints of an action.
        grid: the actor-frame raster grid of the ``prior`` masks (default ``RasterGrid()``).
        reward: the waypoint reward callable (default ``PriorReward(grid, REACHABLE_LANES_ONLY)``, paper Eq. 1).

    ``reset(seed=..., options={"actor": i})`` picks actor ``i`` instead of drawing one.

    Examples:
        One actor on a lane 4 m wide along +x, its ground truth down the centre at 5 m/s:

        >>> from tensordict import TensorDict
        >>> from rl_prior import keys
        >>> grid = RasterGrid(x_min=-10, x_max=40, y_min=-10, y_max=10, resolution=1.0)
        >>> future = torch.stack([torch.arange(6.0) * 2.5, torch.zeros(6)], -1)
        >>> samples = TensorDict(
        ...     {keys.HISTORY: torch.zeros(1, 4, 2),
        ...      keys.REACHABLE_MASK: (grid.pixel_centers()[..., 1].abs() < 2).unsqueeze(0),
        ...      keys.FUTURE: future.unsqueeze(0), keys.FUTURE_VALID: torch.ones(1, 6, dtype=torch.bool)},
        ...     batch_size=[1])
        >>> env = gym.make(GYM_ID, samples=samples, T=6, grid=grid)  # registered by ``import envs``
        >>> observation, info = env.reset(seed=0)
        >>> sorted(observation["context"])
        ['history']
        >>> trajectory = future.numpy() + np.array([0.0, 3.0])  # 3 m to the left: off the lane
        >>> env.step(trajectory)[1:4]
        (-6.0, True, False)
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        samples: TensorDictBase,
        T: int,
        grid: RasterGrid | None = None,
        reward: WaypointReward | None = None,
    ) -> None:
        if not isinstance(samples, TensorDictBase):
            raise TypeError(
                f"{GYM_ID}: samples must be a TensorDict of per-actor samples [N] (e.g. SampleDataset(path)[:]), "
                f"got {type(samples).__name__}: gym.make({GYM_ID!r}, samples=..., T=..., grid=...)"
            )
        grid = grid if grid is not None else RasterGrid()
        self.contract = SampleContract(samples, T, grid)
        self.samples = samples.cpu()
        self.reward_fn: WaypointReward = reward if reward is not None else PriorReward(grid, REACHABLE_LANES_ONLY)
        self.observation_space = self._context_space()
        self.action_space = _box(torch.Size((T, 2)), self.contract.action_dtype)
        self._actor: TensorDictBase | None = None  # [1], the current episode's sample

    def _context_space(self) -> spaces.Dict:
        tree: dict[str, Any] = {}
        # nested as the sample is (("context", "history") -> {"context": {"history": Box}}), so the wrapped
        # env's keys are rl_prior.keys' and one policy module serves both environments
        for key in self.contract.observation_keys:
            node = tree
            for part in key[:-1]:
                node = node.setdefault(part, {})
            node[key[-1]] = _box(self.contract.shapes[key], self.contract.dtypes[key])

        def to_space(node: dict[str, Any]) -> spaces.Dict:
            return spaces.Dict({k: to_space(v) if isinstance(v, dict) else v for k, v in node.items()})

        return to_space(tree)

    def _observation(self) -> dict[str, Any]:
        # fresh arrays on every call: gymnasium users keep observations, and must not see them alias
        def to_numpy(td: TensorDictBase) -> dict[str, Any]:
            return {k: to_numpy(v) if isinstance(v, TensorDictBase) else v.numpy().copy() for k, v in td.items()}

        return to_numpy(self._actor[0].select(*self.contract.observation_keys))

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        super().reset(seed=seed)
        n = len(self.samples)
        if options is not None and "actor" in options:
            index = int(options["actor"])
            if not 0 <= index < n:
                raise IndexError(f"options['actor']={index} out of range for {n} samples")
        else:
            index = int(self.np_random.integers(n))
        self._actor = self.samples[index : index + 1]
        self.contract.check_sample(self._actor)
        return self._observation(), {"actor": index}

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        if self._actor is None:
            raise RuntimeError("step() called without an episode: call reset() first (episodes are one step)")
        waypoints = torch.as_tensor(np.asarray(action)).to(self.contract.action_dtype)
        self.contract.check_action(waypoints, torch.Size(()))
        waypoints = waypoints.unsqueeze(0)  # [B=1, T, 2]
        rewards = self.reward_fn(waypoints, self._actor)
        self.contract.check_waypoint_rewards(rewards, waypoints, self.reward_fn)
        observation = self._observation()
        self._actor = None
        return observation, float(rewards.sum()), True, False, {"waypoint_reward": rewards[0].numpy()}
