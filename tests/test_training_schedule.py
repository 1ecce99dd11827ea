"""The learning-rate schedule: closed-form values at the warm-up, the middle and the end."""

import math

import pytest

from rl_prior.training.schedule import learning_rate


def test_cosine_schedule_closed_form() -> None:
    lr, steps, warmup, m = 1e-3, 110, 10, 0.05
    rates = [learning_rate(s, lr, steps, "cosine", warmup, m) for s in range(steps)]
    assert rates[0] == pytest.approx(lr / warmup)
    assert rates[warmup - 1] == pytest.approx(lr)
    assert rates[warmup] == pytest.approx(lr)  # the decay starts at lr
    mid = warmup + (steps - warmup - 1) / 2
    assert learning_rate(int(mid), lr, steps, "cosine", warmup, m) == pytest.approx(
        lr * (m + (1 - m) * 0.5 * (1 + math.cos(math.pi * int(mid - warmup) / (steps - warmup - 1))))
    )
    assert rates[-1] == pytest.approx(m * lr)
    assert all(a >= b for a, b in zip(rates[warmup:-1], rates[warmup + 1 :], strict=True))  # monotone decay


def test_constant_and_bad_schedule() -> None:
    assert learning_rate(7, 3e-4, 10, "constant", 5) == 3e-4
    with pytest.raises(ValueError, match="optim.schedule must be one of"):
        learning_rate(0, 1e-3, 10, "linear")
