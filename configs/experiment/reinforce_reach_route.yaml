# @package _global_
# Row "Reach. & Route / REINFORCE" (the paper's model, the default): Eq. 1 + Eq. 2 by policy gradient.
# Paper values (rl_prior.rewards.PriorRewardConfig, signed: fp and fn are penalties): beta = gamma = 0.1,
# r_d = r_tp = 1, r_fp = r_fn = -1, r_tn = 0.1.
# Left open by the paper and chosen here: S = 48 samples per actor, the waypoint-level estimator with a
# leave-one-out baseline (unbiased; see README, estimator table).
experiment: reinforce_reach_route
objective:
  prior: reinforce
  reward:
    route_weight: 1.0
