"""Oriented-box collision, vectorised: the separating-axis test on rectangles, with a circle broad phase.

A box is ``(x, y, heading, length, width)`` (centre, metres, radians). Two rectangles overlap exactly when no
axis among their four edge normals separates their projections (the separating-axis theorem). With
``d = c_b - c_a``, ``dh = h_b - h_a`` and ``c = |cos dh|``, ``s = |sin dh|``, the four tests are

    |d . u_a| > l_a/2 + l_b/2 c + w_b/2 s      |d . v_a| > w_a/2 + l_b/2 s + w_b/2 c
    |d . u_b| > l_b/2 + l_a/2 c + w_a/2 s      |d . v_b| > w_b/2 + l_a/2 s + w_a/2 c

(``u`` along the heading, ``v`` to the left). Touching boxes count as overlapping (no strict separation),
as shapely's ``intersects`` does. ``collision_flags`` runs the exact test only on the pairs whose bounding
circles (radius half the diagonal) meet, found with one matrix product per time step: with ``r_p`` proposal
``p``'s ego radius at that time (the proposals' boxes differ when they grow ahead with their speed) and
``r_j`` actor box ``j``'s plus a margin,

    |e_p - a_j|^2 <= (r_p + r_j)^2   <=>   [2 e_p, r_p^2 - |e_p|^2, 2 r_p] . [a_j, 1, r_j] >= |a_j|^2 - r_j^2

is one ``[P, 4] @ [4, J]`` product compared with a row: no ``[P, J]`` sums, no square roots. (With the largest
ego radius for every proposal instead, twice as many pairs reached the exact test in closed loop.)
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

BROAD_PHASE_MARGIN_M = 0.05
"""Added to the circle radii of the broad phase: its matrix-product distances carry float32 rounding, and a
pair it drops is never tested exactly; 5 cm is far above that rounding at the scale of a scene (100 m)."""


def _features(boxes: Tensor) -> Tensor:
    """``[..., 7]``: x, y, cos h, sin h, half length, half width, circle radius (half the diagonal)."""
    hl, hw = boxes[..., 3] / 2, boxes[..., 4] / 2
    h = boxes[..., 2]
    return torch.stack([boxes[..., 0], boxes[..., 1], torch.cos(h), torch.sin(h), hl, hw, torch.hypot(hl, hw)], -1)


def _overlap(a: Sequence[Tensor], b: Sequence[Tensor]) -> Tensor:
    """The separating-axis test on the ``_features`` of two sets of boxes, each given as its seven feature
    tensors (broadcast; ``_features(x).unbind(-1)``, or the rows of a ``[7, K]`` gather, whose contiguous rows
    run several times faster than the columns of a ``[K, 7]`` one)."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    ca, sa, la, wa = a[2], a[3], a[4], a[5]
    cb, sb, lb, wb = b[2], b[3], b[4], b[5]
    c = (ca * cb + sa * sb).abs()  # |cos(h_b - h_a)|
    s = (sa * cb - ca * sb).abs()  # |sin(h_b - h_a)|
    sep = (dx * ca + dy * sa).abs() > la + lb * c + wb * s
    sep |= (dy * ca - dx * sa).abs() > wa + lb * s + wb * c
    sep |= (dx * cb + dy * sb).abs() > lb + la * c + wa * s
    sep |= (dy * cb - dx * sb).abs() > wb + la * s + wa * c
    return ~sep


def boxes_overlap(a: Tensor, b: Tensor) -> Tensor:
    """Whether oriented boxes ``a [..., 5]`` and ``b [..., 5]`` (broadcast) overlap: the exact separating-axis
    test of the module docstring, ``[...]`` bool."""
    return _overlap(_features(a).unbind(-1), _features(b).unbind(-1))


def box_corners(boxes: Tensor) -> Tensor:
    """Corners ``[..., 4, 2]`` of boxes ``[..., 5]``, counter-clockwise from front-left."""
    c, s = torch.cos(boxes[..., 2]), torch.sin(boxes[..., 2])
    hl, hw = boxes[..., 3] / 2, boxes[..., 4] / 2
    sign_l = torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=boxes.dtype, device=boxes.device)
    sign_w = torch.tensor([1.0, 1.0, -1.0, -1.0], dtype=boxes.dtype, device=boxes.device)
    lx, wy = hl[..., None] * sign_l, hw[..., None] * sign_w
    x = boxes[..., 0, None] + c[..., None] * lx - s[..., None] * wy
    y = boxes[..., 1, None] + s[..., None] * lx + c[..., None] * wy
    return torch.stack([x, y], -1)


