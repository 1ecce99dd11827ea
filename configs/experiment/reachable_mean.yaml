# @package _global_
# Row "Reach. Dist / Mean": distance to the reachable lanes (0 inside), on the mixture mean.
experiment: reachable_mean
objective:
  prior: relaxed
  relaxed_field: reachable
  relaxed_on: mean
