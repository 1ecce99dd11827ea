"""Offline studies of the prior estimators, run by the demo, the benchmarks and the notebooks, never by training.

- ``estimator_toy``: a policy with a closed-form prior gradient (the indicator toy), every estimator option
  (``all_options``), their variance and bias on it (``estimator_stats``, ``variance_study``; ``rl-prior demo``).
- ``gradient``: every option's variance, bias and cost against S on a policy's real batches
  (``gradient_study``, ``reference_gradient``; notebooks/estimator_variance_trained.ipynb).
"""
