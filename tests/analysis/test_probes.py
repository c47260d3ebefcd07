"""The verb probe: formulas, separable vs random labels, input layout, presets, length-aware batching, CLI."""

import json
import sys

import numpy as np
import pytest
import torch

from lerobot_salt.analysis.probes import (
    BUCKET_POOL_BATCHES,
    ProbeConfig,
    ProbeInputs,
    ProbeTransformer,
    _logits,
    continuous_inputs,
    label_entropy_bits,
    length_bucketed_batches,
    make_optimizer,
    mutual_information_bits,
    run_probe,
    token_inputs,
    train_step,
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
    small = ["--probe.preset=fast", "--probe.d_model=16", "--probe.num_heads=2", "--probe.num_layers=1",
             "--probe.max_epochs=4", "--probe.num_folds=2"]  # fmt: skip
    for mode, extra in (("tokens", [f"--tokenizer={tmp_path / 'tok'}"]), ("continuous", [])):
        out = tmp_path / mode
        monkeypatch.setattr(sys, "argv", [
            "lerobot-salt-probe", "--dataset.repo_id=local/probe_test", f"--dataset.root={labelled_dataset}",
            f"--mode={mode}", f"--output_dir={out}", *small, *extra,
        ])  # fmt: skip
        result = probe()
        saved = json.loads((out / "probe.json").read_text())
        assert saved["macro_f1"] == result["macro_f1"] and saved["mode"] == mode and saved["n_episodes"] == 30
        assert saved["preset"] == "fast" and saved["probe_config"]["d_model"] == 16
        assert saved["probe_config"]["pooling"] == "mean" and saved["probe_config"]["lr"] == 3e-3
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


# ------------------------------------------------------------------------------------------------ presets
PAPER = ProbeConfig(preset="paper")


def test_fast_preset_is_the_probe_before_presets():
    """ProbeConfig() keeps the earlier probe's settings (its results are bit-identical to the code before)."""
    cfg = ProbeConfig()
    assert cfg.preset == "fast"
    assert (cfg.d_model, cfg.num_layers, cfg.num_heads, cfg.ff_mult, cfg.dropout) == (32, 2, 2, 2, 0.1)
    assert (cfg.activation, cfg.norm_first, cfg.pooling, cfg.head) == ("gelu", True, "mean", "norm_linear")
    assert (cfg.lr, cfg.weight_decay, cfg.batch_size, cfg.max_epochs, cfg.patience) == (3e-3, 0.01, 64, 40, 6)
    assert (cfg.schedule, cfg.grad_clip, cfg.length_bucketing) == ("constant", 0.0, False)
    model = ProbeTransformer(3, cfg, vocab_size=10, max_len=8)
    assert not hasattr(model, "cls") and not hasattr(model, "head_dropout")
    assert make_optimizer(model, cfg, steps_per_epoch=4)[1] is None


def test_paper_preset_architecture():
    """4 post-norm ReLU layers of d_model 128, 8 heads, FF 512, dropout 0.1; a CLS token; LN -> ReLU -> Dropout -> Linear."""
    model = ProbeTransformer(5, PAPER, vocab_size=20, max_len=16, num_slots=7)
    layers = model.encoder.layers
    assert len(layers) == 4
    for layer in layers:
        assert layer.self_attn.embed_dim == 128 and layer.self_attn.num_heads == 8
        assert (layer.linear1.in_features, layer.linear1.out_features) == (128, 512)
        assert layer.linear2.out_features == 128
        assert layer.dropout.p == layer.dropout1.p == layer.dropout2.p == layer.self_attn.dropout == 0.1
        assert layer.activation is torch.nn.functional.relu and layer.norm_first is False
    assert model.cls.shape == (1, 1, 128)
    assert model.head_dropout.p == 0.1 and model.head.out_features == 5

    # The logits are Linear(Dropout(ReLU(LayerNorm(h_cls)))) of the encoder output at the prepended CLS slot.
    torch.manual_seed(0)
    ids = torch.randint(0, 20, (3, 6))
    mask = torch.tensor([[True] * 6, [True] * 4 + [False] * 2, [True] * 2 + [False] * 4])
    slot = torch.arange(6).remainder(7).expand(3, 6)
    seen = {}
    model.encoder.register_forward_hook(lambda mod, inp, out: seen.update(out=out))
    model.eval()
    logits = model(ids, slot, mask)
    assert seen["out"].shape == (3, 7, 128)  # 1 CLS + 6 positions
    h = seen["out"][:, 0]
    expect = model.head(
        torch.relu(torch.nn.functional.layer_norm(h, (128,), model.norm.weight, model.norm.bias))
    )
    torch.testing.assert_close(logits, expect)
    # Not LayerNorm -> Linear (the fast head) nor ReLU before the LayerNorm: the order is observable.
    assert not torch.allclose(logits, model.head(model.norm(h)), atol=1e-4)
    assert not torch.allclose(logits, model.head(model.norm(torch.relu(h))), atol=1e-4)
    # Padding is masked: changing ids behind the mask leaves the CLS read-out unchanged.
    ids2 = ids.clone()
    ids2[2, 2:] = (ids2[2, 2:] + 1) % 20
    torch.testing.assert_close(model(ids2, slot, mask), logits)
    # In training mode the head's dropout is live: two passes differ.
    model.train()
    torch.manual_seed(1)
    a = model(ids, slot, mask)
    assert not torch.allclose(a, model(ids, slot, mask))


def test_paper_preset_schedule_and_clipping():
    """AdamW + per-batch OneCycleLR peaking at 1e-4 over max_epochs x batches; gradient norm clipped to 1."""
    cfg = PAPER
    assert (cfg.lr, cfg.batch_size, cfg.max_epochs, cfg.patience, cfg.grad_clip) == (1e-4, 32, 100, 15, 1.0)
    assert cfg.schedule == "onecycle" and cfg.length_bucketing is True
    torch.manual_seed(0)
    model = ProbeTransformer(3, cfg, vocab_size=20, max_len=8)
    opt, sched = make_optimizer(model, cfg, steps_per_epoch=3)
    assert isinstance(opt, torch.optim.AdamW)
    assert isinstance(sched, torch.optim.lr_scheduler.OneCycleLR) and sched.total_steps == 300
    lrs = [opt.param_groups[0]["lr"]]
    ids, slot, mask = (
        torch.randint(0, 20, (4, 8)),
        torch.zeros(4, 8, dtype=torch.long),
        torch.ones(4, 8, dtype=bool),
    )
    y = torch.tensor([0, 1, 2, 0])
    # A loss far from its minimum: scale the head so the raw gradient norm is well above 1.
    with torch.no_grad():
        model.head.weight.mul_(50.0)
    for _ in range(90):
        train_step(model, opt, sched, (ids, slot, mask), y, cfg.grad_clip)
        lrs.append(opt.param_groups[0]["lr"])
    assert lrs[0] == pytest.approx(1e-4 / 25)  # OneCycle's initial lr = max_lr / div_factor
    # Peak after 30% of the 300 steps (PyTorch puts it at step 0.3 * 300 - 1), strictly warming up before it.
    assert max(lrs) == pytest.approx(1e-4) and int(np.argmax(lrs)) == 89
    assert all(b > a for a, b in zip(lrs[:89], lrs[1:90], strict=True))
    assert lrs[90] < lrs[89]  # annealing has begun

    def step_grad_norm(clip: float) -> float:
        torch.manual_seed(0)
        m = ProbeTransformer(3, cfg, vocab_size=20, max_len=8)
        with torch.no_grad():
            m.head.weight.mul_(50.0)
        o, s = make_optimizer(m, cfg, steps_per_epoch=3)
        train_step(m, o, s, (ids, slot, mask), y, clip)
        return float(torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in m.parameters()])))

    assert step_grad_norm(0.0) > 2.0  # unclipped
    assert step_grad_norm(cfg.grad_clip) == pytest.approx(1.0, rel=1e-4)


