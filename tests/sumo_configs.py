"""Small SUMO configurations shared by the data and planning tests (each simulation takes about 2 s)."""

from rl_prior.data.sumo import SumoConfig

SMALL = SumoConfig(layouts=("grid3x2",), warmup_s=40.0, scenarios_per_simulation=3)
VIOLATORS = SumoConfig(  # many labelled runners and crossers, so every scenario holds some violations
    layouts=("grid3x2",),
    warmup_s=40.0,
    scenarios_per_simulation=6,
    red_light_runner_fraction=0.3,
    solid_line_crosser_fraction=0.3,
)
