"""lerobot-salt-report: co-occurrence / lookup / McNemar on hand-built cases, the CLI's layout, resume, bad input."""

import json
import os
import shutil
import sys

import numpy as np
import pytest
from scipy.stats import binomtest

from lerobot_salt.analysis.report import drop_thin_classes, tokenizer_name
from lerobot_salt.analysis.report_cooccurrence import (
    code_entropy_bits,
    cooccurrence,
    fit_lookup,
    lookup_cv,
    mcnemar_exact,
    order_by_dominant_verb,
    predict_lookup,
    prefix_keys,
    selectivity,
)


# ================================================================================================ co-occurrence
def test_cooccurrence_counts_and_code_order_on_a_hand_built_case():
    # rows: (code, verb); code 3 is never used
    codes = np.array([0, 0, 0, 0, 1, 1, 1, 2, 2])
    verbs = np.array([1, 1, 1, 1, 0, 0, 0, 0, 1])
    counts = cooccurrence(codes, verbs, num_classes=2, vocab_size=4)
    assert counts.tolist() == [[0, 3, 1, 0], [4, 0, 1, 0]]
    # verb 0's codes first (code 1: share 1.0, then code 2: tied 0.5, argmax -> verb 0), then verb 1's (code 0)
    assert order_by_dominant_verb(counts).tolist() == [1, 2, 0]
    assert code_entropy_bits(counts) == pytest.approx([0.0, 0.0, 1.0])
    sel = selectivity(counts)
    assert sel["mean_code_entropy_bits"] == pytest.approx(2 / 9)  # (4*0 + 3*0 + 2*1) / 9 rows
    p = np.array([4, 5]) / 9
    assert sel["verb_entropy_bits"] == pytest.approx(float(-(p * np.log2(p)).sum()))
    assert sel["used_codes"] == 3


def test_prefix_keys_number_the_tuples_of_the_first_k_groups():
    codes = np.array([[0, 1], [0, 2], [0, 1], [1, 1]])
    keys = prefix_keys(codes)
    assert keys[:, 0].tolist() == [0, 0, 0, 1]
    assert keys[:, 1].tolist() == [0, 1, 0, 2]  # (0,1) (0,2) (0,1) (1,1)


def test_lookup_table_and_votes_break_ties_by_the_training_prior():
    prior = np.array([1, 3])
    table = fit_lookup(np.array([7, 7, 9, 9, 9]), np.array([0, 1, 0, 0, 1]), 2, prior)
    assert table[0].tolist() == [7, 9] and table[1].tolist() == [
        1,
        0,
    ]  # key 7: tie 1-1 -> verb 1 (prior 3 > 1)
    # episode 10: keys 9, 9, 7 -> votes verb 0 twice, verb 1 once -> 0; episode 11: 7, 9 -> tie -> prior -> 1;
    # episode 12: only an unseen key -> no vote -> the prior's verb 1.
    keys, owner = np.array([9, 9, 7, 7, 9, 42]), np.array([10, 10, 10, 11, 11, 12])
    pred, found = predict_lookup(table, keys, owner, np.array([10, 11, 12]), 2, prior)
    assert pred.tolist() == [0, 1, 1] and found == 5


def test_lookup_cv_on_constructed_cases():
    # 10 episodes per class, 3 chunks each: class c's chunks have codes (c, c, 5); code 5 ties and votes one way.
    labels = np.repeat([0, 1], 10)
    owner = np.repeat(np.arange(20), 3)
    keys = np.array([[c, c, 5] for c in labels]).reshape(-1)
    res = lookup_cv(keys, owner, labels, 2)
    assert res["accuracy"] == 1.0 and res["correct"].all() and res["coverage"] == 1.0
    # Every chunk's code unique to its episode: nothing held out is ever seen; every prediction is the training
    # majority (class 0: 15 of 25), so each stratified fold (3 + 2 held out) scores 3/5.
    labels = np.array([0] * 15 + [1] * 10)
    res = lookup_cv(np.arange(25), np.arange(25), labels, 2)
    assert res["folds"] == pytest.approx([0.6] * 5) and res["coverage"] == 0.0
    assert res["correct"].tolist() == [True] * 15 + [False] * 10


def test_mcnemar_exact_p_value_on_a_known_table():
    # 10 both right, 5 only A right, 1 only B right, 4 both wrong: exact p = 2 * P(Bin(6, .5) <= 1) = 14/64.
    a = np.array([1] * 10 + [1] * 5 + [0] * 1 + [0] * 4, dtype=bool)
    b = np.array([1] * 10 + [0] * 5 + [1] * 1 + [0] * 4, dtype=bool)
    res = mcnemar_exact(a, b)
    assert (res["a_only"], res["b_only"]) == (5, 1)
    assert res["table"] == [[10, 5], [1, 4]]
    assert res["p_value"] == pytest.approx(14 / 64) == pytest.approx(binomtest(1, 6, 0.5).pvalue)
    assert mcnemar_exact(a, a)["p_value"] == 1.0
    with pytest.raises(ValueError, match="same episodes"):
        mcnemar_exact(a, b[:-1])