def collision_hits(ego: Tensor, actors: Tensor, actors_valid: Tensor | None = None) -> tuple[Tensor, ...]:
    """The overlapping (ego, actor) box pairs, sparse: index tensors ``(p, s, a, t)``, one entry a pair.

    Args as ``collision_flags``; ``collision_flags`` is this, densified. The planner's cost reads the sparse
    form: a few per cent of the pairs overlap, and reducing the dense ``[P, S, A, T]`` flags over t cost more
    than finding them.
    """
    if ego.dim() != 3 or ego.shape[-1] != 5:
        raise ValueError(f"collision_flags: ego must be [P, T, 5], got {list(ego.shape)}")
    if actors.dim() != 4 or actors.shape[-1] != 5 or actors.shape[2] != ego.shape[1]:
        raise ValueError(f"collision_flags: actors must be [S, A, T={ego.shape[1]}, 5], got {list(actors.shape)}")
    P, T = ego.shape[:2]
    S, A = actors.shape[:2]
    empty = torch.zeros(0, dtype=torch.long, device=ego.device)
    if P == 0 or S * A == 0:
        return empty, empty, empty, empty
    ego_f = _features(ego).transpose(0, 1)  # [T, P, 7]
    act_f = _features(actors).permute(2, 0, 1, 3).reshape(T, S * A, 7)  # [T, S*A, 7]
    # stage 1, per actor box: near the bounding rectangle of all the ego centres at that time
    margin = ego_f[..., 6].amax(1, keepdim=True) + act_f[..., 6] + BROAD_PHASE_MARGIN_M  # [T, S*A]
    lo, hi = ego_f[..., :2].amin(1, keepdim=True), ego_f[..., :2].amax(1, keepdim=True)  # [T, 1, 2]
    gap = torch.maximum(lo - act_f[..., :2], act_f[..., :2] - hi).clamp_min(0.0)  # [T, S*A, 2]
    candidate = (gap * gap).sum(-1) <= margin * margin
    if actors_valid is not None:
        candidate &= actors_valid.expand(S, A, T).permute(2, 0, 1).reshape(T, S * A)
    # stage 2, per pair and time: the circles meet (module docstring), collected as flat (t, p) / (t, j) rows;
    # the candidates of all times are gathered at once and cut per time (one product per time is left)
    t_of, j = torch.nonzero(candidate, as_tuple=True)  # sorted by t
    if j.numel() == 0:
        return empty, empty, empty, empty
    a, r = act_f[t_of, j, :2], act_f[t_of, j, 6] + BROAD_PHASE_MARGIN_M  # [K, 2], [K]
    act_aug = torch.cat([a, torch.ones_like(r)[:, None], r[:, None]], -1).T  # [4, K]
    bound = (a * a).sum(-1) - r * r  # [K]
    xy, r_ego = ego_f[..., :2], ego_f[..., 6:7]
    ego_aug = torch.cat([2 * xy, r_ego * r_ego - (xy * xy).sum(-1, keepdim=True), 2 * r_ego], -1)  # [T, P, 4]
    ends = torch.bincount(t_of, minlength=T).cumsum(0).tolist()
    ego_rows, act_rows = [], []
    for t, (lo_k, hi_k) in enumerate(zip([0, *ends[:-1]], ends, strict=True)):
        if hi_k == lo_k:
            continue
        p, k = torch.nonzero(ego_aug[t] @ act_aug[:, lo_k:hi_k] >= bound[lo_k:hi_k], as_tuple=True)
        ego_rows.append(t * P + p)
        act_rows.append(t * S * A + j[lo_k + k])
    if not ego_rows:
        return empty, empty, empty, empty
    # stage 3, once over all times (one batched call, not one per time): the exact test, on [7, K] gathers
    e, j = torch.cat(ego_rows), torch.cat(act_rows)
    ego_rows_f, act_rows_f = ego_f.reshape(-1, 7).T.contiguous(), act_f.reshape(-1, 7).T.contiguous()
    hit = _overlap(ego_rows_f.index_select(1, e).unbind(0), act_rows_f.index_select(1, j).unbind(0))
    e, j = e[hit], j[hit] % (S * A)
    return e % P, j // A, j % A, e // P


def collision_flags(ego: Tensor, actors: Tensor, actors_valid: Tensor | None = None) -> Tensor:
    """Which ego boxes overlap which actor boxes, per time step.

    Args:
        ego: ``[P, T, 5]`` the ego (SDV) box of each proposal at each time.
        actors: ``[S, A, T, 5]`` each actor's box in each forecast sample (ground-truth actors repeated over S).
        actors_valid: ``[S, A, T]`` or broadcastable bool; an invalid actor box collides with nothing.

    Returns:
        ``[P, S, A, T]`` bool, exactly ``boxes_overlap`` of every pair (module docstring).
    """
    return flags_from_hits(collision_hits(ego, actors, actors_valid), (ego.shape[0], *actors.shape[:2], ego.shape[1]))


def flags_from_hits(hits: tuple[Tensor, ...], shape: tuple[int, int, int, int]) -> Tensor:
    """The dense ``[P, S, A, T]`` bool flags of ``collision_hits``' index tensors."""
    out = torch.zeros(shape, dtype=torch.bool, device=hits[0].device)
    out[hits] = True
    return out


def collision_flags_reference(ego: Tensor, actors: Tensor, actors_valid: Tensor | None = None) -> Tensor:
    """``collision_flags`` by brute force with shapely polygons (every pair intersected): the test oracle."""
    import numpy as np
    import shapely

    P, T = ego.shape[:2]
    S, A = actors.shape[:2]
    ring = lambda corners: shapely.polygons(corners.double().numpy())  # noqa: E731
    ego_poly = ring(box_corners(ego))  # [P, T]
    act_poly = ring(box_corners(actors))  # [S, A, T]
    flags = shapely.intersects(ego_poly[:, None, None, :], act_poly[None])  # [P, S, A, T]
    if actors_valid is not None:
        flags &= np.broadcast_to(actors_valid.numpy(), (S, A, T))[None]
    return torch.from_numpy(np.ascontiguousarray(flags))
