# @package _global_
# Paper Tables 3/4, row 1 ("SpAGNN+"): the supervised MTP loss alone.
experiment: mtp_only
objective:
  prior: none
