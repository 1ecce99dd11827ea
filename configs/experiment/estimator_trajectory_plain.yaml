# @package _global_
# Estimator study: the paper's plain estimator (trajectory-level score, no baseline).
experiment: estimator_trajectory_plain
objective:
  prior: reinforce
  estimator:
    kind: trajectory
    baseline: none
