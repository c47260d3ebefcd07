"""Interop with LeRobot's / openpi's FAST AutoProcessor format, both directions (fast_interop).

Oracles, none of them our code: (1) a hand-computed example (a byte-level BPE written out by hand, the
coefficients computed by hand); (2) LeRobot 0.6.1's vendored ``UniversalActionProcessor``
(``lerobot.policies.molmoact2.molmoact2_hf_model.action_tokenizer``: openpi's transform and ``fit``, run
through transformers' ``PreTrainedTokenizerFast``), which writes the artifacts the import reads; (3) for the
export, LeRobot's own ``ActionTokenizerProcessorStep`` (``AutoProcessor.from_pretrained(dir,
trust_remote_code=True)``: it runs the processor file *we* wrote into the export) and ``PI0FastPolicy``'s
``decode_actions_with_fast``.
"""

import json
import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from scipy.fft import dct as scipy_dct
from tokenizers import Tokenizer, decoders, models, pre_tokenizers, processors

from lerobot_salt.data.reading import ActionDatasetConfig
from lerobot_salt.tokenizers import ActionStats, ActionTokenizer, BinConfig, FastConfig
from lerobot_salt.tokenizers.fast_interop import (
    FastInteropConfig,
    LeRobotFastTokenizer,
    export_lerobot_fast,
    import_lerobot_fast,
    is_lerobot_fast_dir,
    read_lerobot_fast,
    run_interop,
)

ROOT = Path(__file__).resolve().parents[2]
T, D = 8, 3
# A processor file that must never run: importing it writes a sentinel next to it and raises.
TRAP = """from pathlib import Path
Path(__file__).with_name("EXECUTED").write_text("the artifact's python file ran")
raise RuntimeError("processing_action_tokenizer.py must not be executed by the import")
"""


def smooth_chunks(n: int, t: int = T, d: int = D, seed: int = 0, step: float = 0.15) -> np.ndarray:
    """(n, t, d) float64 random-walk chunks in [-1, 1] (smooth, like normalized actions)."""
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(0, step, (n, t, d)), axis=1).clip(-1, 1)


def hub_layout(directory: Path) -> Path:
    """Make a ``save_pretrained`` directory look like the Hub artifact: auto_map + a (booby-trapped) .py."""
    cfg_path = directory / "processor_config.json"
    cfg = json.loads(cfg_path.read_text())
    cfg["auto_map"] = {"AutoProcessor": "processing_action_tokenizer.UniversalActionProcessor"}
    cfg_path.write_text(json.dumps(cfg))
    (directory / "processing_action_tokenizer.py").write_text(TRAP)
    return directory


def reference_fit(directory: Path, chunks: np.ndarray, scale: float = 10.0, vocab_size: int = 300):
    """openpi's ``fit`` (LeRobot's vendored copy) on ``chunks``, saved in the Hub layout; returns the processor."""
    from lerobot.policies.molmoact2.molmoact2_hf_model.action_tokenizer import UniversalActionProcessor

    proc = UniversalActionProcessor.fit(
        list(chunks),
        scale=scale,
        vocab_size=vocab_size,
        time_horizon=chunks.shape[1],
        action_dim=chunks.shape[2],
    )
    proc.save_pretrained(directory)
    hub_layout(directory)
    return UniversalActionProcessor.from_pretrained_local(str(directory))  # reloaded from the files


def rows(enc) -> list[list[int]]:
    return [r[m].tolist() for r, m in zip(enc.ids, enc.mask, strict=True)]


def test_byte_level_table_is_the_one_tokenizers_uses():
    from lerobot_salt.tokenizers.fast_interop import BYTE_OF_CHAR

    assert set(BYTE_OF_CHAR) == set(pre_tokenizers.ByteLevel.alphabet()) and len(BYTE_OF_CHAR) == 256
    char_of = {b: c for c, b in BYTE_OF_CHAR.items()}
    byte_level = pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False)
    for cp in range(0x800):  # every one- and two-byte character
        ((piece, _),) = byte_level.pre_tokenize_str(chr(cp))
        assert piece == "".join(char_of[b] for b in chr(cp).encode("utf-8"))