def test_drop_thin_classes_reindexes_and_lists_them():
    labels = np.array([0, 0, 0, 1, 2, 2, 2, 1, 0])
    keep, y, classes, dropped = drop_thin_classes(labels, ["a", "b", "c"], 3)
    assert classes == ["a", "c"] and dropped == {"b": 2}
    assert keep.tolist() == [True, True, True, False, True, True, True, False, True]
    assert y.tolist() == [0, 0, 0, 1, 1, 1, 0]


def test_tokenizer_names_are_short_and_unique():
    taken: set[str] = set()
    names = []
    for src in ["out/salt/tokenizer", "out/vq/", "other/salt/tokenizer"]:
        names.append(tokenizer_name(src, taken))
        taken.add(names[-1])
    assert names == ["salt", "vq", "salt-2"]


# ================================================================================================ the CLI
@pytest.fixture(scope="module")
def report_inputs(tmp_path_factory):
    """A 30-episode synthetic dataset (3 verbs x 10) and two saved tokenizers: a 3-group VQ-VAE and an 8-bin Bin."""
    from lerobot_salt.data.reading import load_episodes
    from lerobot_salt.data.synthetic import SyntheticConfig, make_dataset
    from lerobot_salt.tokenizers import (
        BinConfig,
        BinTokenizer,
        VQVAEConfig,
        VQVAETokenizer,
        compute_action_stats,
    )

    base = tmp_path_factory.mktemp("report")
    cfg = SyntheticConfig(
        num_episodes=30,
        verbs=["push", "flip", "open"],
        min_episodes_per_verb=10,
        image_size=32,
        num_workers=0,
    )
    root = make_dataset(cfg, base / "dataset", repo_id="local/report_test")
    episodes = load_episodes("local/report_test", root)
    stats = compute_action_stats(np.concatenate([ep.actions for ep in episodes]))
    vq = VQVAETokenizer(
        VQVAEConfig(num_quantizers=3, codebook_size=16, latent_dim=8, encoder_hidden=[8]), stats
    )
    vq.save_pretrained(base / "vq" / "tokenizer")
    BinTokenizer(BinConfig(n_bins=8), stats).save_pretrained(base / "bin")
    return root, [str(base / "vq" / "tokenizer"), str(base / "bin")], base


# A tiny probe (the fast preset, cut down) keeps the summary section to seconds.
SMALL_PROBE = ["--probe.d_model=16", "--probe.num_heads=2", "--probe.num_layers=1", "--probe.max_epochs=3"]
# A one-point rate sweep without its probes.
SHORT_SWEEP = ["--bin_bins=[4]", "--fast_scales=[]", "--sweep_probe=false"]


def _run(monkeypatch, root, tokenizers, out, *extra):
    from lerobot_salt.scripts.report import report

    monkeypatch.setattr(sys, "argv", [
        "lerobot-salt-report", "--dataset.repo_id=local/report_test", f"--dataset.root={root}",
        f"--tokenizers=[{','.join(tokenizers)}]", f"--output_dir={out}", *SMALL_PROBE, *extra,
    ])  # fmt: skip
    return report()


def test_report_cli_layout_numbers_and_resume(report_inputs, tmp_path, monkeypatch):
    from lerobot_salt.analysis.report_cooccurrence import episode_codes
    from lerobot_salt.data.verbs import VerbLabels
    from lerobot_salt.tokenizers import ActionTokenizer

    root, toks, _ = report_inputs
    out = tmp_path / "report"
    payload = _run(monkeypatch, root, toks, out, *SHORT_SWEEP)
    assert (out / "report.md").is_file() and json.loads((out / "report.json").read_text()) == payload
    figures = ["confusion_bin.png", "confusion_continuous.png", "confusion_vq.png", "cooccurrence_bin.png",
               "cooccurrence_vq.png", "rate_distortion.png", "signatures.png"]  # fmt: skip
    assert sorted(p.name for p in (out / "figures").iterdir()) == sorted(figures)
    assert all(p.stat().st_size > 5000 for p in (out / "figures").iterdir())
    co = payload["sections"]["cooccurrence"]
    assert co["status"] == "done"
    # Counts against an independent recount: every VQ chunk once per group, every Bin token once.
    labels = VerbLabels.load(root)
    classes = payload["dataset"]["classes"]
    eps = sorted(labels.episodes)
    vq = ActionTokenizer.from_pretrained(toks[0])
    from lerobot_salt.data.reading import load_episodes

    episodes = load_episodes("local/report_test", root, episodes=eps)
    ids, mask, ep_of = episode_codes(vq, episodes)
    y = np.array([classes.index(labels.episodes[ep.index]) for ep in episodes])
    for g, group in enumerate(co["tokenizers"]["vq"]["groups"]):
        expect = np.zeros((3, 16), dtype=int)
        for code, e in zip(ids[:, g], ep_of, strict=True):
            expect[y[e], code] += 1
        assert np.array_equal(group["counts"], expect)
    bin_counts = np.asarray(co["tokenizers"]["bin"]["groups"][0]["counts"])
    assert bin_counts.sum(1).tolist() == [56 * int((y[ep_of] == c).sum()) for c in range(3)]
    # McNemar p from the saved per-episode correctness, recomputed with scipy's exact binomial test.
    t = co["mcnemar"][0]
    a = np.array(co["tokenizers"]["vq"]["prefixes"][t["a_prefix"] - 1]["lookup"]["correct"], dtype=bool)
    b = np.array(co["tokenizers"]["bin"]["prefixes"][t["b_prefix"] - 1]["lookup"]["correct"], dtype=bool)
    n01, n10 = int((a & ~b).sum()), int((~a & b).sum())
    assert (t["a_only"], t["b_only"]) == (n01, n10)
    expect_p = 1.0 if n01 + n10 == 0 else binomtest(min(n01, n10), n01 + n10, 0.5).pvalue
    assert t["p_value"] == pytest.approx(expect_p)
    md = (out / "report.md").read_text()
    assert "## Code-verb co-occurrence" in md and "figures/cooccurrence_vq.png" in md and "| g3 |" in md
    # Resume: the finished section file is reused as is (not rewritten); another tokenizer set recomputes it.
    assert md.index("## Summary") < md.index("## Code-verb co-occurrence") < md.index("## Motion signatures")
    sig = payload["sections"]["signatures"]
    assert sorted(sig["top3"]) == sorted(classes) and all(len(v) == 3 for v in sig["top3"].values())
    assert list(sig["reconstructions"]) == ["vq", "bin"]
    sections = sorted((out / "sections").iterdir())
    assert [p.name for p in sections] == [
        "cooccurrence.json", "parts", "probes", "rate_distortion.json", "signatures.json", "summary.json"
    ]  # fmt: skip
    assert len(list((out / "sections" / "probes").iterdir())) == 3  # the summary's: vq, bin, continuous
    sections = [p for p in sections if p.is_file()]
    before = [(p.stat().st_mtime_ns, p.read_text()) for p in sections]
    assert _run(monkeypatch, root, toks, out, *SHORT_SWEEP) == payload
    assert [(p.stat().st_mtime_ns, p.read_text()) for p in sections] == before
    again = _run(monkeypatch, root, toks[:1], out, *SHORT_SWEEP)
    assert list(again["sections"]["cooccurrence"]["tokenizers"]) == ["vq"]
    assert again["sections"]["cooccurrence"]["mcnemar"] == []


