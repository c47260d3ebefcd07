"""The verb probe: formulas, separable vs random labels, input layout, and the lerobot-salt-probe CLI."""

import json
import sys

import numpy as np
import pytest
import torch

from lerobot_salt.analysis.probes import (
    ProbeConfig,
    ProbeInputs,
    continuous_inputs,
    label_entropy_bits,
    mutual_information_bits,
    run_probe,
    token_inputs,
)
from lerobot_salt.tokenizers import VQVAEConfig, VQVAETokenizer, compute_action_stats
from lerobot_salt.tokenizers.chunking import Episode, chunk_episode

FAST = ProbeConfig(d_model=16, num_heads=2, num_layers=1, max_epochs=12, patience=12, lr=1e-2, batch_size=16)


def token_sequences(n_per_class=20, n_classes=3, length=14, seed=0) -> tuple[ProbeInputs, np.ndarray]:
    """Random ids in [0, 16) with the class's marker id 16 + c at three random positions."""
    rng = np.random.default_rng(seed)
    y = np.repeat(np.arange(n_classes), n_per_class)
    ids = rng.integers(0, 16, size=(len(y), length))
    for i, c in enumerate(y):
        ids[i, rng.choice(length, 3, replace=False)] = 16 + c
    ids_t = torch.as_tensor(ids)
    slot = torch.arange(length).remainder(7).expand_as(ids_t)
    return ProbeInputs(ids_t, None, slot, torch.ones_like(ids_t, dtype=torch.bool)), y


def test_entropy_and_mutual_information_formulas():
    assert label_entropy_bits(np.array([0, 0, 1, 1])) == pytest.approx(1.0)
    h = -(0.75 * np.log2(0.75) + 0.25 * np.log2(0.25))
    assert label_entropy_bits(np.array([0, 0, 0, 1])) == pytest.approx(h)
    assert mutual_information_bits(np.array([0, 0, 0, 1]), 0.3) == pytest.approx(h - 0.3)
    assert label_entropy_bits(np.array([2, 2, 2])) == 0.0


def test_probe_reads_a_separable_signal():
    inputs, y = token_sequences()
    res = run_probe(inputs, y, ["a", "b", "c"], FAST, mode="tokens")
    assert res.macro_f1 > 0.9 and res.accuracy > 0.9 and res.per_class_accuracy > 0.9
    assert res.mutual_information_bits > 1.0  # of H(Y) = log2(3) = 1.585 bits
    assert res.label_entropy_bits == pytest.approx(np.log2(3))
    assert len(res.folds) == 5 and np.array(res.confusion).sum() == len(y)
    # Standard errors are over folds: std(ddof=1) / sqrt(5).
    f1 = np.array([f["macro_f1"] for f in res.folds])
    assert res.macro_f1_se == pytest.approx(f1.std(ddof=1) / np.sqrt(5))


def test_probe_on_random_labels_is_near_chance():
    inputs, _ = token_sequences(n_per_class=30)
    y = np.random.default_rng(1).permutation(np.repeat(np.arange(3), 30))
    res = run_probe(inputs, y, ["a", "b", "c"], FAST, mode="tokens")
    # Chance is 1/3; 90 episodes in 5 folds put a 2-sigma band of about +-0.1 around the fold mean.
    assert res.accuracy < 0.5 and res.macro_f1 < 0.5
    assert res.mutual_information_bits < 0.2  # early stopping keeps CE near H(Y): the estimate is ~0 or below


def test_continuous_mode_reads_the_motion():
    rng = np.random.default_rng(0)
    episodes, y = [], []
    for i in range(45):
        c = i % 3
        a = rng.normal(0, 0.01, size=(int(rng.integers(12, 30)), 7)).astype(np.float32)
        a[:, c] += 0.03  # the class moves along its own axis
        a[:, 6] = 1.0
        episodes.append(Episode(index=i, actions=a, task="t"))
        y.append(c)
    stats = compute_action_stats(np.concatenate([e.actions for e in episodes]))
    inputs = continuous_inputs(episodes, stats)
    assert inputs.features.shape == (45, 29, 7) and inputs.mask.sum(1).tolist() == [
        len(e.actions) for e in episodes
    ]
    res = run_probe(inputs, np.array(y), ["x", "y", "z"], FAST, mode="continuous")
    assert res.macro_f1 > 0.9