# ----------------------------------------------------------------- import: a hand-computed example
def write_hand_artifact(directory: Path, clean_up: bool = False) -> Path:
    """T = 2, D = 2, scale 10, min_token -63; a byte-level BPE over the characters F A B ? with 2 merges."""
    directory.mkdir(parents=True, exist_ok=True)
    vocab = {"F": 0, "A": 1, "B": 2, "?": 3, "AB": 4, "B?": 5, "Ġ": 6, ".": 7}
    bpe = Tokenizer(models.BPE(vocab=vocab, merges=[("B", "?"), ("A", "B")]))  # ("B", "?") ranks first
    bpe.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    bpe.decoder = decoders.ByteLevel()
    bpe.save(str(directory / "tokenizer.json"))
    (directory / "processor_config.json").write_text(
        json.dumps({"scale": 10, "min_token": -63, "vocab_size": 8, "time_horizon": 2, "action_dim": 2})
    )
    (directory / "tokenizer_config.json").write_text(
        json.dumps({"clean_up_tokenization_spaces": clean_up, "tokenizer_class": "PreTrainedTokenizerFast"})
    )
    return hub_layout(directory)


# Coefficients (frequency f, dim d) 7, 2 / 3, 0: dim 0 = [(0.7 + 0.3), (0.7 - 0.3)] / sqrt 2, dim 1 = 0.2 / sqrt 2
HAND_CHUNK = np.array([[[1.0 / math.sqrt(2), 0.2 / math.sqrt(2)], [0.4 / math.sqrt(2), 0.2 / math.sqrt(2)]]])


def test_hand_computed_example_is_encoded_and_decoded_as_the_reference_transform(tmp_path):
    art = write_hand_artifact(tmp_path / "hand")
    tok = import_lerobot_fast(art, HAND_CHUNK)
    # q frequency-major = [7, 2, 3, 0] -> chr(q + 63) = "FAB?"; the GPT-2 regex splits "FAB" | "?", so the
    # top-ranked merge B+? cannot apply (a BPE without that pre-tokenizer gives [0, 1, 5]); A+B does: [0, 4] + [3].
    # Dimension-major order would spell "FBA?" instead.
    for dtype in (torch.float64, torch.float32):
        enc = tok.encode(torch.tensor(HAND_CHUNK, dtype=dtype))
        assert rows(enc) == [[0, 4, 3]]
    assert tok.quantized_coefficients([0, 4, 3]).tolist() == [7, 2, 3, 0]
    for ids in ([0, 4, 3], [0, 1, 2, 3]):  # merged or not, the same characters
        out = tok.decode(torch.tensor([ids]))
        assert bool(out.valid.all())
        np.testing.assert_allclose(out.actions[0].numpy(), HAND_CHUNK[0], atol=1e-6)
    short = tok.decode(torch.tensor([[0, 4]]))  # 3 coefficients of 4
    assert not bool(short.valid.any())
    assert tok.stop_rule is not None and tok.stop_rule.budget == 4
    assert tok.token_symbol_counts[[0, 4, 3, 5]].tolist() == [1, 2, 1, 2]
    assert tok.tokens_per_chunk == 3.0
    assert not (art / "EXECUTED").exists()


def test_clean_up_tokenization_spaces_is_honoured_like_transformers(tmp_path):
    from transformers import PreTrainedTokenizerFast

    for flag in (False, True):
        art = write_hand_artifact(tmp_path / f"clean_{flag}", clean_up=flag)
        tok = import_lerobot_fast(art, HAND_CHUNK)
        hf = PreTrainedTokenizerFast.from_pretrained(str(art))  # what the reference decodes with
        ids = [6, 7, 0, 3]  # " " "." "F" "?": transformers' clean-up drops the space before "."
        expected = [ord(c) - 63 for c in hf.decode(ids)]
        assert tok.quantized_coefficients(ids).tolist() == expected
        assert len(expected) == (3 if flag else 4)
        assert bool(tok.decode(torch.tensor([ids])).valid.all()) is (not flag)