def test_paper_preset_learns_a_separable_task():
    """The paper's architecture and schedule on the marker task (2 folds, 30 epochs: a short run of the protocol)."""
    inputs, y = token_sequences(n_per_class=32)
    res = run_probe(inputs, y, ["a", "b", "c"], ProbeConfig(preset="paper", num_folds=2, max_epochs=30))
    assert (
        res.preset == "paper" and res.probe_config["d_model"] == 128 and res.probe_config["max_epochs"] == 30
    )
    assert res.accuracy > 0.9 and res.macro_f1 > 0.9
    assert res.mutual_information_bits > 1.0  # of log2(3) = 1.585 bits


def test_preset_fields_are_overridable_and_checked():
    cfg = ProbeConfig(preset="paper", d_model=64, max_epochs=3)
    assert (cfg.d_model, cfg.max_epochs, cfg.num_heads, cfg.pooling) == (64, 3, 8, "cls")
    with pytest.raises(ValueError, match="preset must be one of"):
        ProbeConfig(preset="big")
    with pytest.raises(ValueError, match="pooling must be one of"):
        ProbeConfig(pooling="max")
    with pytest.raises(ValueError, match="grad_clip must be >= 0"):
        ProbeConfig(grad_clip=-1.0)


def test_presets_are_selectable_from_the_cli():
    """lerobot-salt-probe defaults to the paper preset; --probe.preset=fast and per-field overrides apply."""
    import draccus

    from lerobot_salt.scripts.probe import ProbeCLIConfig

    def parse(*args):
        base = ["--dataset.root=d", "--output_dir=o", "--mode=continuous"]
        return draccus.parse(ProbeCLIConfig, args=[*base, *args]).probe

    paper = parse()
    assert (paper.preset, paper.d_model, paper.num_layers, paper.pooling, paper.schedule) == (
        "paper", 128, 4, "cls", "onecycle"
    )  # fmt: skip
    fast = parse("--probe.preset=fast")
    assert (fast.preset, fast.d_model, fast.pooling, fast.lr, fast.length_bucketing) == (
        "fast",
        32,
        "mean",
        3e-3,
        False,
    )
    short = parse("--probe.max_epochs=3")  # an override keeps the rest of the paper preset
    assert (short.preset, short.max_epochs, short.d_model, short.patience) == ("paper", 3, 128, 15)
    with pytest.raises(draccus.utils.ParsingError):
        parse("--probe.preset=huge")


