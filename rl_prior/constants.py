"""Values several layers share, each defined once here (design issue 21, item 4).

The forecast's clock (``rl_prior.data.SampleConfig`` takes its defaults from here, the model, the baselines,
the figures and the planner read the same): ``NUM_WAYPOINTS`` waypoints every ``WAYPOINT_DT`` seconds, the
first at the prediction time (0 .. 5 s), and ``HISTORY_STEPS`` past states every ``HISTORY_DT`` seconds, the
present included (1 s). The paper's loss weights (section III): ``L = L_MTP + beta L_symmetric + gamma
L_prior`` with ``PAPER_BETA = PAPER_GAMMA = 0.1``. The number of evaluation samples is
``rl_prior.metrics.NUM_EVAL_SAMPLES``, the correlation bound ``rl_prior.distributions.RHO_MAX``, the reward
values ``rl_prior.rewards.PriorRewardConfig``.
"""

from __future__ import annotations

WAYPOINT_DT = 0.5
"""Seconds between forecast (and ground-truth) waypoints."""
NUM_WAYPOINTS = 11
"""T: waypoints per trajectory, the first at the prediction time (0 .. 5 s)."""
HISTORY_DT = 0.1
"""Seconds between history steps."""
HISTORY_STEPS = 11
"""H: past states per actor, the present included (1 s)."""

PAPER_BETA = 0.1
"""The paper's weight of L_symmetric in the MTP loss."""
PAPER_GAMMA = 0.1
"""The paper's weight of the prior term."""
