"""``lerobot-salt-train-tokenizer`` on 2 CPU processes (gloo) equals one process with the same global batch.

Each test launches the README's command, ``accelerate launch --multi_gpu --num_processes=2 -m
lerobot_salt.scripts.train_tokenizer ...``, on CPU (``CUDA_VISIBLE_DEVICES=""``: gloo, whatever the machine),
and runs the same flags in this process; ``--batch_size`` is the global batch in both. The dataset's episodes
have 13 to 36 frames, so the two processes' slices hold different numbers of chunks (checked), and
8 steps of 6 episodes over 27 train episodes cross epochs and re-seed dead codes (checked): a mean of the
processes' means, a strided split or rank 0's k-means on its own rows would each differ.

Tolerances: both runs compute the same sums, split in two and added in another order, in float32 (eps
1.2e-7), for 8 steps; the observed differences are <= 2e-7 (losses, relative) and <= 7e-7 (weights,
absolute), so ``rtol=1e-5`` on the losses and ``atol=rtol=1e-5`` on the weights leave > 10x. Measured on
this test with the bug put back: each process's plain mean (no ``mean_share``) moves the step-1 commitment
loss by 1.0 % (1000x the tolerance), a strided split (``picked[rank::2]``) by 52 %.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import draccus
import numpy as np
import pytest
import torch.distributed as dist
from safetensors.torch import load_file

from lerobot_salt.tokenizers import training
from lerobot_salt.tokenizers.base import ActionTokenizer
from lerobot_salt.tokenizers.chunking import collate_episodes
from lerobot_salt.tokenizers.rvq import ResidualVQ
from tests.fixtures.launch import accelerate_two_processes, free_port, run_logged

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not (dist.is_available() and dist.is_gloo_available()), reason="torch.distributed has no gloo backend"
    ),
]
STEPS, BATCH = 8, 6
COMMON = [
    "--dataset.repo_id=local/bridge_like",
    "--tokenizer.encoder_hidden=[32]",
    "--tokenizer.num_quantizers=3",
    "--tokenizer.codebook_size=16",
    "--tokenizer.threshold_dead_code=0.3",
    f"--steps={STEPS}",
    f"--batch_size={BATCH}",
    "--log_freq=1",
    "--eval_freq=4",
    "--save_freq=4",
    "--seed=7",
]
LOSS_TERMS = {"loss", "recon_l1", "commit_loss", "codebook_loss"}


def launch_two_processes(args: list[str], log: Path) -> str:
    """The README's multi-process command, on 2 CPU processes; returns its output."""
    port = free_port()
    cmd = [*accelerate_two_processes(port), "-m", "lerobot_salt.scripts.train_tokenizer", *args]
    return run_logged(cmd, port, log, timeout=600)


def run_one_process(args: list[str], monkeypatch) -> int:
    """The same flags in this process; returns how many dead codes it re-seeded."""
    reseeded = []
    real = ResidualVQ._reseed_dead_codes

    def counting(self, g, residual):
        reseeded.append(int((self.cluster_size[g] < self.threshold_dead_code).sum()))
        return real(self, g, residual)

    monkeypatch.setattr(ResidualVQ, "_reseed_dead_codes", counting)
    training.run(draccus.parse(training.TrainTokenizerConfig, args=args))
    return sum(reseeded)


def chunks_per_process(cfg: training.TrainTokenizerConfig) -> list[tuple[int, int]]:
    """(chunks of process 0, chunks of process 1) at every step of ``cfg``'s run on 2 processes."""
    train, _ = training.prepare_data(cfg)
    stats = training.build_tokenizer(cfg, train).stats
    out = []
    for step in range(cfg.steps):
        picked = training.episode_batch_indices(len(train), cfg.batch_size, step, cfg.seed)
        counts = []
        for rank in (0, 1):
            eps = [train[i] for i in training.process_slice(picked, rank, 2)]
            counts.append(collate_episodes(eps, stats, cfg.tokenizer.chunk_size).num_chunks)
        out.append(tuple(counts))
    return out


