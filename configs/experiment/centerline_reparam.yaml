# @package _global_
# Row "Centerline Dist / Reparam": on reparameterised samples (gradients through the samples).
experiment: centerline_reparam
objective:
  prior: relaxed
  relaxed_field: centerline
  relaxed_on: reparam
