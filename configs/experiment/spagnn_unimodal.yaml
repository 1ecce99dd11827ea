# @package _global_
# Paper Table 3, the unimodal SpAGNN row (K = 1): one Gaussian trajectory per actor, the supervised loss alone.
# With K = 1 the MTP loss is the trajectory NLL (the closest mode is the only one; its cross-entropy is 0).
experiment: spagnn_unimodal
model:
  num_modes: 1
objective:
  prior: none
