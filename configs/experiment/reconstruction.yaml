# @package _global_
# Row "Reach. / Reconstruction": an auxiliary head reconstructs the reachable-lanes mask (per-pixel cross-entropy).
# objective.prior=reconstruction alone switches the model's head on.
experiment: reconstruction
objective:
  prior: reconstruction
  reconstruction_weight: 1.0
