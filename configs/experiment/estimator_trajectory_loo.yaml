# @package _global_
# Estimator study: trajectory-level score with a leave-one-out baseline.
experiment: estimator_trajectory_loo
objective:
  prior: reinforce
  estimator:
    kind: trajectory
    baseline: leave_one_out
