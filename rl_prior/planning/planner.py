"""The sampling planner: score every proposal by its expected cost over the forecast samples and drive the
cheapest (the paper's planner, in the family of nuPlan's PDM planners).

``plan_scene`` takes a ``PlanningScene`` and its ``Obstacles`` (forecast samples for the vehicles, ground
truth for pedestrians, cyclists and the rest) and returns a ``Plan``: the proposals, each cost term, the
weighted total and the index of the chosen one.

Where every proposal collides (a collision term of at least 1: an actor hit in expectation), the weighted
total would pick the boldest of them, the progress term being all that still differs; the planner chooses
among the proposals whose first collision comes latest instead (``choose``), so it brakes and the next
replanning step, with the others' reactions in view, may find a way out. Found in closed loop on the
privileged floor (``rl_prior.planning.closed_loop``): 0.5 s after turning into a lane with a vehicle stopped
9 m ahead at 5 m/s, no proposal was free and the SDV accelerated into it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from rl_prior.planning.costs import COST_TERMS, CostWeights, cost_terms, first_collision_step
from rl_prior.planning.proposals import ProposalConfig, Proposals, make_proposals
from rl_prior.planning.scene import Obstacles, PlanningScene


@dataclass(frozen=True)
class PlannerConfig:
    proposals: ProposalConfig = field(default_factory=ProposalConfig)
    weights: CostWeights = field(default_factory=CostWeights)


@dataclass
class Plan:
    """``proposals`` (``P``), ``terms [P, len(COST_TERMS)]``, ``total [P]``, ``chosen`` (index), the
    overlapping box pairs against the obstacles the planner saw (``collision_hits``' ``(p, s, a, t)``;
    ``flags_from_hits`` makes the dense ``[P, S, A, T]`` flags), and each proposal's expected first
    collision step ``first_collision [P]`` (``first_collision_step``; what ``choose`` reads where every
    proposal collides)."""

    proposals: Proposals
    terms: Tensor
    total: Tensor
    chosen: int
    hits: tuple[Tensor, ...]
    first_collision: Tensor

    @property
    def xy(self) -> Tensor:
        """The chosen trajectory ``[T, 2]``, SDV frame."""
        return self.proposals.xy[self.chosen]

    @property
    def heading(self) -> Tensor:
        return self.proposals.heading[self.chosen]

    def chosen_terms(self) -> dict[str, float]:
        return {name: float(v) for name, v in zip(COST_TERMS, self.terms[self.chosen], strict=True)}


def make_scene_proposals(scene: PlanningScene, config: ProposalConfig, times: Tensor | None = None) -> Proposals:
    """``scene``'s proposals at ``times`` (its waypoint times by default) from the SDV's state in it."""
    times = scene.times if times is None else times
    return make_proposals(scene.reference, scene.s0, scene.d0, scene.sdv_speed, 0.0, times, config, scene.lateral0)


COLLIDING = 1.0
"""A collision term of at least this (an actor hit in expectation) is a collision ``choose`` cannot trade
for progress."""


def choose(terms: Tensor, weights: CostWeights, first_collision: Tensor | None = None) -> tuple[Tensor, int]:
    """``(total [P], chosen)``: the weighted cost of each proposal's ``terms [P, len(COST_TERMS)]`` and the
    index of the lowest (ties: the first in grid order). With ``first_collision [P]`` (``Plan``'s) and every
    proposal's collision term at least ``COLLIDING``: the lowest among those whose first collision is latest
    (module docstring)."""
    total = terms @ weights.vector()
    if first_collision is not None and bool((terms[:, COST_TERMS.index("collision")] >= COLLIDING).all()):
        latest = first_collision == first_collision.max()
        return total, int(torch.where(latest, total, torch.inf).argmin())
    return total, int(total.argmin())


def plan_scene(scene: PlanningScene, obstacles: Obstacles, config: PlannerConfig | None = None) -> Plan:
    """The lowest expected-cost proposal of ``scene`` against ``obstacles`` (``choose``)."""
    config = config or PlannerConfig()
    proposals = make_scene_proposals(scene, config.proposals)
    terms, hits = cost_terms(proposals, scene, obstacles)
    first = first_collision_step(
        hits, terms.shape[0], obstacles.boxes.shape[0], ~obstacles.follower, obstacles.boxes.shape[2]
    )
    total, chosen = choose(terms, config.weights, first)
    if not torch.isfinite(total).all():
        raise ValueError(f"planner: non-finite proposal costs in scene {scene.scenario_id}@{scene.time_index}")
    return Plan(proposals, terms, total, chosen, hits, first)
