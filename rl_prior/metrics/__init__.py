"""Forecasting metrics (paper section V-A), their results table, and a per-actor forecast figure.

- ``forecasting``: exact metric definitions and the streaming accumulator ``ForecastMetrics``.
- ``table``: rows of results as Markdown and CSV in the layout of the paper's Table 1.
- ``figure``: one actor's reachable lanes, ground truth and samples coloured by time (the paper's Fig. 4).
- ``evaluation``: ``evaluate_policy``, a policy's metrics on held-out samples by whole scenes (training's periodic
  evaluation and ``rl-prior evaluate``).
"""

from rl_prior.metrics.figure import plot_actor_forecast, plot_batch_actor
from rl_prior.metrics.forecasting import (
    CELLS,
    METRICS,
    NUM_EVAL_SAMPLES,
    ForecastMetrics,
    evaluation_samples,
    per_actor_metrics,
)
from rl_prior.metrics.table import (
    DEFAULT_COLUMNS,
    EXTRA_COLUMNS,
    POINT_COLUMNS,
    TABLE1_COLUMNS,
    Column,
    format_table,
    write_table,
)

__all__ = [
    "CELLS",
    "DEFAULT_COLUMNS",
    "EXTRA_COLUMNS",
    "METRICS",
    "NUM_EVAL_SAMPLES",
    "POINT_COLUMNS",
    "TABLE1_COLUMNS",
    "Column",
    "ForecastMetrics",
    "evaluation_samples",
    "format_table",
    "per_actor_metrics",
    "plot_actor_forecast",
    "plot_batch_actor",
    "write_table",
]
