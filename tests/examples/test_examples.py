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
