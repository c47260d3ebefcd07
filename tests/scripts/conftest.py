"""Shared by the lerobot-salt-train-tokenizer tests: the bridge-like dataset, the CLI call, a tiny VQ-VAE run."""

import sys

import pytest

from lerobot_salt.scripts import train_tokenizer
from tests.tokenizers.conftest import build_action_dataset

TINY_VQ = [
    "--tokenizer.type=vqvae",
    "--tokenizer.latent_dim=16",
    "--tokenizer.encoder_hidden=[32]",
    "--tokenizer.num_quantizers=3",
    "--tokenizer.codebook_size=16",
]


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    """20 bridge-like episodes (18 train / 2 held out), built once per test module."""
    root = tmp_path_factory.mktemp("cli") / "dataset"
    build_action_dataset(root, n_episodes=20, seed=3)
    return root


def cli(monkeypatch, *args):
    """``lerobot-salt-train-tokenizer *args`` in this process; returns its final metrics."""
    monkeypatch.setattr(sys, "argv", ["lerobot-salt-train-tokenizer", *args])
    return train_tokenizer.train_tokenizer()


def tiny_vq_flags(dataset_root, out, *, steps: int, save_freq: int, extra: tuple[str, ...] = ()) -> list[str]:
    """A tiny VQ-VAE run on ``dataset_root``: 4 episodes a step, train rows every 2 steps, held-out every 3."""
    return [
        "--dataset.repo_id=local/bridge_like",
        f"--dataset.root={dataset_root}",
        *TINY_VQ,
        f"--steps={steps}",
        "--batch_size=4",
        "--log_freq=2",
        "--eval_freq=3",
        f"--save_freq={save_freq}",
        *extra,
        f"--output_dir={out}",
    ]