# ------------------------------------------------------------------------------------------------ length-aware batching
def test_length_bucketed_batches_cover_every_row_once_with_similar_lengths():
    lengths = torch.as_tensor(np.random.default_rng(0).integers(1, 200, size=1000))
    gen = torch.Generator().manual_seed(0)
    batches = length_bucketed_batches(lengths, 32, gen)
    assert len(batches) == int(np.ceil(1000 / 32))
    assert sorted(torch.cat(batches).tolist()) == list(range(1000))
    # Inside a pool the rows are length-sorted: the padding paid is far below padding to the longest (199).
    padded = sum(len(b) * int(lengths[b].max()) for b in batches)
    assert padded < 0.6 * 1000 * int(lengths.max())
    # A batch holds rows of one pool only (the pools of the same permutation), and inside a pool the batches
    # do not interleave: ordered by their shortest row, their lengths run non-decreasing.
    pool = 32 * BUCKET_POOL_BATCHES
    pool_of = torch.empty(1000, dtype=torch.long)
    pool_of[torch.randperm(1000, generator=torch.Generator().manual_seed(0))] = torch.arange(1000) // pool
    by_pool: dict[int, list] = {}
    for b in batches:
        assert len(set(pool_of[b].tolist())) == 1
        by_pool.setdefault(int(pool_of[b[0]]), []).append(sorted(lengths[b].tolist()))
    assert len(by_pool) == 2  # 1000 rows, pools of 512
    for runs in by_pool.values():
        flat = [n for run in sorted(runs) for n in run]
        assert flat == sorted(flat)
    # Another epoch (the generator advanced) gives another batching.
    assert [b.tolist() for b in length_bucketed_batches(lengths, 32, gen)] != [b.tolist() for b in batches]


def test_length_aware_evaluation_equals_padded_evaluation():
    """Sorted, trimmed evaluation batches give the same logits as padding every row to the longest."""
    inputs, y = token_sequences(n_per_class=10)
    mask = inputs.mask.clone()
    for i, n in enumerate(np.random.default_rng(2).integers(2, 15, size=len(y))):
        mask[i, n:] = False
    var = ProbeInputs(inputs.ids * mask, None, inputs.slot * mask, mask)
    for cfg in (ProbeConfig(d_model=16, num_heads=2), ProbeConfig(preset="paper", num_layers=2)):
        torch.manual_seed(0)
        model = ProbeTransformer(3, cfg, vocab_size=20, max_len=14, num_slots=7)
        full = _logits(model, var, batch_size=7)
        aware = _logits(model, var, batch_size=7, length_aware=True)
        torch.testing.assert_close(aware, full, rtol=1e-5, atol=1e-5)
