# @package _global_
# Row "Reach. & Route / REINFORCE" (the default): Eq. 1 + Eq. 2 by policy gradient.
# Paper values (rl_prior.rewards.PriorRewardConfig, signed: fp and fn are penalties): beta = 0.1,
# r_d = r_tp = 1, r_fp = r_fn = -1, r_tn = 0.1.
# Left open by the paper and chosen here: S = 48 samples per actor, the waypoint-level estimator with a
# leave-one-out baseline (unbiased; see README, estimator table).
# Changed from the paper, chosen by ablation (see BENCHMARKS.md, "Choosing the prior's form"): the prior's
# gradient does not reach the mode logits (prior_logit_weight 0: the prior shapes the modes' means and
# covariances, the MTP loss alone weights them) and gamma = 1. The paper's literal form is
# experiment=reinforce_reach_route_paper.
experiment: reinforce_reach_route
objective:
  prior: reinforce
  gamma: 1.0
  prior_logit_weight: 0.0
  reward:
    route_weight: 1.0
