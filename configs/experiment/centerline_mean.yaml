# @package _global_
# Row "Centerline Dist / Mean": distance to the nearest reachable centerline, on the mixture mean.
experiment: centerline_mean
objective:
  prior: relaxed
  relaxed_field: centerline
  relaxed_on: mean
