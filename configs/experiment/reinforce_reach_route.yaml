# @package _global_
# Row "Reach. & Route / REINFORCE" (the paper's model, the default): Eq. 1 + Eq. 2 by policy gradient.
# Paper values: beta = gamma = 0.1, r_d = r_tp = r_fp = r_fn = 1 (fp, fn as penalties), r_tn = 0.1.
# Left open by the paper and chosen here: S = 48 samples per actor, the waypoint-level estimator with a
# leave-one-out baseline (unbiased; see README, estimator table).
experiment: reinforce_reach_route
objective:
  prior: reinforce
  reward:
    route: true
