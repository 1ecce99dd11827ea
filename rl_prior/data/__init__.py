"""Scenario data: one ``Scenario`` format, the Argoverse 2 readers, the highway-env simulator source,
per-actor samples and their memory-mapped cache."""

from rl_prior.data.scenario import ActorType, DataFormatError, Scenario

__all__ = ["ActorType", "DataFormatError", "Scenario"]
