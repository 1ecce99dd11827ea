# @package _global_
# Row "Reach. / REINFORCE": the exact reachable-lanes reward (Eq. 1) by policy gradient, no route term.
experiment: reinforce_reach
objective:
  prior: reinforce
  reward:
    route_weight: 0.0