def test_report_bad_inputs(report_inputs, tmp_path, monkeypatch):
    from lerobot_salt.tokenizers import BinConfig, BinTokenizer

    root, toks, base = report_inputs
    # No verb labels: the error says how to make them.
    bare = tmp_path / "bare"
    shutil.copytree(root, bare)
    (bare / "meta" / "verb_labels.json").unlink()
    with pytest.raises(FileNotFoundError, match="lerobot-salt-label-verbs"):
        _run(monkeypatch, bare, toks, tmp_path / "o1")
    # A tokenizer of another action dim / chunk size is named.
    BinTokenizer(BinConfig(n_bins=8, action_dim=6, gripper_dims=[5])).save_pretrained(tmp_path / "d6")
    with pytest.raises(ValueError, match=r"tokenizer d6 .*action_dim=6 .*dimension 7"):
        _run(monkeypatch, root, [toks[0], str(tmp_path / "d6")], tmp_path / "o2")
    BinTokenizer(BinConfig(n_bins=8, chunk_size=4)).save_pretrained(tmp_path / "c4")
    with pytest.raises(ValueError, match=r"tokenizer c4 .*chunk_size=4 but vq has 8"):
        _run(monkeypatch, root, [toks[0], str(tmp_path / "c4")], tmp_path / "o3")
    # A non-empty directory that is no earlier report is refused.
    (tmp_path / "o4").mkdir()
    (tmp_path / "o4" / "mine.txt").write_text("x")
    with pytest.raises(FileExistsError, match="holds no earlier report"):
        _run(monkeypatch, root, toks, tmp_path / "o4")
    # Classes with < 5 episodes are dropped and listed; a section without its inputs is skipped with a reason.
    thin = tmp_path / "thin"
    shutil.copytree(root, thin)
    path = thin / "meta" / "verb_labels.json"
    raw = json.loads(path.read_text())
    for k in list(raw["episodes"])[:3]:
        raw["episodes"][k] = "wipe"
    raw["classes"].append("wipe")
    path.write_text(json.dumps(raw))
    payload = _run(monkeypatch, thin, [], tmp_path / "o5", *SHORT_SWEEP)
    assert payload["dataset"]["dropped_classes"] == {"wipe": 3} and payload["dataset"]["episodes"] == 27
    md = (tmp_path / "o5" / "report.md").read_text()
    assert "wipe (3)" in md and "Skipped: no tokenizer given" in md
    assert payload["sections"]["cooccurrence"]["status"] == "skipped"


