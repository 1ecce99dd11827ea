# @package _global_
# Row "Reach. Dist / Reparam": on reparameterised samples.
experiment: reachable_reparam
objective:
  prior: relaxed
  relaxed_field: reachable
  relaxed_on: reparam
