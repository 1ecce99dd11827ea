# @package _global_
# Estimator study: Rao-Blackwellised over the modes (stratified samples, exact mode-weight gradient).
experiment: estimator_rao_blackwell
objective:
  prior: reinforce
  estimator:
    kind: waypoint
    baseline: leave_one_out
    rao_blackwell_modes: true