def test_summary_section_numbers(report_inputs, tmp_path, monkeypatch):
    """Recon L1 recomputed by hand for Bin on the held-out split; the probe numbers equal a direct probe call."""
    import torch

    from lerobot_salt.analysis.probes import ProbeConfig, probe_tokenizer
    from lerobot_salt.data.reading import episode_instructions, load_episodes, split_episodes
    from lerobot_salt.data.verbs import VerbLabels
    from lerobot_salt.tokenizers import ActionTokenizer
    from lerobot_salt.tokenizers.chunking import chunk_episode

    root, toks, _ = report_inputs
    payload = _run(
        monkeypatch, root, toks[1:], tmp_path / "r", "--sections=[summary]", "--dataset.val_fraction=0.2"
    )
    assert list(payload["sections"]) == ["summary"]
    rows = payload["sections"]["summary"]["rows"]
    assert list(rows) == ["bin", "continuous"]
    # Bin's reconstruction: bin centers -1 + (2b + 1) / K of the normalized actions, real steps of the 6 held-out
    # episodes (20% of 30) only; the gripper dim snaps back exactly.
    tok = ActionTokenizer.from_pretrained(toks[1])
    _, held = split_episodes(sorted(episode_instructions(root)), 0.2, 42)
    assert len(held) == 6
    err, n = 0.0, 0
    for ep in load_episodes("local/report_test", root, episodes=held):
        chunks, step = chunk_episode(ep.actions, 8)
        x = tok.normalize(torch.from_numpy(chunks)).clamp(-1, 1).numpy()[step]  # (steps, 7)
        b = np.clip(np.floor((x + 1) * 8 / 2), 0, 7)
        rec = -1 + (2 * b + 1) / 8
        rec[:, 6] = np.sign(x[:, 6])
        err += float(np.abs(rec - x).sum())
        n += x.size
    assert rows["bin"]["recon_l1"] == pytest.approx(err / n, rel=1e-5)
    assert rows["bin"]["bits_per_timestep"] == pytest.approx(56 * 3 / 8)  # 56 tokens x log2(8) bits / 8 steps
    # The token-id probe: the same episodes, labels and folds as a direct call of the probe.
    labels = VerbLabels.load(root)
    classes = payload["dataset"]["classes"]
    episodes = load_episodes("local/report_test", root, episodes=sorted(labels.episodes))
    y = np.array([classes.index(labels.episodes[ep.index]) for ep in episodes])
    cfg = ProbeConfig(d_model=16, num_heads=2, num_layers=1, max_epochs=3)
    direct = probe_tokenizer(tok, episodes, y, classes, cfg)
    assert rows["bin"]["probe"]["macro_f1"] == direct.macro_f1
    assert rows["bin"]["probe"]["confusion"] == direct.confusion
    md = (tmp_path / "r" / "report.md").read_text()
    assert "| continuous (raw actions) | - | - |" in md and "`fast` preset" in md


def _bin_l1_by_hand(root, episode_indices, n_bins, stats) -> float:
    """Mean |bin center - x| over the real steps of the episodes, x normalized with ``stats`` (gripper exact)."""
    import torch

    from lerobot_salt.data.reading import load_episodes
    from lerobot_salt.tokenizers.chunking import chunk_episode
    from lerobot_salt.tokenizers.normalization import normalize_actions

    err, n = 0.0, 0
    for ep in load_episodes("local/report_test", root, episodes=episode_indices):
        chunks, step = chunk_episode(ep.actions, 8)
        x = normalize_actions(torch.from_numpy(chunks), stats).clamp(-1, 1).numpy()[step]  # (steps, 7)
        rec = -1 + (2 * np.clip(np.floor((x + 1) * n_bins / 2), 0, n_bins - 1) + 1) / n_bins
        rec[:, 6] = np.sign(x[:, 6])
        err += float(np.abs(rec - x).sum())
        n += x.size
    return err / n


def test_rate_distortion_refits_on_the_train_split_and_resumes_by_point(report_inputs, tmp_path, monkeypatch):
    from lerobot_salt.data.reading import episode_instructions, load_episodes, split_episodes
    from lerobot_salt.tokenizers import FastConfig, compute_action_stats
    from lerobot_salt.tokenizers.training import fit_tokenizer

    root, toks, _ = report_inputs
    out = tmp_path / "r"
    args = ["--sections=[rate_distortion]", "--bin_bins=[2,8]", "--fast_scales=[4]", "--sweep_probe=false",
            "--dataset.val_fraction=0.2"]  # fmt: skip
    payload = _run(monkeypatch, root, toks, out, *args)
    sec = payload["sections"]["rate_distortion"]
    assert list(sec["series"]) == ["bin (refit)", "fast (refit)", "vq", "bin"]
    train, held = split_episodes(sorted(episode_instructions(root)), 0.2, 42)
    train_eps = load_episodes("local/report_test", root, episodes=train)
    stats = compute_action_stats(np.concatenate([ep.actions for ep in train_eps]))
    bins = sec["series"]["bin (refit)"]
    assert [p["setting"] for p in bins] == ["bins=2", "bins=8"]
    assert [p["bits_per_timestep"] for p in bins] == pytest.approx([56 * 1 / 8, 56 * 3 / 8])
    for p, k in zip(bins, (2, 8), strict=True):
        assert p["l1"] == pytest.approx(_bin_l1_by_hand(root, held, k, stats), rel=1e-5)
    assert bins[0]["l1"] > bins[1]["l1"] and "mi_bits" not in bins[0]
    # FAST at scale 4 fitted on the train split's chunks: the same rate as fitting it here.
    fast = FastConfig(scale=4.0).build(stats)
    fit_tokenizer(fast, train_eps)
    assert sec["series"]["fast (refit)"][0]["tokens_per_chunk"] == pytest.approx(fast.tokens_per_chunk)
    assert (out / "figures" / "rate_distortion.png").stat().st_size > 10000
    # Interrupted after its points: a rerun reuses every finished point (sections/parts/), same numbers.
    parts = sorted((out / "sections" / "parts" / "rate_distortion").iterdir())
    assert [p.name for p in parts] == ["bin_bins2.json", "bin_bins8.json", "fast_scale4.json", "given_bin.json",
                                       "given_vq.json", "prefix_vq_g1.json", "prefix_vq_g2.json"]  # fmt: skip
    stamps = [p.stat().st_mtime_ns for p in parts]
    (out / "sections" / "rate_distortion.json").unlink()
    assert _run(monkeypatch, root, toks, out, *args) == payload
    assert [p.stat().st_mtime_ns for p in parts] == stamps


