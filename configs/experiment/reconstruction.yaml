# @package _global_
# Row "Reach. / Reconstruction": an auxiliary head reconstructs the reachable-lanes mask (per-pixel cross-entropy).
experiment: reconstruction
model:
  reconstruction: true
objective:
  prior: reconstruction
  reconstruction_weight: 1.0
