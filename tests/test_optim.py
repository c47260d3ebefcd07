"""warmup_cosine_lr (the tokenizer and LM schedules) and is_distributed."""

import math

import pytest

from lerobot_salt.optim import is_distributed, warmup_cosine_lr


def test_tokenizer_schedule_overlaps_warmup_and_decay_and_holds_the_floor():
    lr = lambda s: warmup_cosine_lr(s, 2.0, warmup_steps=4, decay_steps=10, min_ratio=0.1)  # noqa: E731
    assert lr(0) == pytest.approx(2.0 * 0.25)  # warmup 1/4 of the undecayed lr
    assert lr(3) == pytest.approx(2.0 * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * 0.3))))
    assert lr(5) == pytest.approx(2.0 * (0.1 + 0.9 * 0.5))  # halfway: the mean of lr and the floor
    assert lr(10) == pytest.approx(0.2) and lr(50) == pytest.approx(0.2)  # the floor, held
    assert warmup_cosine_lr(7, 2.0, warmup_steps=0, decay_steps=0, min_ratio=0.1) == 2.0  # constant


def test_lm_schedule_decays_from_the_end_of_warmup_to_the_last_step():
    steps, warmup = 300, 30
    lr = lambda s: warmup_cosine_lr(s, 3e-3, warmup, steps - warmup, 0.1, decay_start=warmup)  # noqa: E731
    assert [lr(s) for s in (0, 14, 29)] == pytest.approx([3e-3 / 30, 3e-3 * 15 / 30, 3e-3])
    assert lr(30) == 3e-3 and lr(165) == pytest.approx(3e-3 * 0.55)
    # The LM's own formula before it used this helper: the same float32 learning rate at every step.
    old = [
        3e-3 * (s + 1) / warmup
        if s < warmup
        else 3e-3 * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * (s - warmup) / (steps - warmup))))
        for s in range(steps)
    ]
    import numpy as np

    assert np.array_equal(np.float32(old), np.float32([lr(s) for s in range(steps)]))


def test_a_single_process_is_not_distributed():
    assert is_distributed() is False
