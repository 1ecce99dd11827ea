"""Small SUMO configurations shared by the data and planning tests (each simulation takes about 2 s).

On the uncalibrated drivers and demand (``SumoConfig.uncalibrated``), the source the tests' expectations (digests,
counts of violators and collisions) were measured on before the calibrated source became the default."""

from rl_prior.data.sumo import SumoConfig

SMALL = SumoConfig.uncalibrated(layouts=("grid3x2",), warmup_s=40.0, scenarios_per_simulation=3)
VIOLATORS = SumoConfig.uncalibrated(  # many labelled runners and crossers, so every scenario holds some violations
    layouts=("grid3x2",),
    warmup_s=40.0,
    scenarios_per_simulation=6,
    red_light_runner_fraction=0.3,
    solid_line_crosser_fraction=0.3,
)
