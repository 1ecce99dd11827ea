# @package _global_
# Row "Reach. & Route / REINFORCE" in the paper's literal form: L = beta L_symmetric + gamma L_prior with
# beta = gamma = 0.1 and the REINFORCE gradient through every mixture parameter, the mode logits included.
experiment: reinforce_reach_route_paper
objective:
  prior: reinforce
  gamma: 0.1
  prior_logit_weight: 1.0
  reward:
    route_weight: 1.0