def test_rate_distortion_sweeps_the_residual_group_prefixes_of_a_vq_tokenizer(
    report_inputs, tmp_path, monkeypatch
):
    import torch

    from lerobot_salt.analysis.probes import token_inputs
    from lerobot_salt.analysis.report_sections import prefix_inputs, prefix_l1
    from lerobot_salt.data.reading import episode_instructions, load_episodes, split_episodes
    from lerobot_salt.tokenizers import ActionTokenizer, VQVAEConfig, VQVAETokenizer
    from lerobot_salt.tokenizers.chunking import chunk_episode, collate_episodes

    root, toks, _ = report_inputs
    vq_dir = tmp_path / "vq256" / "tokenizer"  # K = 256 (8 bits a token), G = 3, chunk 8
    stats = ActionTokenizer.from_pretrained(toks[0]).stats
    torch.manual_seed(0)
    VQVAETokenizer(VQVAEConfig(num_quantizers=3, codebook_size=256, latent_dim=8, encoder_hidden=[8]),
                   stats).save_pretrained(vq_dir)  # fmt: skip
    args = ["--sections=[rate_distortion]", "--bin_bins=[]", "--fast_scales=[]", "--vq_prefix_probe=[1]",
            "--dataset.val_fraction=0.2"]  # fmt: skip
    payload = _run(monkeypatch, root, [str(vq_dir), toks[1]], tmp_path / "r", *args)
    sec = payload["sections"]["rate_distortion"]
    pts = sec["series"]["vq256"]
    assert [p["setting"] for p in pts] == ["groups=1", "groups=2", "given"] and [
        p["groups"] for p in pts
    ] == [1, 2, 3]
    assert [p["bits_per_timestep"] for p in pts] == pytest.approx([g * 8 / 8 for g in (1, 2, 3)])
    assert [p["tokens_per_chunk"] for p in pts] == [1.0, 2.0, 3.0] and "groups" not in sec["series"]["bin"][0]
    # Held-out L1 of each prefix, by hand: decode_prefix of the held-out chunks' codes; at g = G the decode
    # of all groups, which is the tokenizer's own point (evaluate_reconstruction, as the summary's).
    tok = ActionTokenizer.from_pretrained(vq_dir).eval()
    held = split_episodes(sorted(episode_instructions(root)), 0.2, 42)[1]
    batch = collate_episodes(load_episodes("local/report_test", root, episodes=held), tok.stats, 8)
    ids = tok.encode(batch.chunks).ids
    m = batch.step_mask[..., None].float()
    by_hand = [float(((tok.decode_prefix(ids, g).actions - batch.chunks).abs() * m).sum() / (m.sum() * 7))
               for g in (1, 2, 3)]  # fmt: skip
    assert [p["l1"] for p in pts] == pytest.approx(by_hand, rel=1e-5)
    assert len(set(by_hand)) == 3  # every group changes the decode
    held_eps = load_episodes("local/report_test", root, episodes=held)
    assert prefix_l1(tok, held_eps) == [
        p["l1"] for p in pts
    ]  # the prefix path at g = G is the own point, exactly
    # MI probed at the listed prefix and the tokenizer's own point only; the probe at g = G reads the
    # tokenizer's own inputs, at g = 1 each chunk's first token.
    assert "mi_bits" in pts[0] and "mi_bits" not in pts[1] and "mi_bits" in pts[2]
    assert np.isfinite(pts[0]["mi_bits"]) and pts[0]["mi_bits_se"] >= 0
    eps = load_episodes("local/report_test", root)[:4]
    inputs = token_inputs(tok, eps, 32)
    assert all(
        torch.equal(a, b) for a, b in zip(prefix_inputs(inputs, 3), inputs, strict=True) if a is not None
    )
    one = prefix_inputs(inputs, 1)
    for e, ep in enumerate(eps):
        first = tok.encode(tok.normalize(torch.from_numpy(chunk_episode(ep.actions, 8)[0]))).ids[:, 0]
        assert torch.equal(one.ids[e][one.mask[e]], first) and not one.slot.any()
    md = (tmp_path / "r" / "report.md").read_text()
    assert "| vq256 | groups=1 | 1.00 | 1.00 |" in md and "`--vq_prefix_probe` = [1]" in md
    assert (tmp_path / "r" / "figures" / "rate_distortion.png").stat().st_size > 10000


