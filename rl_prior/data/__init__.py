"""Scenario data: one ``Scenario`` format, the Argoverse 2 readers, the SUMO simulator source, per-actor
samples and their memory-mapped cache.

- ``Scenario`` (``scenario.py``): tracks, SDV, lane graph, signal states over time, provenance.
- ``load_av2_forecasting`` / ``load_av2_sensor_log`` / ``load_womd`` (Waymo Open Motion): the real data;
  ``rl_prior.data.sumo``: the simulator.
- ``ScenarioSource`` / ``load_all``: a set of scenarios; a bad one is reported and skipped.
- ``build_samples`` (``samples.py``; what a sample is: ``schema.py``; its map producers: ``producers.py``):
  scenario -> per-actor TensorDict samples; ``build_cache`` (``cache.py``: key, build, manifest) and
  ``SampleDataset`` / ``sample_loader`` (``dataset.py``): the on-disk cache and a DataLoader over it;
  ``python -m rl_prior.data build-cache``.
- ``batching``: seeded, resumable batches of whole scenes (``SceneBatchSampler``), split across processes.
"""

from rl_prior.data.actions import action_labels
from rl_prior.data.av2_forecasting import find_av2_forecasting, load_av2_forecasting
from rl_prior.data.av2_sensor import find_av2_sensor_logs, load_av2_sensor_log
from rl_prior.data.cache import build_cache, cache_key
from rl_prior.data.dataset import SampleDataset, sample_loader
from rl_prior.data.samples import (
    HISTORY_FEATURES,
    ActorState,
    PriorMasks,
    SampleConfig,
    build_samples,
    prediction_times,
)
from rl_prior.data.scenario import ActorType, DataFormatError, Scenario
from rl_prior.data.sources import ScenarioSource, load_all
from rl_prior.data.sumo import SumoConfig, SumoError, generate_scenarios
from rl_prior.data.womd import find_womd, load_womd

__all__ = [
    "HISTORY_FEATURES",
    "ActorState",
    "ActorType",
    "DataFormatError",
    "PriorMasks",
    "SampleConfig",
    "SampleDataset",
    "Scenario",
    "ScenarioSource",
    "SumoConfig",
    "SumoError",
    "action_labels",
    "build_cache",
    "build_samples",
    "cache_key",
    "find_av2_forecasting",
    "find_av2_sensor_logs",
    "find_womd",
    "generate_scenarios",
    "load_all",
    "load_av2_forecasting",
    "load_av2_sensor_log",
    "load_womd",
    "prediction_times",
    "sample_loader",
]
