"""What a per-actor sample must hold for the one-step environments, checked in one place.

A per-actor sample is a TensorDict of batch shape ``[B]`` (keys in ``rl_prior.keys``):

- the observation, whatever the policy reads: every ``context`` entry and the ``keys.OBSERVED_META``
  entries present (world pose, scenario and time index: the interaction graph's inputs);
- every other key (``prior``, ``ground_truth``, the rest of ``meta``): what only the reward may read. The
  stateless environments carry these entries in the tensordict from ``reset`` to ``step`` as *state*,
  outside the observation, so a policy never sees the ground truth.

``SampleContract`` is built once from an example sample; both ``PriorForecastEnv`` (TorchRL) and
``PriorForecastGymEnv`` (gymnasium) check every sample, action and reward against it, so their error
messages are the same. Inside the training step the value checks of what it computed (the actions, the
rewards, the ground truth again at ``step``) are skipped unless ``RL_PRIOR_DEBUG_CHECKS=1``
(``rl_prior.finite.inner_checks``); the sample's values are checked at ``reset``, always.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.data import Categorical, Composite, TensorSpec, Unbounded

from rl_prior import keys
from rl_prior.finite import all_finite, inner_checks
from rl_prior.grid import RasterGrid
from rl_prior.keys import key_name
from rl_prior.rewards import WaypointReward


def leaf_spec(per_actor: Tensor) -> TensorSpec:
    """Spec of one sample entry from its per-actor value (batch dim removed)."""
    if per_actor.dtype == torch.bool:
        return Categorical(n=2, shape=per_actor.shape, dtype=torch.bool, device=per_actor.device)
    return Unbounded(shape=per_actor.shape, dtype=per_actor.dtype, device=per_actor.device)


class SampleContract:
    """Keys and per-actor shapes every sample must have, taken from an example sample.

    Args:
        example: a per-actor sample, batch shape ``[B]`` with ``B >= 1``.
        T: number of predicted waypoints; the ground truth must have it.
        grid: the actor-frame raster grid; every ``prior`` entry must be a ``[X, Y]`` raster on it.
    """

    def __init__(self, example: TensorDictBase, T: int, grid: RasterGrid) -> None:
        if example.batch_dims != 1 or example.batch_size[0] < 1:
            raise ValueError(f"example sample must have batch shape [B] with B >= 1, got {list(example.batch_size)}")
        if T < 1:
            raise ValueError(f"T (number of waypoints) must be >= 1, got {T}")
        self.T = T
        self.grid = grid
        leaf_keys = list(example.keys(include_nested=True, leaves_only=True))
        self.observation_keys = [
            k for k in leaf_keys if (isinstance(k, tuple) and k[0] == keys.CONTEXT) or k in keys.OBSERVED_META
        ]
        self.state_keys = [k for k in leaf_keys if k not in self.observation_keys]
        if not any(k[0] == keys.CONTEXT for k in self.observation_keys):
            raise KeyError(f"example sample has no '{keys.CONTEXT}' entries: the policy would observe nothing")
        for key in (keys.FUTURE, keys.FUTURE_VALID):
            if key not in self.state_keys:
                raise KeyError(f"example sample lacks '{key_name(key)}': the reward is conditioned on the ground truth")
        # per-actor shapes (batch dim removed), the contract checked at every reset
        self.shapes = {k: example.get(k).shape[1:] for k in leaf_keys}
        self.dtypes = {k: example.get(k).dtype for k in leaf_keys}
        self.action_dtype = example.get(keys.FUTURE).dtype
        for key, expected in ((keys.FUTURE, (T, 2)), (keys.FUTURE_VALID, (T,))):
            if tuple(self.shapes[key]) != expected:
                raise ValueError(
                    f"T mismatch: '{key_name(key)}' has per-actor shape {tuple(self.shapes[key])}, "
                    f"expected {expected} for T={T}"
                )
        for key in self.state_keys:
            if key[0] == keys.PRIOR and tuple(self.shapes[key]) != grid.shape:
                raise ValueError(
                    f"'{key_name(key)}' has per-actor shape {tuple(self.shapes[key])}, expected the raster "
                    f"grid's {grid.shape} ({grid})"
                )
        self.check_ground_truth(example)

    # ---- specs -------------------------------------------------------------------------------------
    def spec(self, sample_keys: list[NestedKey], device: torch.device | None) -> Composite:
        """A per-actor (shape ``[]``) composite spec of the given sample entries."""
        spec = Composite(shape=(), device=device)
        for key in sample_keys:
            spec[key] = leaf_spec(torch.empty(self.shapes[key], dtype=self.dtypes[key], device=device))
        return spec

    # ---- checks ------------------------------------------------------------------------------------
    def check_sample(
        self, sample: TensorDictBase, sample_keys: list[NestedKey] | None = None, *, values: bool = True
    ) -> None:
        """Keys present, with their dtypes and per-actor shapes (after the batch dims); with ``values``, the
        ground truth and the observed features finite.

        ``sample_keys``: the entries to check (default: all of the contract).
        """
        sample_keys = list(self.shapes) if sample_keys is None else sample_keys
        present = set(sample.keys(include_nested=True, leaves_only=True))
        missing = [key_name(k) for k in sample_keys if k not in present]
        if missing:
            raise KeyError(f"sample is missing keys {missing} (needed by the environment's specs and reward)")
        for key in sample_keys:
            value = sample.get(key)
            got, shape = value.shape[sample.batch_dims :], self.shapes[key]
            if value.dtype != self.dtypes[key]:
                expected = self.dtypes[key]
                raise TypeError(f"sample '{key_name(key)}' has dtype {value.dtype}, expected {expected}")
            if got != shape:
                t_hint = f" (T={self.T})" if key in (keys.FUTURE, keys.FUTURE_VALID) else ""
                raise ValueError(
                    f"sample '{key_name(key)}' has per-actor shape {tuple(got)}, expected {tuple(shape)}{t_hint}"
                )
        if not values:
            return
        observed = [k for k in sample_keys if k in self.observation_keys]
        if self.values_pass(sample, keys.FUTURE in sample_keys, observed):
            return
        if keys.FUTURE in sample_keys:  # something failed: the exact checks, naming the key
            self.check_ground_truth(sample)
        self.check_observation_finite(sample, observed)

    @staticmethod
    def values_pass(sample: TensorDictBase, ground_truth: bool, observation_keys: list[NestedKey]) -> bool:
        """Whether ``check_ground_truth`` and ``check_observation_finite`` would pass, in one host sync (the
        reset of every training step runs this): True is certain; False means one of them raises, or a sum
        overflowed and the exact checks decide."""
        ok = []
        if ground_truth:
            future, valid = sample.get(keys.FUTURE), sample.get(keys.FUTURE_VALID)
            ok.append(~(valid & ~torch.isfinite(future).all(-1)).any())
        for key in observation_keys:
            value = sample.get(key)
            if key != keys.RASTER and value.is_floating_point():
                ok.append(torch.isfinite(value.sum()))
        return not ok or bool(torch.stack(ok).all())

    @staticmethod
    def check_observation_finite(sample: TensorDictBase, observation_keys: list[NestedKey]) -> None:
        """A NaN or inf in what the policy reads would poison the whole batch's gradients: refuse it, naming
        the key. (Invalid history steps are stored as finite fill; only the ground truth may hold NaN.) The
        map raster is skipped: the library draws it from bounded channels, and it is the largest entry."""
        for key in observation_keys:
            if key == keys.RASTER:
                continue
            value = sample.get(key)
            if value.is_floating_point() and not all_finite(value):
                bad = (~torch.isfinite(value)).reshape(value.shape[: sample.batch_dims].numel(), -1).any(-1)
                raise ValueError(
                    f"sample '{key_name(key)}' has non-finite values (NaN or inf) for {int(bad.sum())} actor(s): "
                    "the policy observes it"
                )

    @staticmethod
    def check_ground_truth(sample: TensorDictBase) -> None:
        """A non-finite valid ground-truth waypoint would silently index a wrong pixel: refuse it."""
        future, valid = sample.get(keys.FUTURE), sample.get(keys.FUTURE_VALID)
        bad = valid & ~torch.isfinite(future).all(-1)
        if bad.any():
            raise ValueError(
                f"sample '{key_name(keys.FUTURE)}' has {int(bad.sum())} non-finite waypoints marked valid "
                f"in '{key_name(keys.FUTURE_VALID)}'"
            )

    def check_action(self, action: Tensor | None, batch_shape: torch.Size) -> None:
        """An action is a trajectory ``[*batch_shape, T, 2]`` of finite actor-frame waypoints."""
        if action is None:
            raise KeyError(f"step needs an '{keys.ACTION}' entry of shape [..., T={self.T}, 2]")
        expected = (*batch_shape, self.T, 2)
        if tuple(action.shape) != expected:
            raise ValueError(
                f"action must have shape {list(expected)} (batch {list(batch_shape)}, T={self.T} waypoints, "
                f"x/y), got {list(action.shape)}"
            )
        if not action.is_floating_point():
            raise TypeError(f"action must be a floating-point trajectory, got dtype {action.dtype}")
        if inner_checks() and not all_finite(action):
            bad = int((~torch.isfinite(action)).any(-1).sum())
            raise ValueError(f"action has {bad} non-finite waypoints (NaN or inf)")

    def check_waypoint_rewards(self, rewards: Tensor, waypoints: Tensor, reward_fn: WaypointReward) -> None:
        """The reward must return one finite value per waypoint."""
        if tuple(rewards.shape) != tuple(waypoints.shape[:-1]):
            raise ValueError(
                f"reward {reward_fn!r} returned shape {list(rewards.shape)} for waypoints "
                f"{list(waypoints.shape)}; expected {list(waypoints.shape[:-1])}"
            )
        if inner_checks() and not all_finite(rewards):
            raise ValueError(f"reward {reward_fn!r} returned non-finite waypoint rewards")