@pytest.mark.slow
def test_rate_distortion_mi_matches_the_summary_reference(report_inputs, tmp_path, monkeypatch):
    root, toks, _ = report_inputs
    payload = _run(monkeypatch, root, toks[1:], tmp_path / "r", "--sections=[summary,rate_distortion]",
                   "--bin_bins=[8]", "--fast_scales=[]")  # fmt: skip
    summary, rates = payload["sections"]["summary"]["rows"], payload["sections"]["rate_distortion"]
    # The same probe on the same episodes and inputs gives the same numbers in both sections.
    assert rates["continuous_mi_bits"] == summary["continuous"]["probe"]["mutual_information_bits"]
    assert rates["series"]["bin"][0]["mi_bits"] == summary["bin"]["probe"]["mutual_information_bits"]
    assert rates["label_entropy_bits"] == pytest.approx(np.log2(3))  # 10 episodes of each of 3 verbs


# ================================================================================================ probe cache
class _CountedProbe:
    """Wraps probes.run_probe (the report's only way to train a probe): counts the calls, by mode."""

    def __init__(self, monkeypatch):
        from lerobot_salt.analysis import probes

        self.modes: list[str] = []
        self._orig = probes.run_probe
        monkeypatch.setattr(probes, "run_probe", self)

    def __call__(self, inputs, labels, classes, cfg=None, mode="", progress=None):
        self.modes.append(mode)
        return self._orig(inputs, labels, classes, cfg, mode=mode, progress=progress)


def test_a_probe_shared_by_summary_and_sweep_is_trained_once_with_the_separate_numbers(
    report_inputs, tmp_path, monkeypatch
):
    from lerobot_salt.analysis.probes import ProbeConfig, probe_continuous, probe_tokenizer
    from lerobot_salt.data.reading import load_episodes
    from lerobot_salt.data.verbs import VerbLabels
    from lerobot_salt.tokenizers import ActionTokenizer, compute_action_stats

    root, toks, _ = report_inputs
    counted = _CountedProbe(monkeypatch)
    out = tmp_path / "r"
    args = ["--sections=[summary,rate_distortion]", "--bin_bins=[2]", "--fast_scales=[]", "--probe_workers=1"]
    payload = _run(monkeypatch, root, toks[1:], out, *args)
    # Summary: bin + continuous; sweep: the refitted bins=2 (new), the given bin and the continuous reference
    # (both the summary's): 3 probes trained, not 5.
    assert sorted(counted.modes) == ["continuous", "tokens", "tokens"]
    summary, rates = payload["sections"]["summary"]["rows"], payload["sections"]["rate_distortion"]
    # The shared probes' numbers are those of separate probe_tokenizer / probe_continuous calls, bit for bit.
    labels = VerbLabels.load(root)
    classes = payload["dataset"]["classes"]
    episodes = load_episodes("local/report_test", root, episodes=sorted(labels.episodes))
    y = np.array([classes.index(labels.episodes[ep.index]) for ep in episodes])
    cfg = ProbeConfig(d_model=16, num_heads=2, num_layers=1, max_epochs=3)
    tok = ActionTokenizer.from_pretrained(toks[1])
    direct = probe_tokenizer(tok, episodes, y, classes, cfg)
    stats = compute_action_stats(np.concatenate([ep.actions for ep in episodes]))
    cont = probe_continuous(episodes, y, classes, stats, cfg)
    given = rates["series"]["bin"][0]
    assert (given["mi_bits"], given["mi_bits_se"], given["macro_f1"]) == (
        direct.mutual_information_bits, direct.mutual_information_bits_se, direct.macro_f1
    )  # fmt: skip
    assert summary["bin"]["probe"]["mutual_information_bits"] == direct.mutual_information_bits
    assert summary["bin"]["probe"]["confusion"] == direct.confusion
    assert rates["continuous_mi_bits"] == cont.mutual_information_bits
    assert summary["continuous"]["probe"]["macro_f1"] == cont.macro_f1
    assert rates["series"]["bin (refit)"][0]["mi_bits"] != direct.mutual_information_bits  # another probe
    # A rerun of both sections trains nothing: the finished probes are read back from sections/probes/.
    assert len(list((out / "sections" / "probes").iterdir())) == 3
    for name in ("summary", "rate_distortion"):
        (out / "sections" / f"{name}.json").unlink()
    shutil.rmtree(out / "sections" / "parts")
    counted.modes.clear()
    assert _run(monkeypatch, root, toks[1:], out, *args) == payload
    assert counted.modes == []
    # Another probe setting is another probe: trained again.
    _run(monkeypatch, root, toks[1:], out, *args[:-1], "--sections=[summary]", "--probe.seed=7")
    assert sorted(counted.modes) == ["continuous", "tokens"]


