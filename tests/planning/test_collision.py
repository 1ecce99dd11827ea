"""The vectorised box-collision checker: closed-form cases and agreement with the shapely reference."""

from __future__ import annotations

import math

import pytest
import torch

from rl_prior.planning.collision import boxes_overlap, collision_flags, collision_flags_reference


def box(x, y, h, length=4.0, width=2.0):
    return torch.tensor([x, y, h, length, width], dtype=torch.float64)


@pytest.mark.parametrize(
    ("other", "expected"),
    [
        (box(0.0, 0.0, 0.0), True),  # the same box
        (box(4.1, 0.0, 0.0), False),  # end to end, 10 cm apart
        (box(3.9, 0.0, 0.0), True),  # end to end, 10 cm overlap
        (box(0.0, 2.1, 0.0), False),  # side by side, 10 cm apart
        (box(0.0, 0.0, math.pi / 2), True),  # a cross
        # a 2 m square turned 45 deg reaches sqrt(2) from its centre along x: its corner enters at 2 + sqrt(2)
        (box(2.0 + math.sqrt(2.0) - 0.05, 0.0, math.pi / 4, 2.0, 2.0), True),
        (box(2.0 + math.sqrt(2.0) + 0.05, 0.0, math.pi / 4, 2.0, 2.0), False),
        # two parallel 10 m x 0.5 m bars 3 m apart: their circles overlap, the boxes do not
        (box(0.0, 3.0, 0.0, 10.0, 0.5), False),
    ],
)
def test_closed_form_pairs(other: torch.Tensor, expected: bool) -> None:
    a = box(0.0, 0.0, 0.0) if other[3] != 10.0 else box(0.0, 0.0, 0.0, 10.0, 0.5)
    assert bool(boxes_overlap(a, other)) is expected
    assert bool(boxes_overlap(other, a)) is expected  # symmetric
    flags = collision_flags(a[None, None].float(), other[None, None, None].float())
    assert bool(flags.squeeze()) is expected


@pytest.mark.parametrize("origin", [(0.0, 0.0), (250.0, -180.0)])
@pytest.mark.parametrize(("inset", "expected"), [(0.002, True), (-0.002, False)])
def test_corner_to_corner_pairs_at_the_broad_phase_limit(
    origin: tuple[float, float], inset: float, expected: bool
) -> None:
    """Two 4 x 2 m boxes meeting corner to corner along their diagonal: the centres are exactly the sum of the
    bounding-circle radii apart, where the matrix-product circle test is tightest; 2 mm of overlap or gap must
    still be decided right in float32, at the origin and 300 m from it."""
    x0, y0 = origin
    a = box(x0, y0, 0.0)
    b = box(x0 + 4.0 - inset, y0 + 2.0 - inset, 0.0)
    assert bool(boxes_overlap(a, b)) is expected
    ego = torch.stack([box(x0 - 30.0, y0, 0.0), a])[:, None].float()  # [P = 2, T = 1, 5]
    flags = collision_flags(ego, b[None, None, None].float())
    assert flags.squeeze().tolist() == [False, expected]


def test_only_the_other_boxes_axes_separate() -> None:
    """A thin diagonal bar beside a square's corner: the square's own axes overlap, only the bar's separate
    (a test on one box's axes alone would call it a collision)."""
    square = box(0.0, 0.0, 0.0, 2.0, 2.0)
    # the bar's centre line x + y = c passes the square's corner (1, 1) at distance (c - 2) / sqrt(2)
    # (the bar spans 4 cos 45 + 0.1 sin 45 = 2.9 m either side of its centre along x and y: the square's axes
    # never separate it)
    bar = box(1.5, 1.5, -math.pi / 4, 8.0, 0.2)  # c = 3: 0.707 m from the corner, bar half-width 0.1 m
    assert not bool(boxes_overlap(square, bar))
    assert bool(boxes_overlap(square, box(1.05, 1.05, -math.pi / 4, 8.0, 0.2)))  # c = 2.1: 0.071 m < 0.1 m
    assert bool(collision_flags_reference(square[None, None].float(), bar[None, None, None].float()).squeeze()) is False