# ----------------------------------------------------------------- import: against the reference processor
def test_import_encodes_and_decodes_like_the_reference_processor(tmp_path):
    chunks = smooth_chunks(300)
    ref = reference_fit(tmp_path / "fast", chunks)
    tok = import_lerobot_fast(tmp_path / "fast", chunks)
    assert isinstance(tok, LeRobotFastTokenizer) and tok.unit == "byte"
    assert tok.config.min_token == ref.min_token and tok.scale == ref.scale
    held_out = smooth_chunks(64, seed=1)
    for x in (held_out, held_out.astype(np.float32)):  # float32: what LeRobot's step passes
        enc = tok.encode(torch.from_numpy(x))
        assert rows(enc) == ref(x)
    enc = tok.encode(torch.from_numpy(held_out))
    out = tok.decode(enc.ids, enc.mask)
    expected = ref.decode(rows(enc), time_horizon=T, action_dim=D)
    # held-out chunks may hold a coefficient the fitting data never had: both BPEs drop its character, the
    # reference then decodes zeros silently, ours flags the row
    zeros = np.abs(expected).reshape(len(expected), -1).max(axis=1) == 0
    assert 0 < zeros.sum() < len(zeros) // 4
    assert out.valid.numpy().tolist() == (~zeros).tolist()
    np.testing.assert_allclose(out.actions.numpy()[~zeros], np.clip(expected, -1, 1)[~zeros], atol=1e-6)
    # the rate measured at import, and the stop rule spells each chunk exactly
    lengths = [len(r) for r in ref(chunks)]
    assert tok.tokens_per_chunk == pytest.approx(np.mean(lengths))
    assert max(lengths) <= tok.max_tokens_per_chunk == T * D
    counts = tok.stop_rule.costs
    assert [int(counts[r].sum()) == T * D for r in rows(enc)] == (~zeros).tolist()
    # a malformed sequence: the reference returns zeros silently, ours says so
    bad = tok.decode(enc.ids[:1, :2], enc.mask[:1, :2])
    assert not bool(bad.valid.any())
    assert np.abs(ref.decode([rows(enc)[0][:2]], time_horizon=T, action_dim=D)).max() == 0
    assert not (tmp_path / "fast" / "EXECUTED").exists()


def test_import_of_a_wide_alphabet_has_no_stop_rule_but_the_same_ids(tmp_path):
    """scale 100: characters past U+007F take two UTF-8 bytes, so an id can hold half a coefficient."""
    chunks = smooth_chunks(200, seed=2)
    ref = reference_fit(tmp_path / "wide", chunks, scale=100.0, vocab_size=1200)
    tok = import_lerobot_fast(tmp_path / "wide", chunks)
    assert tok.max_symbol >= 0x80 and tok.stop_rule is None
    with pytest.raises(RuntimeError, match="several"):
        _ = tok.token_symbol_counts
    x = smooth_chunks(32, seed=3).astype(np.float32)
    enc = tok.encode(torch.from_numpy(x))
    assert rows(enc) == ref(x)
    assert enc.mask.sum(dim=1).max() <= tok.max_tokens_per_chunk == T * D * 2
    out = tok.decode(enc.ids, enc.mask)
    assert bool(out.valid.all())
    np.testing.assert_allclose(
        out.actions.numpy(), np.clip(ref.decode(rows(enc), time_horizon=T, action_dim=D), -1, 1), atol=1e-6
    )


def test_imported_tokenizer_saves_loads_and_is_probed(tmp_path):
    from lerobot_salt.analysis.probes import token_inputs
    from lerobot_salt.data.reading import Episode
    from lerobot_salt.tokenizers.chunking import chunk_episode

    chunks = smooth_chunks(300)
    reference_fit(tmp_path / "fast", chunks)
    tok = import_lerobot_fast(tmp_path / "fast", chunks)
    tok.save_pretrained(tmp_path / "ours")
    loaded = ActionTokenizer.from_pretrained(tmp_path / "ours")
    assert isinstance(loaded, LeRobotFastTokenizer) and loaded.config.min_token == tok.config.min_token
    x = torch.from_numpy(smooth_chunks(16, seed=4)).float()
    assert rows(loaded.encode(x)) == rows(tok.encode(x))
    assert loaded.tokens_per_chunk == tok.tokens_per_chunk
    # the probe's input path on it: identity stats, so the raw episode actions are the normalized chunks
    episodes = [
        Episode(index=i, actions=smooth_chunks(1, t=20, seed=10 + i)[0].astype(np.float32), task="t")
        for i in range(3)
    ]
    probe = token_inputs(loaded, episodes)
    for e, ep in enumerate(episodes):
        c, _ = chunk_episode(ep.actions, T)
        want = [i for r in rows(loaded.encode(torch.from_numpy(c))) for i in r]
        n = len(want)
        assert probe.ids[e, :n].tolist() == want
    with pytest.raises(TypeError, match="not refitted"):
        loaded.fit(x)


