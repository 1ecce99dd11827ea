"""The sampling planner: score every proposal by its expected cost over the forecast samples and drive the
cheapest (the paper's planner, in the family of nuPlan's PDM planners).

``plan_scene`` takes a ``PlanningScene`` and its ``Obstacles`` (forecast samples for the vehicles, ground
truth for pedestrians, cyclists and the rest) and returns a ``Plan``: the proposals, each cost term, the
weighted total and the index of the chosen one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from rl_prior.planning.costs import COST_TERMS, CostWeights, cost_terms
from rl_prior.planning.proposals import ProposalConfig, Proposals, make_proposals
from rl_prior.planning.scene import Obstacles, PlanningScene


@dataclass(frozen=True)
class PlannerConfig:
    proposals: ProposalConfig = field(default_factory=ProposalConfig)
    weights: CostWeights = field(default_factory=CostWeights)


@dataclass
class Plan:
    """``proposals`` (``P``), ``terms [P, len(COST_TERMS)]``, ``total [P]``, ``chosen`` (index), and the
    overlapping box pairs against the obstacles the planner saw (``collision_hits``' ``(p, s, a, t)``;
    ``flags_from_hits`` makes the dense ``[P, S, A, T]`` flags)."""

    proposals: Proposals
    terms: Tensor
    total: Tensor
    chosen: int
    hits: tuple[Tensor, ...]

    @property
    def xy(self) -> Tensor:
        """The chosen trajectory ``[T, 2]``, SDV frame."""
        return self.proposals.xy[self.chosen]

    @property
    def heading(self) -> Tensor:
        return self.proposals.heading[self.chosen]

    def chosen_terms(self) -> dict[str, float]:
        return {name: float(v) for name, v in zip(COST_TERMS, self.terms[self.chosen], strict=True)}


def make_scene_proposals(scene: PlanningScene, config: ProposalConfig) -> Proposals:
    return make_proposals(scene.reference, scene.s0, scene.d0, scene.sdv_speed, 0.0, scene.times, config)


def choose(terms: Tensor, weights: CostWeights) -> tuple[Tensor, int]:
    """``(total [P], chosen)``: the weighted cost of each proposal's ``terms [P, len(COST_TERMS)]`` and the
    index of the lowest (ties: the first in grid order)."""
    total = terms @ weights.vector()
    return total, int(total.argmin())


def plan_scene(scene: PlanningScene, obstacles: Obstacles, config: PlannerConfig | None = None) -> Plan:
    """The lowest expected-cost proposal of ``scene`` against ``obstacles`` (``choose``)."""
    config = config or PlannerConfig()
    proposals = make_scene_proposals(scene, config.proposals)
    terms, hits = cost_terms(proposals, scene, obstacles)
    total, chosen = choose(terms, config.weights)
    if not torch.isfinite(total).all():
        raise ValueError(f"planner: non-finite proposal costs in scene {scene.scenario_id}@{scene.time_index}")
    return Plan(proposals, terms, total, chosen, hits)