def test_token_inputs_flatten_every_chunk_in_time_order():
    tok = VQVAETokenizer(
        VQVAEConfig(num_quantizers=3, codebook_size=16, latent_dim=8, encoder_hidden=[8])
    ).eval()
    rng = np.random.default_rng(0)
    eps = [Episode(index=i, actions=rng.uniform(-1, 1, size=(n, 7)).astype(np.float32), task="t")
           for i, n in enumerate((16, 9))]  # fmt: skip
    inputs = token_inputs(tok, eps)
    assert inputs.mask.sum(1).tolist() == [6, 6]  # 2 chunks x 3 groups each (the 9-step one is edge-padded)
    assert inputs.slot[0].tolist() == [0, 1, 2, 0, 1, 2]
    chunks, _ = chunk_episode(eps[1].actions, 8)
    expected = tok.encode(tok.normalize(torch.from_numpy(chunks))).ids.flatten()
    assert inputs.ids[1].tolist() == expected.tolist()


def test_too_thin_classes_are_rejected_with_a_clear_error():
    inputs, y = token_sequences(n_per_class=3)
    with pytest.raises(ValueError, match="fewer than num_folds=5"):
        run_probe(inputs, y, ["a", "b", "c"], FAST)


@pytest.fixture(scope="module")
def labelled_dataset(tmp_path_factory):
    from lerobot_salt.data.synthetic import SyntheticConfig, make_dataset

    root = tmp_path_factory.mktemp("probe_data") / "dataset"
    cfg = SyntheticConfig(
        num_episodes=30, verbs=["push", "flip", "open"], min_episodes_per_verb=10, image_size=8, num_workers=0
    )
    return make_dataset(cfg, root, repo_id="local/probe_test")


def _check_probe_numbers(saved: dict, root) -> None:
    """The CLI's numbers against what its confusion matrix and the dataset's labels give independently.

    Every class count of the fixture is even, so the 2 stratified folds hold the same number of episodes of
    each class; then the mean over folds of accuracy / per-class accuracy / cross-entropy equals the pooled value.
    """
    from collections import Counter

    from lerobot_salt.data.verbs import VerbLabels

    counts = Counter(VerbLabels.load(root).episodes.values())
    conf = np.asarray(saved["confusion"])
    classes = saved["classes"]
    assert conf.sum(axis=1).tolist() == [counts[c] for c in classes]  # rows: true verbs of the labels file
    assert all(n % 2 == 0 for n in counts.values())
    p = np.array([counts[c] for c in classes]) / sum(counts.values())
    assert saved["label_entropy_bits"] == pytest.approx(float(-(p * np.log2(p)).sum()), rel=1e-12)
    assert saved["accuracy"] == pytest.approx(np.trace(conf) / conf.sum(), rel=1e-12)
    recall = np.diag(conf) / conf.sum(axis=1)
    assert saved["recall_per_class"] == pytest.approx(dict(zip(classes, recall.tolist(), strict=True)))
    assert saved["per_class_accuracy"] == pytest.approx(float(recall.mean()), rel=1e-12)
    mi = saved["label_entropy_bits"] - saved["cross_entropy_bits"]
    assert saved["mutual_information_bits"] == pytest.approx(mi, rel=1e-9, abs=1e-12)


@pytest.mark.slow
def test_probe_cli_writes_json_and_confusion_png(labelled_dataset, tmp_path, monkeypatch):
    from lerobot_salt.scripts.probe import probe

    tok = VQVAETokenizer(VQVAEConfig(num_quantizers=3, codebook_size=16, latent_dim=8, encoder_hidden=[8]))
    tok.save_pretrained(tmp_path / "tok")
    small = ["--probe.d_model=16", "--probe.num_heads=2", "--probe.num_layers=1", "--probe.max_epochs=4",
             "--probe.num_folds=2"]  # fmt: skip
    for mode, extra in (("tokens", [f"--tokenizer={tmp_path / 'tok'}"]), ("continuous", [])):
        out = tmp_path / mode
        monkeypatch.setattr(sys, "argv", [
            "lerobot-salt-probe", "--dataset.repo_id=local/probe_test", f"--dataset.root={labelled_dataset}",
            f"--mode={mode}", f"--output_dir={out}", *small, *extra,
        ])  # fmt: skip
        result = probe()
        saved = json.loads((out / "probe.json").read_text())
        assert saved["macro_f1"] == result["macro_f1"] and saved["mode"] == mode and saved["n_episodes"] == 30
        assert sorted(saved["classes"]) == ["flip", "open", "push"]
        assert (out / "confusion.png").stat().st_size > 1000
        _check_probe_numbers(saved, labelled_dataset)
    # Held-out split only: the episodes lerobot-salt-train-tokenizer --dataset.val_fraction=0.5 holds out.
    monkeypatch.setattr(sys, "argv", [
        "lerobot-salt-probe", "--dataset.repo_id=local/probe_test", f"--dataset.root={labelled_dataset}",
        "--mode=continuous", f"--output_dir={tmp_path / 'held'}", "--dataset.split=heldout",
        "--dataset.val_fraction=0.5", *small,
    ])  # fmt: skip
    assert probe()["n_episodes"] == 15
