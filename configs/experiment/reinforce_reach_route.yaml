# @package _global_
# Row "Reach. & Route / REINFORCE" (the default): Eq. 1 + Eq. 2 by policy gradient.
# Paper values (rl_prior.rewards.PriorRewardConfig, signed: fp and fn are penalties): beta = 0.1,
# r_d = r_tp = 1, r_fp = r_fn = -1, r_tn = 0.1.
# Left open by the paper and chosen here: S = 48 samples per actor, the waypoint-level estimator with a
# leave-one-out baseline (unbiased; see README, estimator table).
# Changed from the paper by measured ablation (BENCHMARKS.md, issue 11): the prior's gradient does not reach
# the mode logits (prior_logit_weight 0: the prior shapes the modes' means and covariances, the MTP loss alone
# weights them) and gamma = 1 (the paper's 0.1 with that form barely moves FLE; chosen at the evidence budget of
# 4000 steps, where gamma = 2 overshoots: FLE -87 % but straight minADE +9 %). The paper's literal form is
# experiment=reinforce_reach_route_paper.
experiment: reinforce_reach_route
objective:
  prior: reinforce
  gamma: 1.0
  prior_logit_weight: 0.0
  reward:
    route_weight: 1.0
