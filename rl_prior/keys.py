"""TensorDict keys, named once.

A per-actor sample (batch shape ``[B]``) is grouped so that what the policy reads is kept apart from what
only the reward and the losses may read:

- ``context``: the policy's input, all in the actor frame (origin at the actor's current position, +x along
  its heading, metres).
- ``prior``: the prior inputs of the reward (reachable-lanes and SDV-route masks in the actor frame).
- ``ground_truth``: the logged future (actor frame) and its validity, and the high-level action label.
- ``meta``: provenance and the actor's world pose (dataset city frame), for metrics, plots and error messages.
  The policy's interaction graph reads three of them (``OBSERVED_META``: world pose, scenario and time index,
  i.e. where the actor is and which actors share its scene), so the environments observe those too.
- ``policy``: the mixture parameters written by the policy head (see ``rl_prior.distributions``).

Shapes: samples carry the leading sample dim first, ``[S, B, T, 2]``; mixture parameters are ``[B, K, T, ...]``.
"""

from tensordict.utils import NestedKey

CONTEXT = "context"
PRIOR = "prior"
GROUND_TRUTH = "ground_truth"
META = "meta"
POLICY = "policy"

# context (policy input, actor frame)
HISTORY = (CONTEXT, "history")  # [B, H, F] past states, oldest first (F: rl_prior.data.HISTORY_FEATURES)
HISTORY_VALID = (CONTEXT, "history_valid")  # [B, H] bool
NEIGHBOURS = (CONTEXT, "neighbours")  # [B, N, H, F] past states of nearby actors, in this actor's frame
NEIGHBOURS_VALID = (CONTEXT, "neighbours_valid")  # [B, N, H] bool
NEIGHBOURS_TYPE = (CONTEXT, "neighbours_type")  # [B, N] int64 rl_prior.data.ActorType, -1 for padding
RASTER = (CONTEXT, "raster")  # [B, C, X, Y] map input channels
LANE_PATH = (CONTEXT, "lane_path")  # [B, N, 2] centerline ahead along the most likely lanes (rl_prior.maps.lane_path)
LANE_PATH_VALID = (CONTEXT, "lane_path_valid")  # [B] bool: False = no associated lane (path all zeros)

# prior (reward input, actor frame)
REACHABLE_MASK = (PRIOR, "reachable_mask")  # [B, X, Y] bool: reachable lanes
ROUTE_MASK = (PRIOR, "route_mask")  # [B, X, Y] bool: SDV route
CENTERLINE_DISTANCE = (PRIOR, "centerline_distance")  # [B, X, Y] float m: to the nearest reachable centerline
REACHABLE_DISTANCE = (PRIOR, "reachable_distance")  # [B, X, Y] float m: to the reachable lanes, 0 inside

# ground truth
FUTURE = (GROUND_TRUTH, "future")  # [B, T, 2] actor frame
FUTURE_VALID = (GROUND_TRUTH, "future_valid")  # [B, T] bool
ACTION_LABEL = (GROUND_TRUTH, "action")  # [B] int64 rl_prior.actions.Action (straight/left/right/stationary)

# meta
WORLD_POSE = (META, "world_pose")  # [B, 3] (x, y, heading) of the actor frame in the world frame
SCENARIO_INDEX = (META, "scenario_index")  # [B] int64
TRACK_INDEX = (META, "track_index")  # [B] int64
TIME_INDEX = (META, "time_index")  # [B] int64, prediction time step within the scenario
OBSERVED_META = (WORLD_POSE, SCENARIO_INDEX, TIME_INDEX)  # observed with ``context``: the policy reads them


# policy head output: the parameters of rl_prior.distributions.TrajectoryMixture
LOGITS = (POLICY, "logits")  # [B, K]
LOC = (POLICY, "loc")  # [B, K, T, 2]
SCALE_TRIL = (POLICY, "scale_tril")  # [B, K, T, 2, 2]
RECONSTRUCTION_LOGITS = (POLICY, "reachable_logits")  # [B, X/4, Y/4] the auxiliary reconstruction head's output
MIXTURE_PARAMS = (LOGITS, LOC, SCALE_TRIL)

# environment
ACTION = "action"  # [..., B, T, 2] a trajectory, actor frame
REWARD = "reward"  # [..., B, 1] sum over t of the waypoint rewards
WAYPOINT_REWARD = "waypoint_reward"  # [..., B, T]
DONE = "done"
TERMINATED = "terminated"
SAMPLE_MODE = "sample_mode"  # [S, B] int64: the mixture mode each sampled trajectory was drawn from


def key_name(key: NestedKey) -> str:
    """``("ground_truth", "future")`` -> ``"ground_truth.future"``, for error messages."""
    return ".".join(key) if isinstance(key, tuple) else key
