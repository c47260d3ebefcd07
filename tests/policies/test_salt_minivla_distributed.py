"""``lerobot-train`` of salt_minivla on 2 CPU processes (gloo, DDP) equals one process with the same global batch.

LeRobot's ``--batch_size`` is per process: 2 processes x 2 samples against 1 process x 4. LeRobot 0.6.1's
``EpisodeAwareSampler`` draws the same permutation on every rank and accelerate's ``BatchSamplerShard`` hands
rank ``r`` the batches ``r, r + 2, ...`` of size 2, so step ``s`` of the 2-process run reads samples
``4s .. 4s + 3`` of that permutation, split 2 / 2: exactly the one-process batch of step ``s``. The loss is a
mean over action tokens and every sample has the same number of them (VQ-VAE: one id per residual group),
so DDP's average of the two processes' gradients is the one-process gradient, and AdamW, the clip and the
schedule then take the same step. (With FAST's variable-length ids, each process's mean weighs its tokens
differently and the runs differ by that weighting: not tested, not a bug of DDP.) Nothing in the policy's
forward draws random numbers (no dropout in training mode, no augmentation), so the rank's RNG stream does
not matter; DDP broadcasts rank 0's initial weights, which every rank built from the same seed anyway.

Compared (both runs are subprocesses, the same lerobot-train command but the launcher and --batch_size): the
loss and the gradient norm LeRobot logs at every step (3 printed decimals; for the 2-process run the loss is
the mean over ranks, i.e. the global batch's, and the norm is taken after DDP's all-reduce), and every weight
after the last step. The weights are not bit-equal: float32 gradient sums split in two differ by ~1e-7
relative, and AdamW divides each gradient by its own running RMS, so an element whose gradient is near zero
turns that noise into a visible step (up to lr = 1e-3). Measured with these two commands on data, towers,
LM and tokenizer from this conftest's builders (2 CPU cores, load ~14):
losses and norms equal at all 4 steps, ``||w_1 - w_2|| / ||w_1|| = 1.8e-5``, 450 of 255,366 elements
(0.18 %) differ by more than 1e-5, the largest by 5.3e-4. Tolerances: relative norm 1e-4, at most 1 % of the
elements beyond 1e-5.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
from safetensors.torch import load_file

from tests.fixtures.launch import accelerate_two_processes, free_port, run_logged
from tests.policies.test_salt_minivla_e2e import BIN, train_args

STEPS = 4
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not (dist.is_available() and dist.is_gloo_available()), reason="torch.distributed has no gloo backend"
    ),
]


def with_batch_size(args: list[str], batch_size: int) -> list[str]:
    """The e2e command line with another per-process --batch_size (and one checkpoint, at the end)."""
    out = [a for a in args if not a.startswith(("--batch_size=", "--save_freq="))]
    assert len(out) == len(args) - 2
    return [*out, f"--batch_size={batch_size}", f"--save_freq={STEPS}"]


def logged(log: str) -> dict[int, tuple[str, str]]:
    """step -> (loss, grad norm) as LeRobot printed them."""
    return {
        int(s): (loss, grdn)
        for s, loss, grdn in re.findall(r"step:(\d+) .*? loss:([0-9.]+) grdn:([0-9.]+)", log)
    }


def run_train(prefix: list[str], args: list[str], log: Path, port: int) -> str:
    return run_logged([*prefix, str(BIN / "lerobot-train"), *args], port, log, timeout=1800)


@pytest.mark.timeout(3600)  # two lerobot-train runs; ~20 min each at load 14 on 2 cores
def test_lerobot_train_on_two_processes_equals_one_process(
    policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir, tmp_path
):
    base = train_args(
        tokenizer_dirs["vqvae"], policy_dataset, vision_dirs, tiny_lm_dir, tmp_path / "x", STEPS
    )
    port = free_port()
    runs = {}
    for name, prefix, batch in [("two", accelerate_two_processes(port), 2), ("one", [], 4)]:
        args = [a if not a.startswith("--output_dir=") else f"--output_dir={tmp_path / name}" for a in base]
        runs[name] = run_train(prefix, with_batch_size(args, batch), tmp_path / f"{name}.log", port)
    assert "Effective batch size: 2 x 2 = 4" in runs["two"], runs["two"][-2000:]
    assert "Effective batch size: 4 x 1 = 4" in runs["one"], runs["one"][-2000:]
    one, two = logged(runs["one"]), logged(runs["two"])
    assert sorted(one) == sorted(two) == list(range(1, STEPS + 1)), (one, two)
    for step in one:  # 3 printed decimals: equal up to the last digit's rounding
        assert [float(v) for v in two[step]] == pytest.approx([float(v) for v in one[step]], abs=1.5e-3), step
    ckpt = Path("checkpoints") / f"{STEPS:06d}" / "pretrained_model" / "model.safetensors"
    a, b = load_file(str(tmp_path / "one" / ckpt)), load_file(str(tmp_path / "two" / ckpt))
    assert set(a) == set(b)
    diff = torch.cat([(a[k].double() - b[k].double()).flatten() for k in a if a[k].is_floating_point()])
    ref = torch.cat([a[k].double().flatten() for k in a if a[k].is_floating_point()])
    assert float(diff.norm() / ref.norm()) < 1e-4
    assert float((diff.abs() > 1e-5).double().mean()) < 0.01
