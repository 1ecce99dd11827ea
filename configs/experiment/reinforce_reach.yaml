# @package _global_
# Row "Reach. / REINFORCE": the exact reachable-lanes reward (Eq. 1) by policy gradient.
experiment: reinforce_reach
objective:
  prior: reinforce
  reward:
    route: false