def assert_runs_match(one: Path, two: Path, terms: set[str]) -> None:
    m1, m2 = (json.loads((d / "metrics.json").read_text()) for d in (one, two))
    rows1, rows2 = m1["history"]["train"], m2["history"]["train"]
    assert [r["step"] for r in rows2] == [r["step"] for r in rows1] == list(range(1, STEPS + 1))
    for r1, r2 in zip(rows1, rows2, strict=True):  # the global batch's loss terms at every step
        for k in sorted(terms):
            np.testing.assert_allclose(r2[k], r1[k], rtol=1e-5, atol=1e-7, err_msg=f"step {r1['step']} {k}")
    for step in (STEPS // 2, STEPS):  # every tensor of the objective: weights, codebooks, EMA state, gain
        a = load_file(str(one / "checkpoints" / f"{step:06d}" / "model.safetensors"))
        b = load_file(str(two / "checkpoints" / f"{step:06d}" / "model.safetensors"))
        assert set(a) == set(b)
        for k in a:
            np.testing.assert_allclose(b[k].numpy(), a[k].numpy(), rtol=1e-5, atol=1e-5, err_msg=k)
    np.testing.assert_allclose(m2["heldout"]["l1"], m1["heldout"]["l1"], rtol=1e-5)
    assert m2["heldout"]["token_usage"] == m1["heldout"]["token_usage"]
    tok1, tok2 = (ActionTokenizer.from_pretrained(d / "tokenizer").state_dict() for d in (one, two))
    for k in tok1:
        np.testing.assert_allclose(tok2[k].numpy(), tok1[k].numpy(), rtol=1e-5, atol=1e-5, err_msg=k)
    # Only the main process wrote: one run's files, nothing left half-written.
    assert sorted(p.name for p in (two / "checkpoints").iterdir()) == ["000004", "000008", "last"]
    assert sorted(p.name for p in two.iterdir()) == sorted(p.name for p in one.iterdir())


@pytest.fixture(scope="module")
def shares_differ(action_dataset):
    """The two processes' chunk counts differ at most steps (so a mean of their means would be wrong)."""
    root, _ = action_dataset
    cfg = draccus.parse(
        training.TrainTokenizerConfig,
        args=[*COMMON, f"--dataset.root={root}", "--tokenizer.type=vqvae", "--output_dir=unused"],
    )
    counts = chunks_per_process(cfg)
    assert sum(a != b for a, b in counts) >= STEPS // 2, counts
    return counts


def test_vqvae_on_two_processes_equals_one_process(action_dataset, shares_differ, tmp_path, monkeypatch):
    root, _ = action_dataset
    args = [*COMMON, f"--dataset.root={root}", "--tokenizer.type=vqvae", "--tokenizer.latent_dim=16"]
    log = launch_two_processes([*args, f"--output_dir={tmp_path / 'two'}"], tmp_path / "two.log")
    assert re.search(r"2 processes \(MULTI_CPU, cpu\)", log), log[-2000:]
    assert run_one_process([*args, f"--output_dir={tmp_path / 'one'}"], monkeypatch) > 0
    assert_runs_match(tmp_path / "one", tmp_path / "two", LOSS_TERMS)


def test_salt_on_two_processes_equals_one_process(
    action_dataset, shares_differ, tiny_lm_dir, tmp_path, monkeypatch
):
    root, _ = action_dataset
    args = [
        *COMMON,
        f"--dataset.root={root}",
        "--tokenizer.type=salt",
        "--tokenizer.latent_dim=64",  # the tiny LM's hidden size
        f"--tokenizer.align.lm={tiny_lm_dir}",
        "--tokenizer.align.weight=0.5",
        "--tokenizer.align.max_chunks=4",
    ]
    log = launch_two_processes([*args, f"--output_dir={tmp_path / 'two'}"], tmp_path / "two.log")
    assert re.search(r"2 processes \(MULTI_CPU, cpu\)", log), log[-2000:]
    assert run_one_process([*args, f"--output_dir={tmp_path / 'one'}"], monkeypatch) > 0
    assert_runs_match(tmp_path / "one", tmp_path / "two", LOSS_TERMS | {"align_loss"})
    gain = json.loads((tmp_path / "two" / "metrics.json").read_text())["history"]["train"][0]["align_gain"]
    assert gain != 1.0  # initialised from the batch's RMS (the same on both, checked with the state above)
