"""The one-step forecasting environment as a stateless, batched TorchRL ``EnvBase``.

The predictor is a policy that acts once: it observes an actor's context, outputs the actor's whole future
trajectory (``action [..., T, 2]``, actor frame), and the episode ends with the prior reward
``r(y, x) = sum_t r_t(y_t, x)`` (paper section III).

How the per-actor sample is held between ``reset`` and ``step``: it travels in the tensordict, like
``PendulumEnv``'s parameters. ``reset(sample)`` returns what the policy reads as the observation
(``observation_spec``: the ``context`` entries and ``keys.OBSERVED_META``) and all the other entries
(``prior``, ``ground_truth``, ...) as state (``state_spec``): inputs that ``step`` reads back but that are
no observation, so a policy never sees the ground truth. Nothing is copied: ``reset`` and ``step`` pass
views through.

``S`` samples per actor: broadcast the reset tensordict ``[B]`` to ``[S, B]`` with ``broadcast_to_samples``
(a stride-0 view, not S copies) and step it. ``step`` recognises the broadcast (stride 0 along the leading
dims) and evaluates the reward once against the ``[B]`` per-actor sample. A ``[S, B]`` tensordict whose
samples really differ along ``S`` is also correct, through a flattened ``[S*B]`` evaluation.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from envs.sample_contract import SampleContract, WaypointReward
from rl_prior import keys
from rl_prior.finite import inner_checks
from rl_prior.grid import RasterGrid
from rl_prior.rewards import REACHABLE_LANES_ONLY, PriorReward


def broadcast_to_samples(tensordict: TensorDictBase, action: Tensor) -> TensorDictBase:
    """Broadcast a reset tensordict ``[B]`` to the sample dims of ``action [S..., B, T, 2]`` and set it.

    The per-actor entries become stride-0 views ``[S..., B, ...]`` (no copy); the result is ready for
    ``PriorForecastEnv.step``.
    """
    lead = action.dim() - tensordict.batch_dims - 2
    if lead < 0 or tuple(action.shape[lead : lead + tensordict.batch_dims]) != tuple(tensordict.batch_size):
        raise ValueError(
            f"action must have shape [S..., {', '.join(map(str, tensordict.batch_size))}, T, 2] for a "
            f"tensordict of batch {list(tensordict.batch_size)}, got {list(action.shape)}"
        )
    expanded = tensordict.expand(*action.shape[: lead + tensordict.batch_dims])
    expanded.set(keys.ACTION, action)
    return expanded


def _shared_over_leading_dims(sample: TensorDictBase, lead: int) -> bool:
    """True when every entry is the same along the first ``lead`` batch dims (stride 0 or size 1)."""
    for value in sample.values(include_nested=True, leaves_only=True):
        if any(value.stride(d) != 0 and value.shape[d] != 1 for d in range(lead)):
            return False
    return True


class PriorForecastEnv(EnvBase):
    """One actor's future as one action; reward = the prior evaluated on its waypoints.

    Stateless and batch-unlocked: the batch shape of the tensordict passed to ``reset``/``step`` is the
    batch, ``[B]`` actors or ``[S, B]`` samples of ``B`` actors; ``env.batch_size`` is ``[]``.

    Keys (``rl_prior.keys``): observation ``context.*``; state (carried, not observed) every other entry of
    the sample; action ``action [..., T, 2]``; rewards ``reward [..., 1]`` (sum over t) and
    ``waypoint_reward [..., T]`` (its per-waypoint terms, for the waypoint-level estimator); ``done`` and
    ``terminated`` True after the one step.

    Args:
        example: a per-actor sample ``[B]``; its keys and per-actor shapes become the specs, and ``reset()``
            without a tensordict draws actors uniformly from it.
        T: number of waypoints of an action.
        grid: the actor-frame raster grid of the ``prior`` masks (default ``RasterGrid()``).
        reward: ``(waypoints [..., B, T, 2], sample [B]) -> [..., B, T]``; default
            ``PriorReward(grid, REACHABLE_LANES_ONLY)`` (paper Eq. 1).
        seed: seed of the actor draws of ``reset()`` without a tensordict.
        device: the env's device (default: the example's).
        batch_size: the env's batch shape (default ``[]``: one actor per ``reset()`` draw); a TorchRL
            collector resets this many actors at a time. A ``reset(sample)`` takes the sample's batch.

    Examples:
        Two actors on a lane 4 m wide along +x; the ground truth drives down its centre at 5 m/s:

        >>> from tensordict import TensorDict
        >>> grid = RasterGrid(x_min=-10, x_max=40, y_min=-10, y_max=10, resolution=1.0)
        >>> lane = (grid.pixel_centers()[..., 1].abs() < 2).expand(2, *grid.shape)
        >>> future = torch.stack([torch.arange(6.0) * 2.5, torch.zeros(6)], -1).expand(2, 6, 2)
        >>> sample = TensorDict(
        ...     {keys.HISTORY: torch.zeros(2, 4, 2), keys.REACHABLE_MASK: lane,
        ...      keys.FUTURE: future, keys.FUTURE_VALID: torch.ones(2, 6, dtype=torch.bool)},
        ...     batch_size=[2])
        >>> env = PriorForecastEnv(sample, T=6, grid=grid)
        >>> td = env.reset(sample)
        >>> drift = future + torch.tensor([0.0, 1.0]) * torch.arange(6.0)[:, None]  # 1 m/step to the left
        >>> td = env.step(broadcast_to_samples(td, torch.stack([future, drift])))  # S=2 samples
        >>> td["next", "waypoint_reward"][:, 0]  # drift leaves the lane at y >= 2 m
        tensor([[ 1.,  1.,  1.,  1.,  1.,  1.],
                [ 1.,  1., -1., -1., -1., -1.]])
        >>> td["next", "reward"].shape
        torch.Size([2, 2, 1])
    """

    batch_locked = False

    def __init__(
        self,
        example: TensorDictBase,
        T: int,
        grid: RasterGrid | None = None,
        reward: WaypointReward | None = None,
        *,
        seed: int | None = None,
        device: torch.device | str | None = None,
        batch_size: tuple[int, ...] | torch.Size = (),
    ) -> None:
        super().__init__(device=device if device is not None else example.device, batch_size=torch.Size(batch_size))
        grid = grid if grid is not None else RasterGrid()
        self.contract = SampleContract(example, T, grid)
        self.reward_fn: WaypointReward = reward if reward is not None else PriorReward(grid, REACHABLE_LANES_ONLY)
        self.actors = example.to(self.device) if self.device is not None else example
        self._make_spec()
        # evaluate the reward once on the example (a zero trajectory as the action): a reward that cannot
        # read this sample, or returns the wrong shape, fails here and not at the first training step
        self._waypoint_rewards(torch.zeros_like(example.get(keys.FUTURE)), example)
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self.set_seed(seed)

    def _make_spec(self) -> None:
        """Per-actor specs, expanded to the env's batch shape (``[]`` unless ``batch_size`` was given)."""
        c, T, lead = self.contract, self.contract.T, tuple(self.batch_size)
        reward = Composite(
            {
                keys.REWARD: Unbounded(shape=(1,), dtype=c.action_dtype, device=self.device),
                keys.WAYPOINT_REWARD: Unbounded(shape=(T,), dtype=c.action_dtype, device=self.device),
            },
            shape=(),
        )
        done = Composite(
            {
                keys.DONE: Categorical(2, shape=(1,), dtype=torch.bool, device=self.device),
                keys.TERMINATED: Categorical(2, shape=(1,), dtype=torch.bool, device=self.device),
            },
            shape=(),
        )
        self.observation_spec = c.spec(c.observation_keys, self.device).expand(*lead)
        self.state_spec = c.spec(c.state_keys, self.device).expand(*lead)
        self.action_spec = Unbounded(shape=(*lead, T, 2), dtype=c.action_dtype, device=self.device)
        self.reward_spec = reward.expand(*lead)
        self.done_spec = done.expand(*lead)

    @property
    def reward_key(self) -> str:
        """The episode reward ``reward``; ``waypoint_reward`` is its per-waypoint decomposition."""
        return keys.REWARD

    def _set_seed(self, seed: int | None) -> None:
        self.rng = torch.Generator(device=self.device if self.device is not None else "cpu")
        self.rng.manual_seed(int(seed) if seed is not None else 0)

    def draw_actors(self, batch_size: tuple[int, ...] | torch.Size = ()) -> TensorDictBase:
        """Actors drawn uniformly (with replacement, seeded) from the example sample, shape ``batch_size``."""
        index = torch.randint(len(self.actors), tuple(batch_size), generator=self.rng, device=self.rng.device)
        return self.actors[index.to(self.actors.device)]

    def _reset(self, tensordict: TensorDictBase | None, **kwargs: object) -> TensorDictBase:
        c = self.contract
        if tensordict is None or not any(k in tensordict.keys(True, True) for k in c.shapes):
            # no sample given (or only reset flags): draw actors from the example sample
            batch_size = tensordict.batch_size if tensordict is not None else self.batch_size
            tensordict = self.draw_actors(batch_size)
        c.check_sample(tensordict)
        out = tensordict.select(*c.observation_keys, *c.state_keys)
        not_done = torch.zeros((*tensordict.batch_size, 1), dtype=torch.bool, device=self.device)
        out.set(keys.DONE, not_done)
        out.set(keys.TERMINATED, not_done.clone())
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        c = self.contract
        action = tensordict.get(keys.ACTION, None)
        c.check_action(action, tensordict.batch_size)
        c.check_sample(tensordict.select(*c.observation_keys, strict=False), c.observation_keys, values=False)
        waypoint_reward = self._waypoint_rewards(action, tensordict.select(*c.state_keys, strict=False))
        done = torch.ones((*tensordict.batch_size, 1), dtype=torch.bool, device=action.device)
        out = tensordict.select(*c.observation_keys)  # the observation after the step: unchanged
        out.set(keys.REWARD, waypoint_reward.sum(-1, keepdim=True))
        out.set(keys.WAYPOINT_REWARD, waypoint_reward)
        out.set(keys.DONE, done)
        out.set(keys.TERMINATED, done.clone())
        return out

    def _waypoint_rewards(self, action: Tensor, sample: TensorDictBase) -> Tensor:
        """``r_t`` of ``action [*batch, T, 2]`` given state ``sample [*batch]``; the reward sees ``[B]``."""
        batch = sample.batch_size
        if len(batch) == 0:  # one actor
            waypoints, per_actor = action.unsqueeze(0), sample.unsqueeze(0)
        elif len(batch) == 1 or _shared_over_leading_dims(sample, len(batch) - 1):
            # a [S..., B] broadcast of a [B] sample: index the view back to [B], never materialise S copies
            waypoints, per_actor = action, sample[(0,) * (len(batch) - 1)]
        else:  # samples differ along the leading dims: evaluate them as one flat batch of actors
            waypoints, per_actor = action.reshape(-1, *action.shape[-2:]), sample.reshape(-1)
        # the values were checked at reset; again here only outside a training step or when debugging
        self.contract.check_sample(per_actor, self.contract.state_keys, values=inner_checks())
        rewards = self.reward_fn(waypoints, per_actor)
        self.contract.check_waypoint_rewards(rewards, waypoints, self.reward_fn)
        # the spec's dtype, in the batch's own (sample-major) order: a reward may return a view of another
        # layout (PriorReward's is actor-major), and the losses' reductions over the samples run several
        # times slower on it than this one copy costs
        return rewards.reshape(*batch, self.contract.T).to(self.contract.action_dtype).contiguous()
