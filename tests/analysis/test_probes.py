"""The verb probe: formulas, separable vs random labels, input layout, presets, length-aware batching, CLI."""

import json
import sys

import numpy as np
import pytest
import torch

from lerobot_salt.analysis.probes import (
    ProbeConfig,
    ProbeInputs,
    ProbeTransformer,
    _batch,
    _logits,
    accumulated_step,
    continuous_inputs,
    label_entropy_bits,
    make_optimizer,
    micro_batches,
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
    """ProbeConfig() keeps the earlier probe's settings, padded batching included (its figures reproduce)."""
    cfg = ProbeConfig()
    assert cfg.preset == "fast"
    assert (cfg.d_model, cfg.num_layers, cfg.num_heads, cfg.ff_mult, cfg.dropout) == (32, 2, 2, 2, 0.1)
    assert (cfg.activation, cfg.norm_first, cfg.pooling, cfg.head) == ("gelu", True, "mean", "norm_linear")
    assert (cfg.lr, cfg.weight_decay, cfg.batch_size, cfg.max_epochs, cfg.patience) == (3e-3, 0.01, 64, 40, 6)
    assert (cfg.schedule, cfg.grad_clip, cfg.length_bucketing) == ("constant", 0.0, False)
    assert cfg.attention_dropout == cfg.dropout == 0.1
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
    assert parse("--probe.preset=fast", "--probe.length_bucketing=true").length_bucketing is True
    short = parse("--probe.max_epochs=3")  # an override keeps the rest of the paper preset
    assert (short.preset, short.max_epochs, short.d_model, short.patience) == ("paper", 3, 128, 15)
    with pytest.raises(draccus.utils.ParsingError):
        parse("--probe.preset=huge")


# ------------------------------------------------------------------------------------------------ length-aware batching
def test_micro_batches_cover_every_row_once_and_cut_padding():
    rng = np.random.default_rng(0)
    for lengths in (
        torch.as_tensor(rng.integers(1, 200, size=64)),
        56 * torch.as_tensor(rng.integers(3, 9, 64)),
    ):
        groups = micro_batches(lengths)
        assert sorted(torch.cat(groups).tolist()) == list(range(64))
        # Contiguous runs of the length order: every row of a group is no longer than any row of the next.
        for g, h in zip(groups, groups[1:], strict=False):
            assert int(lengths[g].max()) <= int(lengths[h].min())
        padded = sum(len(g) * int(lengths[g].max()) ** 2 for g in groups)
        assert padded < 0.6 * 64 * int(lengths.max()) ** 2  # attention work far below padding to the longest
    # Bin-like lengths (whole chunks of 56 tokens, 6 distinct values): one group per length, no padding at all.
    assert all(len(set(lengths[g].tolist())) == 1 for g in groups) and len(groups) == len(
        set(lengths.tolist())
    )
    # Equal lengths: one group (splitting only adds overhead).
    assert [g.tolist() for g in micro_batches(torch.full((10,), 7))] == [list(range(10))]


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


def test_micro_batches_are_trimmed_to_their_own_longest_row():
    """Every micro-batch is padded only to its own longest row, never beyond, and loses no real position."""
    lengths = torch.as_tensor(np.random.default_rng(3).integers(1, 200, size=64))
    mask = torch.arange(200)[None] < lengths[:, None]  # real positions first, as _pad lays them out
    ids = torch.randint(1, 9, (64, 200)) * mask
    inputs = ProbeInputs(ids, None, torch.zeros_like(ids), mask)
    groups = micro_batches(lengths)
    assert len(groups) > 1
    for g in groups:
        x, slot, m = _batch(inputs, g, trim=True)
        assert x.shape == slot.shape == m.shape == (len(g), int(lengths[g].max()))
        assert m.sum(1).tolist() == lengths[g].tolist()
        torch.testing.assert_close(x, ids[g, : x.shape[1]])


@pytest.mark.parametrize("preset", ["fast", "paper"])
def test_micro_batched_step_equals_the_padded_step(preset):
    """Without dropout, a step on length-sorted trimmed micro-batches moves the weights as the padded batch does."""
    cfg = ProbeConfig(preset=preset, dropout=0.0, num_layers=2)
    # Short and long rows (the cost model splits them); the long ones of mixed lengths.
    lengths = torch.tensor([6, 3, 5, 6, 4, 6, 2, 6, 200, 180, 200, 190, 200, 200, 170, 200])
    mask = torch.arange(200)[None] < lengths[:, None]
    ids, slot = torch.randint(0, 20, (16, 200)) * mask, torch.arange(200).remainder(7).expand(16, 200) * mask
    inputs, y = ProbeInputs(ids, None, slot, mask), torch.randint(0, 3, (16,))
    states = []
    for micro in (False, True):
        torch.manual_seed(0)
        model = ProbeTransformer(3, cfg, vocab_size=20, max_len=200, num_slots=7).train()
        with torch.no_grad():
            model.head.weight.mul_(30.0)  # a large gradient: the clipping (paper preset) is active
        opt, sched = make_optimizer(model, cfg, steps_per_epoch=2)
        for _ in range(2):
            if micro:
                groups = micro_batches(lengths)
                assert len(groups) > 1
                parts = [(_batch(inputs, g, trim=True), y[g]) for g in groups]
                loss = accumulated_step(model, opt, sched, parts, cfg.grad_clip)
            else:
                loss = train_step(model, opt, sched, (ids, slot, mask), y, cfg.grad_clip)
        states.append((loss, model.state_dict()))
    assert states[0][0] == pytest.approx(states[1][0], rel=1e-5)
    d = cfg.d_model
    for k, v in states[0][1].items():
        if k.endswith("self_attn.in_proj_bias"):
            # The key bias: softmax ignores a shift shared by all keys, so its gradient is 0 up to rounding,
            # which AdamW normalises into steps of size lr either way; the query and value biases must match.
            torch.testing.assert_close(states[1][1][k][:d], v[:d], rtol=1e-4, atol=1e-6)
            torch.testing.assert_close(states[1][1][k][2 * d :], v[2 * d :], rtol=1e-4, atol=1e-6)
            continue
        torch.testing.assert_close(states[1][1][k], v, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("preset", ["fast", "paper"])
def test_padding_does_not_change_a_sequence_logits(preset):
    """A sequence alone (no padding) and the same sequence padded with arbitrary ids give the same logits."""
    cfg = ProbeConfig(preset=preset, num_layers=2)
    torch.manual_seed(0)
    model = ProbeTransformer(3, cfg, vocab_size=20, max_len=30, num_slots=7).eval()
    n = 9
    ids, slot = torch.randint(0, 20, (1, n)), torch.arange(n).remainder(7)[None]
    alone = model(ids, slot, torch.ones(1, n, dtype=torch.bool))
    padded_ids = torch.cat([ids, torch.randint(0, 20, (1, 21))], 1)
    padded_slot = torch.cat([slot, torch.randint(0, 7, (1, 21))], 1)
    mask = torch.arange(30)[None] < n
    torch.testing.assert_close(model(padded_ids, padded_slot, mask), alone, rtol=1e-5, atol=1e-5)
    # In a batch beside a longer row too (the batch max is set by the other row).
    two = model(
        torch.cat([padded_ids, torch.randint(0, 20, (1, 30))]), torch.cat([padded_slot, torch.zeros(1, 30, dtype=torch.long)]),
        torch.cat([mask, torch.ones(1, 30, dtype=torch.bool)]),
    )  # fmt: skip
    torch.testing.assert_close(two[:1], alone, rtol=1e-5, atol=1e-5)
    # The padding is not ignored by accident: changing a real id changes the logits.
    changed = ids.clone()
    changed[0, 0] = (changed[0, 0] + 1) % 20
    assert not torch.allclose(model(changed, slot, torch.ones(1, n, dtype=torch.bool)), alone, atol=1e-4)


def test_length_aware_probe_is_deterministic_and_without_dropout_the_padded_probe():
    """Seeded length-aware runs repeat exactly; with dropout 0 they give the padded batching's numbers."""
    inputs, y = token_sequences(n_per_class=12)
    lengths = torch.as_tensor(np.random.default_rng(4).integers(4, 15, size=len(y)))
    mask = torch.arange(14)[None] < lengths[:, None]
    var = ProbeInputs(inputs.ids * mask, None, inputs.slot * mask, mask)
    cfg = ProbeConfig(d_model=16, num_heads=2, num_layers=1, max_epochs=6, patience=6, num_folds=2)
    a = run_probe(var, y, ["a", "b", "c"], cfg, progress=False)
    b = run_probe(var, y, ["a", "b", "c"], cfg, progress=False)
    assert a.folds == b.folds and a.confusion == b.confusion
    # Dropout draws differ between the batchings; without dropout only float rounding does.
    still = {**cfg.__dict__, "dropout": 0.0, "attention_dropout": 0.0}
    aware = run_probe(var, y, ["a", "b", "c"], ProbeConfig(**still), progress=False)
    padded = run_probe(
        var, y, ["a", "b", "c"], ProbeConfig(**{**still, "length_bucketing": False}), progress=False
    )
    assert aware.confusion == padded.confusion
    for fa, fp in zip(aware.folds, padded.folds, strict=True):
        assert fa["cross_entropy_bits"] == pytest.approx(fp["cross_entropy_bits"], abs=1e-4)
    assert aware.cross_entropy_bits > 0.1  # a real run (not a trivially saturated probe)


def test_attention_dropout_defaults_to_dropout_and_reaches_every_layer():
    model = ProbeTransformer(3, ProbeConfig(preset="paper"), vocab_size=20, max_len=8)
    assert [layer.self_attn.dropout for layer in model.encoder.layers] == [0.1] * 4
    cfg = ProbeConfig(attention_dropout=0.0)
    model = ProbeTransformer(3, cfg, vocab_size=20, max_len=8)
    assert [layer.self_attn.dropout for layer in model.encoder.layers] == [0.0, 0.0]
    assert all(layer.dropout1.p == layer.dropout.p == 0.1 for layer in model.encoder.layers)
    with pytest.raises(ValueError, match="attention_dropout must be in"):
        ProbeConfig(attention_dropout=1.0)
