"""The relaxed (differentiable) priors of the ablations: the distance fields, their bilinear sampling, their
gradients, the Mean / Reparam objectives, and the reconstruction loss, against closed-form values."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hand_maps import LANE_WIDTH, two_lane_road
from tensordict import TensorDict

from rl_prior import keys
from rl_prior.distributions import TrajectoryMixture
from rl_prior.grid import RasterGrid
from rl_prior.maps import MarkType
from rl_prior.maps.raster import centerline_distance_field, lane_mask, reachable_distance_field
from rl_prior.objectives.relaxed import ReconstructionLoss, RelaxedPriorLoss, RelaxedPriorObjective, sample_field

GRID = RasterGrid(x_min=-10.0, x_max=10.0, y_min=-5.0, y_max=5.0, resolution=0.5)  # 40 x 20 pixels


def test_sample_field_is_exact_at_pixel_centres_and_bilinear_between():
    g = torch.Generator().manual_seed(2)
    field = torch.rand(2, *GRID.shape, generator=g, dtype=torch.float64)
    centres = GRID.pixel_centers(torch.float64)
    pts = torch.stack([centres[3, 4], centres[10, 7], centres[[3, 4], [3, 3]].mean(0)])[None, :, :]  # [1, 3, 2]
    pts = pts.expand(2, 3, 2)[None]  # [S=1, B=2, T=3, 2]
    out = sample_field(field, pts, GRID)
    assert out.shape == (1, 2, 3)
    torch.testing.assert_close(out[0, :, 0], field[:, 3, 4])
    torch.testing.assert_close(out[0, :, 1], field[:, 10, 7])
    torch.testing.assert_close(out[0, :, 2], 0.5 * (field[:, 3, 3] + field[:, 4, 3]))


def _lane_fields():
    """The left lane of a two-lane road as the reachable set, in the frame of an actor on it at x = 30."""
    graph = two_lane_road(MarkType.SOLID_WHITE, MarkType.SOLID_WHITE)
    pose = np.array([30.0, LANE_WIDTH / 2, 0.0])
    mask = lane_mask(graph, [1], pose, GRID)
    return mask, reachable_distance_field(mask, GRID), centerline_distance_field(graph, [1], pose, GRID)


def test_distance_fields_have_the_closed_form_values():
    mask, reach_d, centre_d = _lane_fields()
    # actor frame: lane 1 spans y in [-1.75, 1.75]; its centerline is y = 0
    assert mask[:, 6:14].all() and not mask[:, :6].any() and not mask[:, 14:].any()  # y centres -1.75 .. 1.75
    assert (reach_d[mask] == 0).all()
    centres_y = GRID.pixel_centers().numpy()[0, :, 1]
    # pixel-centre distances: outside, to the nearest inside pixel centre (the edge pixels at y = +-1.75)
    np.testing.assert_allclose(reach_d[20, 18], abs(centres_y[18]) - 1.75, atol=1e-3)
    np.testing.assert_allclose(centre_d[20], np.abs(centres_y), atol=0.26)  # within half a pixel


def test_relaxation_gradients_point_back_toward_the_lanes():
    mask, reach_d, centre_d = _lane_fields()
    reach_mask = torch.from_numpy(mask)[None]
    b = 1
    sample = TensorDict(
        {
            keys.REACHABLE_MASK: reach_mask,
            keys.ROUTE_MASK: reach_mask,
            keys.REACHABLE_DISTANCE: torch.from_numpy(reach_d)[None],
            keys.CENTERLINE_DISTANCE: torch.from_numpy(centre_d)[None],
            keys.FUTURE: torch.zeros(b, 4, 2),  # the ground truth stays on the lane
            keys.FUTURE_VALID: torch.ones(b, 4, dtype=torch.bool),
        },
        batch_size=[b],
    )
    # waypoints left and right of the lane, and (for the centerline relaxation) on the lane off-centre
    wp = torch.tensor([[[[2.0, 3.6], [5.0, -4.1], [1.0, 1.1], [-3.0, -1.2]]]], requires_grad=True)
    for key, rows in ((keys.REACHABLE_DISTANCE, [0, 1]), (keys.CENTERLINE_DISTANCE, [0, 1, 2, 3])):
        loss = RelaxedPriorLoss(field_key=key, grid=GRID)(wp, sample)
        (grad,) = torch.autograd.grad(loss.sum(), wp)
        for r in rows:
            toward_lane = -np.sign(wp[0, 0, r, 1].item())  # the centerline is at y = 0
            step = -grad[0, 0, r]  # gradient descent direction on the loss
            assert step[1].item() * toward_lane > 0, (key, r, grad[0, 0, r])
            assert abs(step[0].item()) < 1e-6 + 0.2 * abs(step[1].item())  # mostly lateral
        if key == keys.REACHABLE_DISTANCE:
            assert grad[0, 0, 2:].abs().max() == 0  # inside the lane: zero loss, zero gradient


def _y_field_sample(b: int = 2, t: int = 3) -> TensorDict:
    """A field equal to |y| (metres) at every pixel centre, the ground truth inside the reachable lanes."""
    centres = GRID.pixel_centers(torch.float64)
    field = centres[..., 1].abs().expand(b, *GRID.shape).clone()
    return TensorDict(
        {
            keys.REACHABLE_DISTANCE: field,
            keys.REACHABLE_MASK: torch.ones(b, *GRID.shape, dtype=torch.bool),
            keys.FUTURE: torch.zeros(b, t, 2, dtype=torch.float64),
            keys.FUTURE_VALID: torch.ones(b, t, dtype=torch.bool),
        },
        batch_size=[b],
    )


def _point_mixture(loc: torch.Tensor, sigma: float = 1e-4) -> TrajectoryMixture:
    """One mode per actor at ``loc [B, T, 2]`` with a negligible spread: samples equal the mean."""
    b, t, _ = loc.shape
    tril = (torch.eye(2, dtype=loc.dtype) * sigma).expand(b, 1, t, 2, 2)
    return TrajectoryMixture(torch.zeros(b, 1, dtype=loc.dtype), loc[:, None], tril)


def _loop_samples(dist: TrajectoryMixture, s: int, seed: int = 0) -> TensorDict:
    """What the training loop hands the losses: ``s`` reparameterised samples of ``dist`` as an ``[S, B]``
    tensordict (``action``), drawn from noise as ``GlobalNoiseSampler`` draws them."""
    u, eps = dist.draw_noise((s,), generator=torch.Generator().manual_seed(seed))
    return TensorDict({keys.ACTION: dist.sample_from_noise(u, eps)}, batch_size=[s, *dist.batch_shape])


@pytest.mark.parametrize("on", ["mean", "reparam"])
def test_relaxed_objective_is_gamma_times_the_summed_field(on: str) -> None:
    sample = _y_field_sample()
    # waypoints at pixel centres (y = 1.25, 2.25, 3.25 m), away from the |y| kink: the field is exact there
    loc = torch.tensor([[[0.25, 1.25], [0.25, 2.25], [0.25, 3.25]]], dtype=torch.float64).expand(2, 3, 2).clone()
    loc.requires_grad_(True)
    dist = _point_mixture(loc)
    td = sample.update(dict(zip(keys.MIXTURE_PARAMS, (dist.logits, dist.loc, dist.scale_tril), strict=True)))
    loss = RelaxedPriorObjective(RelaxedPriorLoss(keys.REACHABLE_DISTANCE, GRID), on=on, gamma=0.5)
    assert loss.needs_samples == (on == "reparam")
    samples = _loop_samples(dist, 4) if on == "reparam" else None
    out = loss(td, samples)
    torch.testing.assert_close(out["relaxed_distance"], torch.tensor(6.75, dtype=torch.float64), atol=1e-3, rtol=0)
    torch.testing.assert_close(out["loss_relaxed"], torch.tensor(0.5 * 6.75, dtype=torch.float64), atol=1e-3, rtol=0)
    assert out["denominator_relaxed"] == 1  # a mean over the actors
    (grad,) = torch.autograd.grad(out["loss_relaxed"], loc)
    # d|y|/dy = 1 per waypoint, times gamma, averaged over the 2 actors ("mean" reduction)
    torch.testing.assert_close(grad[..., 1], torch.full((2, 3), 0.25, dtype=torch.float64), atol=1e-3, rtol=0)
    summed = RelaxedPriorObjective(RelaxedPriorLoss(keys.REACHABLE_DISTANCE, GRID), on=on, gamma=0.5, reduction="sum")
    summed = summed(td, samples)
    torch.testing.assert_close(summed["loss_relaxed"], 2 * out["loss_relaxed"], atol=1e-3, rtol=0)
    assert summed["denominator_relaxed"] == 2


def test_reparam_relaxation_reads_the_loops_samples_and_draws_none() -> None:
    """On samples the loss is the field at the samples it is given: the same noise gives the value the former
    in-loss ``rsample`` gave bit for bit; the global RNG is left untouched; samples without a gradient, or
    none, are rejected."""
    sample = _y_field_sample()
    loc = torch.tensor([[[0.25, 1.25], [0.25, 2.25], [0.25, 3.25]]], dtype=torch.float64).expand(2, 3, 2).clone()
    dist = _point_mixture(loc.requires_grad_(True), sigma=0.5)  # a real spread: the samples matter
    td = sample.update(dict(zip(keys.MIXTURE_PARAMS, (dist.logits, dist.loc, dist.scale_tril), strict=True)))
    field_loss = RelaxedPriorLoss(keys.REACHABLE_DISTANCE, GRID)
    loss = RelaxedPriorObjective(field_loss, on="reparam", gamma=0.5)
    torch.manual_seed(3)
    former = 0.5 * field_loss(dist.rsample((8,)), td).sum(-1).mean(0).mean()  # what forward drew before
    torch.manual_seed(3)
    samples = TensorDict({keys.ACTION: dist.sample_from_noise(*dist.draw_noise((8,)))}, batch_size=[8, 2])
    state = torch.get_rng_state()
    out = loss(td, samples)
    assert torch.equal(torch.get_rng_state(), state)
    assert torch.equal(out["loss_relaxed"], former)
    assert not torch.equal(loss(td, _loop_samples(dist, 8, seed=1))["loss_relaxed"], former)  # it reads them
    with pytest.raises(ValueError, match="reads the loop's samples"):
        loss(td)
    with pytest.raises(ValueError, match="needs reparameterised samples"):
        loss(td, samples.apply(torch.Tensor.detach))


def test_relaxed_loss_applies_only_where_the_ground_truth_is_inside() -> None:
    sample = _y_field_sample()
    sample.get(keys.REACHABLE_MASK)[1] = False  # actor 1's ground truth is off its reachable lanes
    wp = torch.tensor([[[0.25, 2.25]] * 3] * 2, dtype=torch.float64)[None]
    per_waypoint = RelaxedPriorLoss(keys.REACHABLE_DISTANCE, GRID)(wp, sample)
    torch.testing.assert_close(per_waypoint[0, 0], torch.full((3,), 2.25, dtype=torch.float64))
    assert (per_waypoint[0, 1] == 0).all()
    ungated = RelaxedPriorLoss(keys.REACHABLE_DISTANCE, GRID, gated=False)(wp, sample)
    torch.testing.assert_close(ungated[0, 1], torch.full((3,), 2.25, dtype=torch.float64))


def test_relaxed_objective_rejects_an_unknown_target() -> None:
    with pytest.raises(ValueError, match=r"on must be one of \('mean', 'reparam'\)"):
        RelaxedPriorObjective(RelaxedPriorLoss(), on="median")


def test_reconstruction_loss_is_the_pixel_cross_entropy_of_the_pooled_mask() -> None:
    b, h, w = 2, GRID.shape[0] // 4, GRID.shape[1] // 4
    mask = torch.zeros(b, *GRID.shape, dtype=torch.bool)
    mask[0, :4, :4] = True  # one pooled cell of actor 0 holds a reachable pixel
    logits = torch.zeros(b, h, w, requires_grad=True)
    td = TensorDict({keys.REACHABLE_MASK: mask, keys.RECONSTRUCTION_LOGITS: logits}, batch_size=[b])
    out = ReconstructionLoss(weight=2.0)(td)
    # logits 0: BCE is log 2 per pixel whatever the target
    torch.testing.assert_close(out["loss_reconstruction"], torch.tensor(2.0 * np.log(2.0), dtype=torch.float32))
    (grad,) = torch.autograd.grad(out["loss_reconstruction"], logits)
    # d BCE / d logit = sigmoid(0) - target: negative only at the pooled reachable cell of actor 0
    assert grad[0, 0, 0] < 0 and (grad[0].flatten()[1:] > 0).all() and (grad[1] > 0).all()


def test_reconstruction_loss_reads_through_its_accepted_keys() -> None:
    b, h, w = 2, GRID.shape[0] // 4, GRID.shape[1] // 4
    mask = torch.rand(b, *GRID.shape, generator=torch.Generator().manual_seed(0)) > 0.5
    logits = torch.randn(b, h, w, generator=torch.Generator().manual_seed(1))
    default = ReconstructionLoss()(TensorDict({keys.REACHABLE_MASK: mask, keys.RECONSTRUCTION_LOGITS: logits}, [b]))
    renamed = ReconstructionLoss()
    renamed.set_keys(logits="head", reachable_mask="target")
    assert renamed.in_keys == ["head", "target"]
    decoys = {keys.REACHABLE_MASK: ~mask, keys.RECONSTRUCTION_LOGITS: torch.zeros_like(logits)}  # not read
    out = renamed(TensorDict({"target": mask, "head": logits, **decoys}, [b]))
    assert torch.equal(out["loss_reconstruction"], default["loss_reconstruction"])
