# @package _global_
# Row "Reach. / REINFORCE": the exact reachable-lanes reward (Eq. 1) by policy gradient, no route term; the
# prior enters as in the default row (reinforce_reach_route.yaml: gamma 1, no gradient into the mode logits).
experiment: reinforce_reach
objective:
  prior: reinforce
  gamma: 1.0
  prior_logit_weight: 0.0
  reward:
    route_weight: 0.0