# ----------------------------------------------------------------- import: bad input
def test_import_bad_input_is_one_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such directory"):
        read_lerobot_fast(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no processor_config.json"):
        read_lerobot_fast(tmp_path / "empty")
    art = write_hand_artifact(tmp_path / "hand")
    cfg = json.loads((art / "processor_config.json").read_text())
    (art / "processor_config.json").write_text(json.dumps({**cfg, "time_horizon": None}))
    with pytest.raises(ValueError, match="pass chunk_size="):
        import_lerobot_fast(art, HAND_CHUNK)
    assert import_lerobot_fast(art, HAND_CHUNK, chunk_size=2).config.chunk_size == 2
    with pytest.raises(ValueError, match="action_dim=3 was given"):
        import_lerobot_fast(art, HAND_CHUNK, chunk_size=2, action_dim=3)
    (art / "processor_config.json").write_text(json.dumps({**cfg, "min_token": 1.5}))
    with pytest.raises(ValueError, match="'min_token' must be an integer"):
        read_lerobot_fast(art)
    (art / "processor_config.json").write_text(json.dumps(cfg))
    raw = json.loads((art / "tokenizer.json").read_text())
    for key, value in (
        ("normalizer", {"type": "Lowercase"}),
        (
            "post_processor",
            json.loads(
                processors.TemplateProcessing(single="$A F", special_tokens=[("F", 0)]).__getstate__()
            ),
        ),
    ):
        (art / "tokenizer.json").write_text(json.dumps({**raw, key: value}))
        with pytest.raises(ValueError, match=f"unsupported FAST tokenizer.json: {key}"):
            import_lerobot_fast(art, HAND_CHUNK)
    assert not (art / "EXECUTED").exists()


def test_from_pretrained_on_a_lerobot_fast_directory_names_the_conversion(tmp_path):
    from lerobot_salt.policies.salt_minivla.modeling_salt_minivla import load_action_tokenizer

    art = write_hand_artifact(tmp_path / "hand")
    assert is_lerobot_fast_dir(art)
    with pytest.raises(ValueError, match="lerobot-salt-fast-interop --import_from="):
        ActionTokenizer.from_pretrained(art)
    with pytest.raises(ValueError, match="lerobot-salt-fast-interop --import_from="):
        load_action_tokenizer(str(art))  # salt_minivla's --policy.action_tokenizer path
    assert not (art / "EXECUTED").exists()


# ----------------------------------------------------------------- import CLI -> salt_minivla
def test_import_cli_gives_a_tokenizer_salt_minivla_loads(tmp_path, action_dataset):
    from lerobot_salt.data.reading import load_episodes
    from lerobot_salt.policies.salt_minivla.action_vocab import ActionVocabulary
    from lerobot_salt.policies.salt_minivla.modeling_salt_minivla import load_action_tokenizer
    from lerobot_salt.tokenizers.chunking import chunk_episode
    from lerobot_salt.tokenizers.normalization import compute_action_stats, normalize_actions

    root, _ = action_dataset
    episodes = load_episodes("local/bridge_like", root)
    actions = np.concatenate([ep.actions for ep in episodes])
    stats = compute_action_stats(actions, (6,))
    chunks = normalize_actions(
        torch.from_numpy(np.concatenate([chunk_episode(ep.actions, 8)[0] for ep in episodes])), stats
    ).numpy()
    ref = reference_fit(tmp_path / "fast", chunks.astype(np.float64), vocab_size=256)
    out = tmp_path / "converted"
    cmd = [
        sys.executable, "-m", "lerobot_salt.tokenizers.fast_interop", f"--import_from={tmp_path / 'fast'}",
        "--dataset.repo_id=local/bridge_like", f"--dataset.root={root}", "--gripper_dims=[6]",
        f"--output_dir={out}",
    ]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    tok = load_action_tokenizer(str(out))
    assert isinstance(tok, LeRobotFastTokenizer) and tok.config.gripper_dims == [6]
    torch.testing.assert_close(tok.stats.q01, stats.q01)
    enc = tok.encode(
        tok.normalize(torch.from_numpy(np.concatenate([chunk_episode(ep.actions, 8)[0] for ep in episodes])))
    )
    assert rows(enc) == ref(chunks)
    vocab = ActionVocabulary(tok, lm_vocab_size=50)
    assert vocab.variable_length and vocab.symbols_per_chunk == 8 * 7
    remaining = vocab.teacher_forced_remaining(enc.ids, enc.mask)
    spent = torch.where(enc.mask, vocab.symbol_counts[enc.ids], 0).sum(dim=1)
    assert (spent == 56).all() and (remaining[:, 0] == 56).all()
    # greedy decoding that prefers the target ids stays inside the stop rule and ends exactly on them
    target = enc.ids[0][enc.mask[0]]
    budget, done_ = vocab.start_budget(1, torch.device("cpu")), torch.zeros(1, dtype=torch.bool)
    got = []
    for j in range(vocab.max_tokens):
        logits = torch.zeros(1, vocab.k)
        logits[0, target[min(j, len(target) - 1)]] = 1.0
        token, budget, done_ = vocab.greedy_step(logits, budget, done_)
        got.append(int(token))
        if bool(done_.all()):
            break
    assert got == target.tolist()


# ----------------------------------------------------------------- export
def tiny_paligemma(directory: Path) -> Path:
    """A stand-in for the PaliGemma tokenizer LeRobot's step shifts FAST ids with (1024 ids, offline)."""
    from transformers import PreTrainedTokenizerFast

    vocab = {"<bos>": 0, "<eos>": 1, "<unk>": 2, "Action": 3, ":": 4, "|": 5}
    vocab.update({f"w{i}": i for i in range(6, 1024)})
    tk = Tokenizer(models.WordLevel(vocab=vocab, unk_token="<unk>"))
    tk.pre_tokenizer = pre_tokenizers.Whitespace()
    PreTrainedTokenizerFast(
        tokenizer_object=tk, bos_token="<bos>", eos_token="<eos>", unk_token="<unk>"
    ).save_pretrained(directory)
    return directory


def fitted_fast(vocab_size: int = 256):
    x = torch.from_numpy(smooth_chunks(300))
    return FastConfig(chunk_size=T, action_dim=D, gripper_dims=[], vocab_size=vocab_size).build().fit(x)


def test_export_is_loaded_by_lerobots_action_tokenizer_step_with_identical_ids(tmp_path):
    """LeRobot's ActionTokenizerProcessorStep runs AutoProcessor(trust_remote_code=True) on the export: the
    processor file it executes is the one export_lerobot_fast wrote (ours), never a third party's."""
    from lerobot.lerobot_types import TransitionKey
    from lerobot.processor.tokenizer_processor import ActionTokenizerProcessorStep
    from lerobot.utils.constants import ACTION_TOKEN_MASK, ACTION_TOKENS

    tok = fitted_fast()
    export_lerobot_fast(tok, tmp_path / "export")
    assert is_lerobot_fast_dir(tmp_path / "export")
    step = ActionTokenizerProcessorStep(
        action_tokenizer_name=str(tmp_path / "export"),
        paligemma_tokenizer_name=str(tiny_paligemma(tmp_path / "paligemma")),
        max_action_tokens=64,
    )
    action = torch.from_numpy(smooth_chunks(12, seed=7)).float()  # (B, T, D), as the pipeline hands it
    out = step({TransitionKey.ACTION: action, TransitionKey.COMPLEMENTARY_DATA: {}})
    tokens = out[TransitionKey.COMPLEMENTARY_DATA][ACTION_TOKENS]
    mask = out[TransitionKey.COMPLEMENTARY_DATA][ACTION_TOKEN_MASK]
    ours = rows(tok.encode(action))
    suffix = step._paligemma_tokenizer.encode("|")  # "|" (+ <eos>, as the step asks its tokenizer for)
    assert suffix[0] == 5
    for b in range(action.shape[0]):
        seq = tokens[b][mask[b]].tolist()
        assert seq[:3] == [0, 3, 4] and seq[-len(suffix) :] == suffix  # <bos> "Action" ":" ... "|"
        assert [1024 - 1 - 128 - t for t in seq[3 : -len(suffix)]] == ours[b]  # its FAST -> PaliGemma id map
    # pi0_fast's own decoding of those ids (its method, run on the processor the step loaded)
    from lerobot.policies.pi0_fast.modeling_pi0_fast import PI0FastPolicy

    host = SimpleNamespace(action_tokenizer=step.action_tokenizer)
    decoded = PI0FastPolicy.decode_actions_with_fast(host, ours, time_horizon=T, action_dim=D)
    enc = tok.encode(action)
    np.testing.assert_allclose(
        np.clip(decoded, -1, 1), tok.decode(enc.ids, enc.mask).actions.numpy(), atol=1e-6
    )
    # chunks whose coefficients leave the fitted range (saturated, alternating): both clip into the alphabet
    t = torch.arange(T, dtype=torch.float32)[:, None]
    extreme = torch.stack([torch.ones(T, D), torch.where(t % 2 == 0, 1.0, -1.0).expand(T, D)])
    q = np.round(scipy_dct(extreme.double().numpy(), norm="ortho", axis=1) * tok.scale)
    assert q.max() > int(tok.coeff_max) or q.min() < int(tok.coeff_min)
    assert step.action_tokenizer(extreme) == rows(tok.encode(extreme))
    info = json.loads((tmp_path / "export" / "lerobot_salt_export.json").read_text())
    assert info["stats"]["q01"] == tok.stats.q01.tolist() and info["tokenizer_config"]["type"] == "fast"


def test_export_round_trips_through_the_import(tmp_path):
    tok = fitted_fast()
    export_lerobot_fast(tok, tmp_path / "export")
    back = import_lerobot_fast(tmp_path / "export", smooth_chunks(300))
    assert back.unit == "char" and back.config.min_token == int(tok.coeff_min) - 0x100
    x = torch.from_numpy(smooth_chunks(40, seed=8))
    enc = tok.encode(x)
    assert rows(back.encode(x)) == rows(enc)
    torch.testing.assert_close(back.decode(enc.ids, enc.mask).actions, tok.decode(enc.ids, enc.mask).actions)
    assert back.stop_rule is not None
    torch.testing.assert_close(back.stop_rule.costs, tok.stop_rule.costs)
    assert back.tokens_per_chunk == pytest.approx(tok.tokens_per_chunk)


def test_export_refuses_what_it_cannot_write(tmp_path):
    with pytest.raises(RuntimeError, match="not fitted"):
        export_lerobot_fast(FastConfig(chunk_size=T, action_dim=D, gripper_dims=[]).build(), tmp_path / "a")
    stats = ActionStats(q01=-torch.ones(D), q99=torch.ones(D), gripper_dims=())
    binned = BinConfig(chunk_size=T, action_dim=D, gripper_dims=[]).build(stats)
    with pytest.raises(TypeError, match="takes a 'fast' tokenizer"):
        export_lerobot_fast(binned, tmp_path / "b")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "tokenizer.json").write_text("{}")
    with pytest.raises(FileExistsError):
        export_lerobot_fast(fitted_fast(), foreign)
    assert (foreign / "tokenizer.json").read_text() == "{}"
    tok = fitted_fast()
    export_lerobot_fast(tok, tmp_path / "again")
    export_lerobot_fast(tok, tmp_path / "again")  # its own earlier export is replaced
    tok.save_pretrained(tmp_path / "saved")
    run_interop(FastInteropConfig(export_from=str(tmp_path / "saved"), output_dir=str(tmp_path / "cli")))
    assert json.loads((tmp_path / "cli" / "processor_config.json").read_text()) == json.loads(
        (tmp_path / "again" / "processor_config.json").read_text()
    )
    with pytest.raises(ValueError, match="exactly one of"):
        run_interop(FastInteropConfig(output_dir=str(tmp_path / "x"), dataset=ActionDatasetConfig()))
