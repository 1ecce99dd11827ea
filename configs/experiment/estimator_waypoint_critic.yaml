# @package _global_
# Estimator study: waypoint-level score with a learned critic V(x) (TorchRL ValueOperator).
experiment: estimator_waypoint_critic
objective:
  prior: reinforce
  estimator:
    kind: waypoint
    baseline: critic