def test_agrees_with_shapely_on_random_scenes() -> None:
    gen = torch.Generator().manual_seed(12)
    P, S, A, T = 40, 8, 12, 11
    total, agree, hits = 0, 0, 0
    for _ in range(3):
        ego = torch.zeros(P, T, 5)
        ego[..., 0] = torch.rand(P, 1, generator=gen) * 4 + torch.arange(T) * 3
        ego[..., 1] = torch.randn(P, 1, generator=gen) * 2
        ego[..., 2] = torch.randn(P, T, generator=gen) * 0.3
        ego[..., 3], ego[..., 4] = 4.5, 2.0
        act = torch.zeros(S, A, T, 5)
        act[..., 0] = torch.rand(1, A, 1, generator=gen) * 35 + torch.randn(S, A, T, generator=gen)
        act[..., 1] = torch.randn(1, A, 1, generator=gen) * 5 + torch.randn(S, A, T, generator=gen)
        act[..., 2] = torch.rand(S, A, T, generator=gen) * 2 * math.pi
        act[..., 3] = 0.5 + 5 * torch.rand(1, A, 1, generator=gen)
        act[..., 4] = 0.5 + 2 * torch.rand(1, A, 1, generator=gen)
        valid = torch.rand(S, A, T, generator=gen) > 0.1
        fast, slow = collision_flags(ego, act, valid), collision_flags_reference(ego, act, valid)
        total += fast.numel()
        agree += int((fast == slow).sum())
        hits += int(slow.sum())
    assert hits > 0.01 * total  # the scenes are dense enough to test something
    assert agree / total >= 0.999


def test_invalid_actors_collide_with_nothing() -> None:
    ego = box(0.0, 0.0, 0.0).float().expand(1, 3, 5)
    act = box(0.0, 0.0, 0.0).float().expand(2, 1, 3, 5)
    valid = torch.tensor([[[True, False, True]], [[False, False, False]]])
    assert collision_flags(ego, act, valid)[0, :, 0].tolist() == valid[:, 0].tolist()


def test_bad_shapes_are_named() -> None:
    with pytest.raises(ValueError, match="actors must be"):
        collision_flags(torch.zeros(2, 3, 5), torch.zeros(1, 1, 4, 5))


def test_collision_cost_from_the_sparse_hits_is_the_dense_expectation() -> None:
    """The planner's collision cost reads ``collision_hits``' pairs; it equals the expectation over samples of
    the counted actors hit at any t >= 1, computed from the dense flags (a pair at t = 0 only does not count)."""
    from rl_prior.planning.collision import collision_hits, flags_from_hits
    from rl_prior.planning.costs import collision_cost

    gen = torch.Generator().manual_seed(3)
    P, S, A, T = 30, 6, 9, 11
    ego = torch.zeros(P, T, 5)
    ego[..., 0] = torch.rand(P, 1, generator=gen) * 4 + torch.arange(T) * 3
    ego[..., 1] = torch.randn(P, 1, generator=gen) * 2
    ego[..., 3], ego[..., 4] = 4.5, 2.0
    act = torch.zeros(S, A, T, 5)
    act[..., 0] = torch.rand(1, A, 1, generator=gen) * 35 + torch.randn(S, A, T, generator=gen)
    act[..., 1] = torch.randn(1, A, 1, generator=gen) * 4
    act[..., 2] = torch.rand(S, A, T, generator=gen) * 6.3
    act[..., 3], act[..., 4] = 4.0, 1.8
    counted = torch.rand(A, generator=gen) > 0.3
    hits = collision_hits(ego, act)
    flags = flags_from_hits(hits, (P, S, A, T))
    assert torch.equal(flags, collision_flags(ego, act))
    expected = flags[..., 1:].any(-1).double().mean(1) @ counted.double()
    assert flags[..., 0].any() and expected.sum() > 0  # pairs at t = 0 exist and must not count
    torch.testing.assert_close(collision_cost(hits, P, S, counted), expected)
