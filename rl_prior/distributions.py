"""The predictor's output distribution: a mixture of K Gaussian trajectory modes over T waypoints.

    p(y | x) = sum_k p(a^k | x) prod_t N(y_t | mu_t^k, Sigma_t^k)        (paper section IV)

Waypoints are independent given the mode, so everything reduces to bivariate normals evaluated through their
Cholesky factor ``A_t^k`` (``Sigma = A A^T``), in closed form, with no batched matrix solves.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor
from torch.distributions import Distribution, constraints

from rl_prior.finite import all_finite, inner_checks

SIGMA_MIN = 0.1
"""Metres: the floor of every waypoint standard deviation (the one default; ``ModelConfig.sigma_min``)."""

RHO_MAX = 0.95
"""The bound of every waypoint correlation coefficient, ``|rho| <= RHO_MAX`` (``ModelConfig.rho_max``)."""

_LOG_2PI = math.log(2.0 * math.pi)


def bivariate_normal_log_prob(y: Tensor, loc: Tensor, scale_tril: Tensor) -> Tensor:
    """``log N(y | loc, A A^T)`` for 2-D points, with ``A = scale_tril`` lower triangular.

    ``y``, ``loc``: ``[..., 2]``; ``scale_tril``: ``[..., 2, 2]`` (broadcast together); returns ``[...]``.
    Solves ``A z = y - loc`` by forward substitution: ``log N = -|z|^2 / 2 - log(2 pi) - log A_00 - log A_11``.
    """
    a00, a10, a11 = scale_tril[..., 0, 0], scale_tril[..., 1, 0], scale_tril[..., 1, 1]
    d = y - loc
    z0 = d[..., 0] / a00
    z1 = (d[..., 1] - a10 * z0) / a11
    return -0.5 * (z0 * z0 + z1 * z1) - _LOG_2PI - torch.log(a00) - torch.log(a11)


def apply_scale_tril(loc: Tensor, scale_tril: Tensor, eps: Tensor) -> Tensor:
    """``loc + A eps`` for 2-D points (``[..., 2]``, ``A [..., 2, 2]`` lower triangular), elementwise: no batched
    2x2 matmul, which is several times slower on CPU."""
    e0, e1 = eps[..., 0], eps[..., 1]
    y0 = loc[..., 0] + scale_tril[..., 0, 0] * e0
    y1 = loc[..., 1] + scale_tril[..., 1, 0] * e0 + scale_tril[..., 1, 1] * e1
    return torch.stack([y0, y1], -1)


def scale_tril_from_sigma_rho(sigma_x: Tensor, sigma_y: Tensor, rho: Tensor) -> Tensor:
    """Cholesky factor of ``[[sx^2, rho sx sy], [rho sx sy, sy^2]]``: ``[[sx, 0], [rho sy, sy sqrt(1 - rho^2)]]``."""
    zero = torch.zeros_like(sigma_x)
    row0 = torch.stack([sigma_x, zero], -1)
    row1 = torch.stack([rho * sigma_y, sigma_y * torch.sqrt(1.0 - rho * rho)], -1)
    return torch.stack([row0, row1], -2)


def _sum_to_shape(grad: Tensor, shape: torch.Size) -> Tensor:
    """Reduce a broadcast gradient back to ``shape`` (sum over the leading extra dims and the broadcast ones)."""
    extra = grad.dim() - len(shape)
    if extra:
        grad = grad.sum(tuple(range(extra)))
    dims = tuple(i for i, n in enumerate(shape) if n == 1 and grad.shape[i] != 1)
    return grad.sum(dims, keepdim=True) if dims else grad


class _MixtureLogProb(torch.autograd.Function):
    """Fused mode-marginalised log-density of many points under all K modes, with a hand-written backward.

    The score-function estimators evaluate ``S x B x K x T`` bivariate normals, the largest tensors of a training
    step. Forward and backward here touch each big tensor a few times in place, where autograd through the
    elementwise expression stores and revisits about three times as many; the gradients are the same (tests).

    Inputs: ``y [*S, ..., T, 2]`` (a constant), ``loc [..., K, T, 2]`` and the whitening of each waypoint
    Gaussian, ``inv00 = 1/A_00``, ``inv11 = 1/A_11``, ``c = A_10/(A_00 A_11)``, ``const = log p(a^k) - log 2 pi -
    log A_00 - log A_11``, all ``[..., K, T]``, so that ``log N = const - (z0^2 + z1^2)/2`` with
    ``z0 = d0 inv00``, ``z1 = d1 inv11 - d0 c``. Output: ``log sum_k exp(.)`` per waypoint ``[*S, ..., T]``
    (``per_waypoint``) or of the sum over t, per trajectory ``[*S, ...]``.
    """

    @staticmethod
    def forward(  # noqa: D102
        ctx: torch.autograd.function.FunctionCtx,
        y: Tensor,
        loc: Tensor,
        inv00: Tensor,
        inv11: Tensor,
        c: Tensor,
        const: Tensor,
        per_waypoint: bool,
    ) -> Tensor:
        d0 = y[..., None, :, 0] - loc[..., 0]  # [*S, ..., K, T]
        d1 = y[..., None, :, 1] - loc[..., 1]
        z0 = d0 * inv00
        z1 = d1 * inv11
        z1.sub_(d0 * c)
        x = z0 * z0
        x.addcmul_(z1, z1).mul_(-0.5)
        if per_waypoint:
            x.add_(const)
        else:  # the mode prior enters once per trajectory: it sits in const at t = 0 only (see caller)
            x = x.sum(-1, keepdim=True).add_(const.sum(-1, keepdim=True))
        m = x.amax(-2, keepdim=True)
        w = x.sub_(m).exp_()
        total = w.sum(-2, keepdim=True)
        w.div_(total)  # responsibilities p(a^k | y_t) (or | y)
        out = (total.log_() + m).squeeze(-2)
        if not per_waypoint:
            out = out.squeeze(-1)
        ctx.save_for_backward(d0, d1, z0, z1, w, inv00, inv11, c)
        ctx.shapes = (loc.shape, inv00.shape, const.shape)
        ctx.per_waypoint = per_waypoint
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx: torch.autograd.function.FunctionCtx, grad_out: Tensor) -> tuple[Tensor | None, ...]:  # noqa: D102
        d0, d1, z0, z1, w, inv00, inv11, c = ctx.saved_tensors
        loc_shape, small_shape, const_shape = ctx.shapes
        g = grad_out[..., None, :] if ctx.per_waypoint else grad_out[..., None, None]
        grad_x = w.mul_(g)  # d out / d log N, [*S, ..., K, T or 1]
        if not ctx.per_waypoint:
            grad_x = grad_x.expand_as(z0)
        g_const = _sum_to_shape(grad_x, const_shape)
        gz0 = grad_x * z0
        gz1 = grad_x * z1
        s0 = _sum_to_shape(gz0, small_shape)
        s1 = _sum_to_shape(gz1, small_shape)
        g_loc = _sum_to_shape(torch.stack([s0 * inv00 - s1 * c, s1 * inv11], -1), loc_shape)
        g_inv00 = -_sum_to_shape(gz0.mul_(d0), small_shape)
        g_inv11 = -_sum_to_shape(gz1 * d1, small_shape)
        g_c = _sum_to_shape(gz1.mul_(d0), small_shape)
        return None, g_loc, g_inv00, g_inv11, g_c, g_const, None


class TrajectoryMixture(Distribution):
    """Mixture of ``K`` trajectory modes, each ``T`` independent bivariate Gaussian waypoints.

    Args:
        logits: ``[..., K]`` mode scores (unnormalised log p(a^k | x)).
        loc: ``[..., K, T, 2]`` waypoint means ``mu_t^k`` (actor frame, metres).
        scale_tril: ``[..., K, T, 2, 2]`` lower-triangular ``A_t^k`` with positive diagonal.
        validate_args: check the parameters (finite, positive diagonal, nothing above it: a nonzero upper
            entry is rejected, never silently ignored). ``None`` (the default): checked, except inside a training
            step (``rl_prior.finite.inner_checks``: the loop builds the step's one mixture from the policy's
            output, whose finiteness it checks in the losses; ``RL_PRIOR_DEBUG_CHECKS=1`` checks there too).

    Batch shape ``[...]``, event shape ``[T, 2]``. Samples carry the sample dims first: ``[S, ..., T, 2]``.

    Examples:
        >>> import torch
        >>> d = TrajectoryMixture(torch.zeros(3, 16), torch.zeros(3, 16, 11, 2), torch.eye(2).expand(3, 16, 11, 2, 2))
        >>> d.sample((50,)).shape
        torch.Size([50, 3, 11, 2])
        >>> d.log_prob(d.sample((50,))).shape
        torch.Size([50, 3])
    """

    arg_constraints = {"logits": constraints.real_vector, "loc": constraints.real}
    support = constraints.real
    has_rsample = True

    def __init__(self, logits: Tensor, loc: Tensor, scale_tril: Tensor, validate_args: bool | None = None) -> None:
        if logits.dim() < 1 or loc.dim() < 3 or scale_tril.dim() < 4:
            raise ValueError(
                "TrajectoryMixture: expected logits [..., K], loc [..., K, T, 2], scale_tril [..., K, T, 2, 2]; got "
                f"{tuple(logits.shape)}, {tuple(loc.shape)}, {tuple(scale_tril.shape)}"
            )
        k = logits.shape[-1]
        if loc.shape[-1] != 2 or loc.shape[-3] != k:
            raise ValueError(f"TrajectoryMixture: loc must be [..., K={k}, T, 2], got {tuple(loc.shape)}")
        t = loc.shape[-2]
        if tuple(scale_tril.shape[-4:]) != (k, t, 2, 2):
            raise ValueError(
                f"TrajectoryMixture: scale_tril must be [..., K={k}, T={t}, 2, 2], got {tuple(scale_tril.shape)}"
            )
        try:
            batch_shape = torch.broadcast_shapes(logits.shape[:-1], loc.shape[:-3], scale_tril.shape[:-4])
        except RuntimeError:
            raise ValueError(
                f"TrajectoryMixture: batch shapes do not broadcast: logits {list(logits.shape[:-1])} (of "
                f"{list(logits.shape)}), loc {list(loc.shape[:-3])} (of {list(loc.shape)}), scale_tril "
                f"{list(scale_tril.shape[:-4])} (of {list(scale_tril.shape)})"
            ) from None
        self.logits = logits
        self.loc = loc
        self.scale_tril = scale_tril
        self.num_modes, self.num_waypoints = k, t
        super().__init__(batch_shape, torch.Size([t, 2]), validate_args=False)
        if validate_args or (validate_args is None and inner_checks()):
            self._check_parameters()

    def _check_parameters(self) -> None:
        # one reduction per check (each a host sync on a GPU)
        for name in ("logits", "loc", "scale_tril"):
            if not all_finite(getattr(self, name)):
                raise ValueError(f"TrajectoryMixture: {name} has non-finite values (NaN or inf)")
        diag = torch.diagonal(self.scale_tril, dim1=-2, dim2=-1)
        if diag.numel() and not bool(diag.amin() > 0):
            raise ValueError("TrajectoryMixture: scale_tril must have a strictly positive diagonal")
        upper = self.scale_tril[..., 0, 1]  # the densities read only the lower triangle: a nonzero upper
        if upper.numel() and bool(upper.abs().amax() != 0):  # entry would make covariance_matrix disagree with log_prob
            raise ValueError(
                "TrajectoryMixture: scale_tril must be lower-triangular; "
                f"{int((upper != 0).sum())} matrices have a nonzero upper entry [0, 1] (max |.| "
                f"{upper.abs().max().item():.3g})"
            )

    # ------------------------------------------------------------------ construction from network outputs
    @classmethod
    def from_raw(
        cls,
        mode_scores: Tensor,
        waypoint_params: Tensor,
        sigma_min: float = SIGMA_MIN,
        rho_max: float = RHO_MAX,
        validate_args: bool | None = None,
    ) -> TrajectoryMixture:
        """Build from raw head outputs: ``mode_scores [..., K]`` and ``waypoint_params [..., K, T, 5]`` holding
        ``(mu_x, mu_y, s_x, s_y, r)`` per waypoint.

        ``sigma = softplus(s) + sigma_min`` (never below ``sigma_min`` metres, smooth, no exp overflow) and
        ``rho = rho_max * tanh(r)`` (``|rho| <= rho_max < 1`` keeps the covariance invertible).
        """
        if waypoint_params.shape[-1] != 5:
            raise ValueError(
                f"from_raw: waypoint_params must end in 5 (mu_x, mu_y, s_x, s_y, r), got {tuple(waypoint_params.shape)}"
            )
        loc, sigma_x, sigma_y, rho = cls.raw_to_params(waypoint_params, sigma_min, rho_max)
        return cls(mode_scores, loc, scale_tril_from_sigma_rho(sigma_x, sigma_y, rho), validate_args=validate_args)

    @staticmethod
    def raw_to_params(
        waypoint_params: Tensor, sigma_min: float = SIGMA_MIN, rho_max: float = RHO_MAX
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``(loc [..., 2], sigma_x, sigma_y, rho)`` from raw ``[..., 5]`` head outputs (see ``from_raw``)."""
        if not 0.0 < rho_max < 1.0:
            raise ValueError(f"rho_max must be in (0, 1), got {rho_max}")
        if not sigma_min > 0.0:
            raise ValueError(f"sigma_min must be positive, got {sigma_min}")
        loc = waypoint_params[..., :2]
        sigma = F.softplus(waypoint_params[..., 2:4]) + sigma_min
        rho = rho_max * torch.tanh(waypoint_params[..., 4])
        return loc, sigma[..., 0], sigma[..., 1], rho

    # ------------------------------------------------------------------ mixture quantities
    @property
    def mode_log_probs(self) -> Tensor:
        """``log p(a^k | x)``, ``[..., K]``."""
        return torch.log_softmax(self.logits, dim=-1)

    @property
    def mode_probs(self) -> Tensor:
        """``p(a^k | x)``, ``[..., K]``."""
        return torch.softmax(self.logits, dim=-1)

    @property
    def mean(self) -> Tensor:
        """``E[y] = sum_k p(a^k | x) mu^k``, ``[..., T, 2]``."""
        return (self.mode_probs[..., :, None, None] * self.loc).sum(-3)

    @property
    def covariance_matrix(self) -> Tensor:
        """Per-mode waypoint covariances ``Sigma_t^k = A A^T``, ``[..., K, T, 2, 2]``."""
        return self.scale_tril @ self.scale_tril.transpose(-1, -2)

    def waypoint_component_log_prob(self, y: Tensor) -> Tensor:
        """``log N(y_t | mu_t^k, Sigma_t^k)`` for every mode and waypoint: ``y [..., T, 2] -> [..., K, T]``."""
        self._check_event(y)
        return bivariate_normal_log_prob(y.unsqueeze(-3), self.loc, self.scale_tril)

    def component_log_prob(self, y: Tensor) -> Tensor:
        """``log prod_t N(y_t | mu_t^k, Sigma_t^k)`` per mode: ``y [..., T, 2] -> [..., K]``."""
        return self.waypoint_component_log_prob(y).sum(-1)

    def log_prob(self, y: Tensor) -> Tensor:
        """Mode-marginalised trajectory log-density ``log p(y | x)``: ``y [..., T, 2] -> [...]`` (logsumexp)."""
        self._check_event(y)
        if y.requires_grad:  # a differentiable value (e.g. an rsample): plain autograd
            return torch.logsumexp(self.mode_log_probs + self.component_log_prob(y), dim=-1)
        inv00, inv11, c, log_norm = self._whitening()
        const = log_norm + F.pad(self.mode_log_probs[..., None], (0, self.num_waypoints - 1))  # log p(a^k) at t=0
        return _MixtureLogProb.apply(y, self.loc, inv00, inv11, c, const, False)

    def waypoint_log_prob(self, y: Tensor) -> Tensor:
        """Per-waypoint marginal ``log p_t(y_t | x) = log sum_k p(a^k|x) N(y_t | mu_t^k, Sigma_t^k)``, ``[..., T]``."""
        self._check_event(y)
        if y.requires_grad:
            return torch.logsumexp(self.mode_log_probs[..., :, None] + self.waypoint_component_log_prob(y), dim=-2)
        inv00, inv11, c, log_norm = self._whitening()
        return _MixtureLogProb.apply(y, self.loc, inv00, inv11, c, log_norm + self.mode_log_probs[..., None], True)

    def _whitening(self) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Per mode and waypoint ``(1/A_00, 1/A_11, A_10/(A_00 A_11), -log 2 pi - log A_00 - log A_11)``."""
        a00, a10, a11 = self.scale_tril[..., 0, 0], self.scale_tril[..., 1, 0], self.scale_tril[..., 1, 1]
        inv00, inv11 = 1.0 / a00, 1.0 / a11
        return inv00, inv11, a10 * inv00 * inv11, -_LOG_2PI - torch.log(a00) - torch.log(a11)

    def _check_event(self, y: Tensor) -> None:
        if y.dim() < 2 or tuple(y.shape[-2:]) != (self.num_waypoints, 2):
            raise ValueError(f"TrajectoryMixture: value must be [..., T={self.num_waypoints}, 2], got {tuple(y.shape)}")
        try:
            torch.broadcast_shapes(y.shape[:-2], self.batch_shape)
        except RuntimeError:
            raise ValueError(
                f"TrajectoryMixture: value {list(y.shape)} has batch dims {list(y.shape[:-2])} that do not "
                f"broadcast with the batch shape {list(self.batch_shape)} (samples go first: [S, ...batch, T, 2])"
            ) from None

    # ------------------------------------------------------------------ sampling
    def draw_noise(
        self,
        sample_shape: torch.Size | tuple[int, ...] = (),
        shared_noise: bool = False,
        generator: torch.Generator | None = None,
    ) -> tuple[Tensor, Tensor]:
        """The randomness of one draw: uniforms ``u [*S, ...]`` (mode choice) and standard normals
        ``eps [*S, ..., T or 1, 2]`` (one per waypoint, or one shared by all t). Drawing it apart from the
        parameters lets a caller fix it per actor, e.g. to make data-parallel runs draw what one process would."""
        shape = torch.Size(sample_shape) + self.batch_shape
        kw = {"dtype": self.loc.dtype, "device": self.loc.device, "generator": generator}
        u = torch.rand(shape, **kw)
        eps = torch.randn((*shape, 1 if shared_noise else self.num_waypoints, 2), **kw)
        return u, eps

    def modes_from_uniform(self, u: Tensor) -> Tensor:
        """Inverse-CDF mode choice ``a = min{k : sum_{j<=k} p(a^j|x) >= u}``, ``u [*S, ...] -> [*S, ...]``."""
        cdf = torch.cumsum(self.mode_probs.detach(), -1)
        return (cdf < u.unsqueeze(-1)).sum(-1).clamp_max(self.num_modes - 1)

    def _gather_mode(self, modes: Tensor) -> tuple[Tensor, Tensor]:
        """``loc`` and ``scale_tril`` of the chosen modes ``[*S, ...]`` -> ``[*S, ..., T, 2(, 2)]``."""
        shape = modes.shape
        loc = self.loc.expand(*self.batch_shape, *self.loc.shape[-3:])
        tril = self.scale_tril.expand(*self.batch_shape, *self.scale_tril.shape[-4:])
        n_sample = len(shape) - len(self.batch_shape)
        loc = loc.expand(*shape[:n_sample], *loc.shape)
        tril = tril.expand(*shape[:n_sample], *tril.shape)
        t = self.num_waypoints
        idx = modes[..., None, None, None].expand(*shape, 1, t, 2)
        loc_k = loc.gather(-3, idx).squeeze(-3)
        tril_k = tril.gather(-4, idx[..., None].expand(*shape, 1, t, 2, 2)).squeeze(-4)
        return loc_k, tril_k

    def sample_from_noise(self, u: Tensor, eps: Tensor) -> Tensor:
        """``y_t = mu_t^a + A_t^a eps_t`` with ``a`` chosen by ``u`` (see ``draw_noise``); differentiable in the
        Gaussian parameters (the mode choice is not)."""
        loc_k, tril_k = self._gather_mode(self.modes_from_uniform(u))
        return apply_scale_tril(loc_k, tril_k, eps)

    def rsample(
        self, sample_shape: torch.Size | tuple[int, ...] = (), generator: torch.Generator | None = None
    ) -> Tensor:
        """Mode by categorical (not reparameterised), then ``y_t = mu_t + A_t eps_t`` (reparameterised)."""
        return self.sample_from_noise(*self.draw_noise(sample_shape, generator=generator))

    def sample(
        self, sample_shape: torch.Size | tuple[int, ...] = (), generator: torch.Generator | None = None
    ) -> Tensor:
        """``[*sample_shape, ..., T, 2]`` samples, independent noise per waypoint, no gradient."""
        with torch.no_grad():
            return self.rsample(sample_shape, generator=generator)

    def sample_smooth(
        self, sample_shape: torch.Size | tuple[int, ...] = (), generator: torch.Generator | None = None
    ) -> Tensor:
        """The appendix's heuristic sampler: ``y_t^s = mu_t + A_t eps^s`` with one ``eps^s`` shared by all t.

        Temporally smooth samples for evaluation and planning (not the model's density: waypoints are
        perfectly correlated given the mode). No gradient.
        """
        with torch.no_grad():
            return self.sample_from_noise(*self.draw_noise(sample_shape, shared_noise=True, generator=generator))

    def sample_stratified(
        self, samples_per_mode: int, eps: Tensor | None = None, generator: torch.Generator | None = None
    ) -> Tensor:
        """``n = samples_per_mode`` samples from every mode's Gaussian, ``[n * K, ..., T, 2]``.

        Layout: sample ``s`` comes from mode ``s % K`` (so ``.view(n, K, ...)`` separates the modes). Used by the
        Rao-Blackwellised estimator, which takes the mode-weight gradient exactly. No gradient.
        """
        if samples_per_mode < 1:
            raise ValueError(f"sample_stratified: samples_per_mode must be >= 1, got {samples_per_mode}")
        with torch.no_grad():
            n, k = samples_per_mode, self.num_modes
            loc = self.loc.expand(*self.batch_shape, *self.loc.shape[-3:])
            tril = self.scale_tril.expand(*self.batch_shape, *self.scale_tril.shape[-4:])
            if eps is None:
                eps = torch.randn((n, *loc.shape), dtype=loc.dtype, device=loc.device, generator=generator)
            elif tuple(eps.shape) != (n, *loc.shape):
                raise ValueError(f"sample_stratified: eps must be {(n, *loc.shape)}, got {tuple(eps.shape)}")
            y = apply_scale_tril(loc, tril, eps)  # [n, ..., K, T, 2]
            y = y.movedim(-3, 1)  # [n, K, ..., T, 2]
            return y.reshape(n * k, *self.batch_shape, self.num_waypoints, 2)

    def expand(
        self, batch_shape: torch.Size | tuple[int, ...], _instance: TrajectoryMixture | None = None
    ) -> TrajectoryMixture:
        batch_shape = torch.Size(batch_shape)
        return TrajectoryMixture(
            self.logits.expand(*batch_shape, self.num_modes),
            self.loc.expand(*batch_shape, *self.loc.shape[-3:]),
            self.scale_tril.expand(*batch_shape, *self.scale_tril.shape[-4:]),
            validate_args=False,
        )

    @property
    def deterministic_sample(self) -> Tensor:
        """The mean of the most likely mode, ``[..., T, 2]`` (TorchRL's ``DETERMINISTIC`` exploration type)."""
        best = self.logits.argmax(-1)
        return self._gather_mode(best)[0]