def test_probe_key_names_every_input_of_the_probe():
    import torch

    from lerobot_salt.analysis.probes import ProbeConfig, ProbeInputs
    from lerobot_salt.analysis.report import probe_key

    g = torch.Generator().manual_seed(0)
    ids = torch.randint(0, 9, (6, 5), generator=g)
    mask = torch.ones(6, 5, dtype=torch.bool)
    mask[0, 3:] = False
    inputs = ProbeInputs(ids, None, torch.zeros(6, 5, dtype=torch.long), mask)
    y, classes, cfg = np.array([0, 1, 0, 1, 0, 1]), ["a", "b"], ProbeConfig()
    key = probe_key(inputs, y, classes, cfg)
    assert probe_key(ProbeInputs(ids.clone(), None, inputs.slot.clone(), mask.clone()), y.copy(), list(classes),
                     ProbeConfig()) == key  # equal content, other objects: the same probe  # fmt: skip
    other_ids = ids.clone()
    other_ids[2, 1] += 1
    pad = torch.zeros(6, 1, dtype=torch.long)  # one more padded column (a wider position table)
    wider = ProbeInputs(torch.cat([ids, pad], 1), None, torch.cat([inputs.slot, pad], 1),
                        torch.cat([mask, pad.bool()], 1))  # fmt: skip
    changed = [
        probe_key(ProbeInputs(other_ids, None, inputs.slot, mask), y, classes, cfg),
        probe_key(ProbeInputs(None, ids[..., None].float(), inputs.slot, mask), y, classes, cfg),
        probe_key(wider, y, classes, cfg),
        probe_key(inputs, y[::-1].copy(), classes, cfg),
        probe_key(inputs, y, ["a", "c"], cfg),
        probe_key(inputs, y, classes, ProbeConfig(seed=43)),
        probe_key(inputs, y, classes, ProbeConfig(length_bucketing=True)),
        probe_key(inputs, y, classes, ProbeConfig(preset="paper")),
    ]
    assert len({key, *changed}) == 1 + len(changed)


def test_probe_workers_follow_the_thread_policy(monkeypatch):
    import torch

    from lerobot_salt import threads
    from lerobot_salt.analysis.report import probe_workers

    monkeypatch.setattr(threads, "free_cores", lambda: (2, "2 usable cores, load 0.00 -> 2 free"))
    threads_before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        assert probe_workers(None)[0] == 2 and probe_workers(0)[0] == 2  # one single-threaded probe per core
        assert probe_workers(3) == (3, "--probe_workers")
        torch.set_num_threads(2)
        assert probe_workers(None)[0] == 1  # two threads each: one process fills both cores
        monkeypatch.setattr(threads, "free_cores", lambda: (1, "2 usable cores, load 1.40 -> 1 free"))
        torch.set_num_threads(1)
        assert probe_workers(None)[0] == 1  # another job holds a core: the probes run one at a time
    finally:
        torch.set_num_threads(threads_before)


@pytest.mark.slow
def test_probes_in_worker_processes_equal_the_probes_in_this_one():
    import dataclasses

    import torch

    from lerobot_salt.analysis.probes import ProbeConfig, ProbeInputs, run_probe
    from lerobot_salt.analysis.report import ProbeJob, probe_pool, run_probe_jobs

    g = torch.Generator().manual_seed(0)
    y = np.repeat([0, 1, 2], 6)
    lengths = torch.randint(3, 12, (18,), generator=g)
    mask = torch.arange(12)[None] < lengths[:, None]
    ids = torch.where(mask, torch.randint(0, 20, (18, 12), generator=g) + torch.as_tensor(y)[:, None], 0)
    inputs = ProbeInputs(ids, None, torch.zeros_like(ids), mask)
    small = {"d_model": 8, "num_heads": 2, "num_layers": 1, "max_epochs": 3, "num_folds": 3}
    jobs = {
        "a": ProbeJob(inputs, ProbeConfig(**small), "tokens"),
        "b": ProbeJob(inputs, ProbeConfig(**small, length_bucketing=True), "tokens"),
        "c": ProbeJob(inputs, ProbeConfig(**small, seed=5), "tokens"),
    }
    classes = ["x", "y", "z"]
    torch.set_num_threads(1)
    pool = probe_pool(2)
    try:
        pooled = dict(run_probe_jobs(jobs, y, classes, pool))
        assert os.getpid() not in {pool.submit(os.getpid).result() for _ in range(4)}  # trained elsewhere
    finally:
        pool.shutdown()
    assert sorted(pooled) == ["a", "b", "c"]
    for key, job in jobs.items():
        here = run_probe(job.inputs, y, classes, job.cfg, mode=job.mode, progress=False)
        assert dataclasses.asdict(pooled[key]) == dataclasses.asdict(here)


# ================================================================================================ signatures
def test_motion_features_of_a_hand_built_episode():
    from lerobot_salt.analysis.report_signatures import FEATURE_NAMES, FIRST_FEATURE_NAMES, motion_features

    a = np.zeros((4, 7))
    a[:, :3] = [[1, 0, 0], [1, 0, 0], [0, 0, 1], [0, 0, -1]]
    a[:, 5] = [0.1, 0.1, 0.0, -0.3]  # yaw
    a[:, 6] = [1, 0, 0, 1]  # open, closed, closed, open
    # jerk: second differences of xyz (-1, 0, 1) and (1, 0, -3) -> mean L1 norm (2 + 4) / 2 = 3
    f = dict(zip(FEATURE_NAMES, motion_features(a), strict=True))
    expect = {
        "net_dx": 2, "net_dy": 0, "net_dz": 0, "net_distance": 2, "path_length": 4, "straightness": 0.5,
        "mean_speed": 1, "peak_speed": 1, "peak_time": 0, "speed_cv": 0, "max_height": 1, "min_height": 0,
        "height_range": 1, "net_roll": 0, "net_pitch": 0, "net_yaw": -0.1, "rotation_path": 0.5,
        "closed_fraction": 0.5, "transitions": 2, "first_close_time": 1 / 3, "ends_open": 1, "heading_cos": 1,
        "heading_sin": 0, "vertical_share": 0, "duration": 4, "pause_fraction": 0, "mean_abs_jerk": 3,
        "active_time_center": 0.5,
    }  # fmt: skip
    assert set(expect) == set(FIRST_FEATURE_NAMES)  # the first set's 28 (the others: test_report_signatures)
    for k, v in expect.items():
        assert f[k] == pytest.approx(v, abs=1e-6), k


