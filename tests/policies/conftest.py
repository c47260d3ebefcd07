"""Session fixtures for the salt_minivla tests: a tiny image dataset, tiny vision towers, fitted tokenizers.

Everything is built offline and loaded through the same ``from_pretrained(path)`` calls that load the real
hub backbones. The dataset is a stand-in for ``tests/fixtures/datasets.py`` (the synthetic generator): 32x32
uint8 images whose coloured square moves with the action, a 7-D state, 7-D Bridge-like actions whose
direction depends on the instruction, and a binary gripper.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from lerobot_salt.policies.salt_minivla.backbones import build_tiny_vision_towers
from tests.fixtures.tiny_models import INSTRUCTIONS

REPO_ID = "local/salt_minivla_tiny"
IMAGE_KEY = "observation.images.image_0"
TASKS = INSTRUCTIONS[:4]
# Instruction -> mean delta-xyz direction of its episodes.
DIRECTIONS = {
    TASKS[0]: (1.0, 0.0, -0.5),
    TASKS[1]: (0.0, 1.0, 0.0),
    TASKS[2]: (-1.0, 0.0, 0.0),
    TASKS[3]: (0.0, -1.0, 0.5),
}
EPISODES, FRAMES = 8, 16


def _episode(rng: np.random.Generator, task: str) -> tuple[np.ndarray, np.ndarray]:
    """Raw actions (F, 7) and uint8 images (F, 32, 32, 3) of one episode."""
    t = np.linspace(0.0, 1.0, FRAMES)[:, None]
    xyz = 0.02 * np.sin(np.pi * t) * np.asarray(DIRECTIONS[task]) + 0.001 * rng.normal(size=(FRAMES, 3))
    rot = 0.02 * np.sin(2 * np.pi * t) * rng.normal(size=3) + 0.002 * rng.normal(size=(FRAMES, 3))
    grip = np.where(np.arange(FRAMES)[:, None] < FRAMES // 2, 1.0, 0.0)
    actions = np.concatenate([xyz, rot, grip], axis=1).astype(np.float32)
    images = np.zeros((FRAMES, 32, 32, 3), dtype=np.uint8)
    pos = np.cumsum(actions[:, :2], axis=0) * 300 + 12  # the square drifts with the motion
    for f in range(FRAMES):
        r, c = np.clip(pos[f].astype(int), 0, 24)
        images[f, r : r + 8, c : c + 8] = (200, 60 + 40 * TASKS.index(task), 255 * int(grip[f, 0]))
    return actions, images


def build_policy_dataset(root: Path, seed: int = 0) -> Path:
    """Write the tiny LeRobotDataset (v3.0, image features, no video) at ``root``."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        IMAGE_KEY: {"dtype": "image", "shape": (32, 32, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (7,), "names": None},
        "action": {
            "dtype": "float32",
            "shape": (7,),
            "names": ["x", "y", "z", "roll", "pitch", "yaw", "gripper"],
        },
    }
    ds = LeRobotDataset.create(REPO_ID, fps=5, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(seed)
    for e in range(EPISODES):
        task = TASKS[e % len(TASKS)]
        actions, images = _episode(rng, task)
        state = np.cumsum(actions, axis=0).astype(np.float32)
        for f in range(FRAMES):
            ds.add_frame(
                {IMAGE_KEY: images[f], "observation.state": state[f], "action": actions[f], "task": task}
            )
        ds.save_episode()
    ds.finalize()
    return root


def build_vision_towers(out: Path) -> list[Path]:
    """A tiny DINOv2-with-registers and a tiny full SigLIP + processors (the library's builder, seed 0)."""
    return build_tiny_vision_towers(out, seed=0)


def train_tokenizers(dataset_root: Path, out: Path, lm_dir: Path) -> dict[str, Path]:
    """Bin, FAST, VQ-VAE and SALT artifacts fitted / trained on the dataset with the tokenizer CLI's ``run``.

    SALT aligns through the tiny LM (its latent width is the LM's hidden size, 64) and saves as ``vqvae``.
    """
    import draccus

    from lerobot_salt.tokenizers.training import TrainTokenizerConfig, run

    specs = {
        "bin": ["--tokenizer.type=bin"],
        "fast": ["--tokenizer.type=fast", "--tokenizer.vocab_size=64"],
        "vqvae": [
            "--tokenizer.type=vqvae",
            "--tokenizer.latent_dim=32",
            "--tokenizer.codebook_size=16",
            "--tokenizer.encoder_hidden=[32]",
            "--steps=30",
            "--batch_size=4",
        ],
        "salt": [
            "--tokenizer.type=salt",
            "--tokenizer.latent_dim=64",
            "--tokenizer.codebook_size=16",
            "--tokenizer.encoder_hidden=[32]",
            f"--tokenizer.align.lm={lm_dir}",
            "--tokenizer.align.weight=0.5",
            "--steps=6",
            "--batch_size=4",
        ],
    }
    dirs: dict[str, Path] = {}
    for name, args in specs.items():
        cfg = draccus.parse(
            TrainTokenizerConfig,
            args=[
                f"--dataset.repo_id={REPO_ID}",
                f"--dataset.root={dataset_root}",
                f"--output_dir={out / name}",
                "--log_freq=1000",
                "--eval_freq=0",
                "--save_freq=0",
                *args,
            ],
        )
        run(cfg)
        dirs[name] = out / name / "tokenizer"
    return dirs


@pytest.fixture(scope="session")
def policy_dataset(tmp_path_factory) -> Path:
    """Root of the tiny image dataset (repo id ``REPO_ID``)."""
    return build_policy_dataset(tmp_path_factory.mktemp("policy_data") / "dataset")


@pytest.fixture(scope="session")
def vision_dirs(tmp_path_factory) -> list[Path]:
    """Directories of the two tiny vision towers (DINOv2-with-registers, SigLIP)."""
    return build_vision_towers(tmp_path_factory.mktemp("vision"))


@pytest.fixture(scope="session")
def tokenizer_dirs(policy_dataset, tiny_lm_dir, tmp_path_factory) -> dict[str, Path]:
    """``{"bin", "fast", "vqvae", "salt"}`` -> saved tokenizer directory, fitted on ``policy_dataset``."""
    return train_tokenizers(policy_dataset, tmp_path_factory.mktemp("tokenizers"), tiny_lm_dir)


# A prompt without YAML-special characters, short for the tiny LM's byte-level BPE.
PROMPT = "In {instruction} Out"


def policy_config(tokenizer_dir: Path, vision: list[Path], lm_dir: Path, **overrides):
    """A SaltMinivlaConfig on the tiny backbones (CPU, float32)."""
    from lerobot_salt.policies.salt_minivla import SaltMinivlaConfig

    kwargs = {
        "action_tokenizer": str(tokenizer_dir),
        "vision_backbones": [str(v) for v in vision],
        "lm_backbone": str(lm_dir),
        "prompt_template": PROMPT,
        "device": "cpu",
        "dtype": "float32",
        **overrides,
    }
    return SaltMinivlaConfig(**kwargs)


def make_tiny_policy(kind: str, dataset_root: Path, tokenizer_dirs, vision, lm_dir, **overrides):
    """``(policy, preprocessor, postprocessor, dataset)`` built through LeRobot's factories."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    torch.manual_seed(0)
    cfg = policy_config(tokenizer_dirs[kind], vision, lm_dir, **overrides)
    meta = LeRobotDatasetMetadata(REPO_ID, root=dataset_root)
    policy = make_policy(cfg, ds_meta=meta)
    pre, post = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    ds = LeRobotDataset(REPO_ID, root=dataset_root, delta_timestamps=resolve_delta_timestamps(cfg, meta))
    return policy, pre, post, ds


def fixed_batch(dataset, indices=(0, 17, 33, 50)) -> dict:
    """A deterministic raw batch (as a DataLoader would collate it) of dataset frames."""
    from torch.utils.data import default_collate

    return default_collate([dataset[i] for i in indices])


@pytest.fixture(scope="session")
def tiny_policies(policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir):
    """Cache of ``kind -> (policy, pre, post, dataset)`` for bin / fast / vqvae."""
    cache = {}

    def get(kind: str):
        if kind not in cache:
            cache[kind] = make_tiny_policy(kind, policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir)
        return cache[kind]

    return get


def make_distinguishable(policy, seed: int = 0, qk_std: float = 0.3):
    """Re-draw the action rows and the attention projections so that decoding depends on every input.

    An untrained policy fresh from ``make_tiny_policy`` cannot tell one action id from another: its action
    rows are the mean of the LM's word rows plus a tiny covariance draw (all within ~3e-6 of each other), so
    the logits over the allowed ids agree to ~3e-5 and no test could see a wrong id. Here:

    - the action rows (input embedding = tied output head) are redrawn i.i.d. N(0, 0.02^2), the scale of the
      LM's own word rows (Qwen's ``initializer_range``), so different ids have clearly different logits;
    - every layer's q / k projections are redrawn at std ``qk_std`` (0.3), so attention is sharp and content-
      and position-dependent, as in a trained LM, instead of near uniform (std 0.02 gives attention logits
      ~0.1, and neither the image nor RoPE positions would move an argmax).

    Measured on the tiny fixture (vqvae, the 4 frames of ``fixed_batch``): the top-1 / top-2 logit margin is
    >= 1e-3 at every position (float noise between cached and uncached paths is ~1e-6); a zero image changes
    ~75% of the ids, a missing /255 ~64%, decode positions shifted by one 29-75%.
    """
    lm = policy.model.lm
    vocab = policy.model.action_vocab
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        rows = torch.randn(vocab.num_rows, lm.config.hidden_size, generator=gen) * 0.02
        lm.get_input_embeddings().weight[vocab.start : vocab.end] = rows
        head = lm.get_output_embeddings().weight
        if head.data_ptr() != lm.get_input_embeddings().weight.data_ptr():
            head[vocab.start : vocab.end] = rows
        for layer in lm.model.layers:
            for proj in (layer.self_attn.q_proj, layer.self_attn.k_proj):
                proj.weight.copy_(torch.randn(proj.weight.shape, generator=gen) * qk_std)
    policy.eval()
    return policy


@pytest.fixture(scope="session")
def distinct_policies(policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir):
    """Cache of ``kind -> (policy, pre, post, dataset)`` whose outputs depend on ids, images and positions
    (:func:`make_distinguishable`); never trained, so tests may not change its weights."""
    cache = {}

    def get(kind: str):
        if kind not in cache:
            policy, pre, post, ds = make_tiny_policy(
                kind, policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir
            )
            cache[kind] = (make_distinguishable(policy), pre, post, ds)
        return cache[kind]

    return get
