"""Every script in ``examples/`` runs, in-process, on tiny offline data and models the suite builds itself.

Each example is loaded from its file and its ``main(argv)`` called with the flags a user would pass; the
assertions check what it returns / writes against direct computations.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch

from lerobot_salt.tokenizers import ActionTokenizer

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def load_example(name: str):
    """The example script ``examples/<name>.py`` as a module (its ``main`` not yet run)."""
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_quickstart_trains_saves_round_trips_and_probes(synthetic_dataset, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = tmp_path / "quickstart"
    summary = load_example("1_tokenizer_quickstart").main(
        [
            f"--dataset_repo_id={synthetic_dataset.repo_id}",
            f"--dataset_root={synthetic_dataset.root}",
            f"--output_dir={out}",
            "--steps=20",
            "--latent_dim=16",
            "--codebook_size=16",
            "--probe_epochs=2",
            "--probe_folds=2",
        ]
    )
    # The saved artifact reproduces the printed ids of the dataset's first chunk.
    tok = ActionTokenizer.from_pretrained(out / "tokenizer")
    ds = LeRobotDataset(synthetic_dataset.repo_id, root=synthetic_dataset.root)
    raw = torch.stack([ds[i]["action"] for i in range(8)])[None]  # episode 0 is longer than 8 frames
    assert summary["ids"] == tok.encode(tok.normalize(raw)).ids[0].tolist() and len(summary["ids"]) == 7
    recon = tok.unnormalize(tok.decode(tok.encode(tok.normalize(raw)).ids).actions)
    assert summary["chunk_raw_l1"] == pytest.approx((recon - raw).abs().mean().item(), rel=1e-5)
    metrics = json.loads((out / "metrics.json").read_text())
    assert summary["metrics"]["heldout"] == metrics["heldout"] and metrics["tokens_per_chunk"] == 7.0
    from collections import Counter

    from lerobot_salt.data.verbs import VerbLabels

    counts = Counter(VerbLabels.load(synthetic_dataset.root).episodes.values())
    kept = {verb: n for verb, n in counts.items() if n >= 2}  # verbs with >= --probe_folds episodes
    probe = summary["probe"]
    assert sorted(probe["classes"]) == sorted(kept) and probe["n_episodes"] == sum(kept.values())
    assert sum(map(sum, probe["confusion"])) == sum(kept.values())
    assert json.loads((out / "quickstart.json").read_text())["ids"] == summary["ids"]


# ------------------------------------------------------------------------------------------ 2: the Hub
@pytest.fixture(scope="module")
def trained_vqvae(synthetic_dataset, tmp_path_factory) -> Path:
    """A tiny VQ-VAE run directory (tokenizer/, metrics.json, training_curves.png) on the synthetic fixture."""
    import draccus

    from lerobot_salt.tokenizers.training import TrainTokenizerConfig, run

    out = tmp_path_factory.mktemp("vqvae_run")
    args = [
        f"--dataset.repo_id={synthetic_dataset.repo_id}", f"--dataset.root={synthetic_dataset.root}",
        f"--output_dir={out}", "--tokenizer.type=vqvae", "--tokenizer.latent_dim=16", "--tokenizer.codebook_size=16",
        "--tokenizer.encoder_hidden=[32]", "--steps=8", "--batch_size=4", "--eval_freq=4", "--save_freq=0",
        "--log_freq=2",
    ]  # fmt: skip
    run(draccus.parse(TrainTokenizerConfig, args=args))
    return out


@pytest.mark.parametrize("mode", ["main", "branch", "pr"])
def test_hub_example_pushes_and_loads_back_by_repo_id(mode, trained_vqvae, fake_hub, tmp_path):
    flags = {"main": [], "branch": ["--revision=v1"], "pr": ["--create_pr"]}[mode]
    if mode == "pr":  # a PR needs an existing repo: a first push to main
        ActionTokenizer.from_pretrained(trained_vqvae / "tokenizer").push_to_hub("someone/vq")
    out = load_example("2_tokenizer_hub").main(
        [f"--tokenizer_dir={trained_vqvae / 'tokenizer'}", "--hub_repo_id=someone/vq", "--private",
         f"--cache_dir={tmp_path / 'cache'}", *flags]
    )  # fmt: skip
    assert out["same_ids"] and out["same_state"]
    assert out["uploaded_extra"] == ["metrics.json", "training_curves.png"]
    ref = {"main": "main", "branch": "v1", "pr": "refs/pr/1"}[mode]
    commit = fake_hub.commits[-1]
    assert commit["ref"] == ref
    assert commit["files"] == sorted(
        ["README.md", "model.safetensors", "tokenizer_config.json", "metrics.json", "training_curves.png"]
    )
    files = fake_hub.files("someone/vq", ref)
    assert files["metrics.json"] == (trained_vqvae / "metrics.json").read_bytes()
    assert files["model.safetensors"] == (trained_vqvae / "tokenizer" / "model.safetensors").read_bytes()
    heldout_l1 = json.loads((trained_vqvae / "metrics.json").read_text())["heldout"]["l1"]
    assert f"| {heldout_l1:.4f} |" in files["README.md"].decode()
    # The download went to the example's --cache_dir.
    assert list((tmp_path / "cache").glob("models--someone--vq/snapshots/*/model.safetensors"))


# ----------------------------------------------------------------------- 3: the step in your pipeline
def test_processor_step_example_tokens_equal_direct_encoding(trained_vqvae, synthetic_dataset, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = load_example("3_processor_step_in_pipeline").main(
        [f"--tokenizer_dir={trained_vqvae / 'tokenizer'}", f"--dataset_repo_id={synthetic_dataset.repo_id}",
         f"--dataset_root={synthetic_dataset.root}", f"--output_dir={tmp_path / 'pipe'}", "--batch_size=8",
         "--num_batches=3"]
    )  # fmt: skip
    tok = ActionTokenizer.from_pretrained(trained_vqvae / "tokenizer")
    ds = LeRobotDataset(
        synthetic_dataset.repo_id,
        root=synthetic_dataset.root,
        delta_timestamps={"action": [i / ds_fps(synthetic_dataset) for i in range(8)]},
    )
    raw = torch.stack([ds[i]["action"] for i in range(24)])  # the 3 batches of 8, unshuffled
    ids = tok.encode(tok.normalize(raw)).ids
    assert torch.equal(out["first"]["tokens"], ids[:8]) and bool(out["first"]["mask"].all())
    assert torch.equal(out["usage"], torch.bincount(ids.flatten(), minlength=tok.vocab_size))
    assert out["reloaded_same"]
    assert "my_action_pipeline.json" in out["saved"]
    assert any(name.endswith("salt_action_tokenizer.safetensors") for name in out["saved"])


def ds_fps(synthetic_dataset) -> int:
    return json.loads((synthetic_dataset.root / "meta" / "info.json").read_text())["fps"]