def test_cohens_d_one_vs_rest_and_top_features():
    from lerobot_salt.analysis.report_signatures import cohens_d_one_vs_rest, top_features

    # feature 0: class 0 = [1, 2, 3] vs rest [4, 5, 6, 7] -> d = -3.5 / sqrt((2 * 1 + 3 * 5/3) / 5) = -2.958;
    # feature 1: constant -> undefined; feature 2: class 0 = [0, 0, 1] vs [0, 0, 0, 1] -> small.
    x = np.array([[1, 5, 0], [2, 5, 0], [3, 5, 1], [4, 5, 0], [5, 5, 0], [6, 5, 0], [7, 5, 1]], dtype=float)
    y = np.array([0, 0, 0, 1, 1, 2, 2])
    d = cohens_d_one_vs_rest(x, y, 3)
    assert d[0, 0] == pytest.approx(-3.5 / np.sqrt(1.4))
    assert np.isnan(d[:, 1]).all()
    assert top_features(d, 3)[0] == [0, 2]  # the NaN feature is never chosen
    assert d[1, 0] == pytest.approx(
        (4.5 - 19 / 5) / np.sqrt((1 * 0.5 + 4 * np.var([1, 2, 3, 6, 7], ddof=1)) / 5)
    )


def test_reconstructions_follow_the_episode_within_a_bin(report_inputs):
    from lerobot_salt.analysis.report_signatures import episode_reconstructions
    from lerobot_salt.data.reading import load_episodes
    from lerobot_salt.tokenizers import ActionTokenizer

    root, toks, _ = report_inputs
    tok = ActionTokenizer.from_pretrained(toks[1])  # 8 bins
    episodes = load_episodes("local/report_test", root, episodes=[0, 1, 2])
    rec = episode_reconstructions(tok, episodes)
    q01, q99 = tok.stats.q01.numpy(), tok.stats.q99.numpy()
    for ep, r in zip(episodes, rec, strict=True):
        assert r.shape == ep.actions.shape
        x = np.clip(ep.actions, q01, q99)
        # within half a bin: 1/8 normalized units, (q99 - q01) / 2 raw units per normalized unit
        assert (np.abs(r - x)[:, :6] <= (q99 - q01)[:6] / 16 + 1e-5).all()
        assert np.array_equal(r[:, 6], ep.actions[:, 6])  # the binary gripper comes back exactly


def test_cooccurrence_of_a_variable_length_tokenizer_counts_every_real_token(report_inputs):
    """FAST: one group of all ids, one count per real token; prefix 1 is that group's lookup."""
    from lerobot_salt.analysis.report_cooccurrence import analyse_tokenizer, episode_codes
    from lerobot_salt.data.reading import load_episodes
    from lerobot_salt.tokenizers import FastConfig, compute_action_stats
    from lerobot_salt.tokenizers.training import fit_tokenizer

    root, _, _ = report_inputs
    episodes = load_episodes("local/report_test", root)
    fast = FastConfig(scale=4.0).build(compute_action_stats(np.concatenate([ep.actions for ep in episodes])))
    fit_tokenizer(fast, episodes)
    labels = np.arange(len(episodes)) % 3
    res = analyse_tokenizer(fast, episodes, labels, ["a", "b", "c"])
    ids, mask, ep_of = episode_codes(fast, episodes)
    assert not mask.all()  # variable length: some chunks are padded
    (group,) = res["groups"]
    assert group["name"] == "all"
    per_class = [int(mask[labels[ep_of] == c].sum()) for c in range(3)]
    assert group["counts"].sum(1).tolist() == per_class
    assert len(res["prefixes"]) == 1
    assert res["prefixes"][0]["lookup"]["accuracy"] == group["lookup"]["accuracy"]


def test_signatures_section_fingerprint_names_its_feature_set(monkeypatch):
    """A finished signatures section of another feature set (e.g. the first 28) is recomputed, not reused."""
    from lerobot_salt.analysis import report_signatures
    from lerobot_salt.analysis.report import ReportOptions, section_options

    options = ReportOptions()
    now = section_options("signatures", options)
    assert now["features"] == list(report_signatures.FEATURE_NAMES) and len(now["features"]) == 63
    monkeypatch.setattr(report_signatures, "FEATURE_NAMES", report_signatures.FIRST_FEATURE_NAMES)
    assert section_options("signatures", options) != now
    assert "features" not in section_options("cooccurrence", options)
