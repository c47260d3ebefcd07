"""FAST: the DCT and its frequency-major order, rate matching, Hub I/O, and malformed sequences."""

import dataclasses
import json
import logging
import math
import shutil
from pathlib import Path

import draccus
import numpy as np
import pytest
import torch
from scipy.fft import dct as scipy_dct
from torch import nn

import lerobot_salt.tokenizers.base as base
from lerobot_salt.tokenizers import ActionStats, ActionTokenizer, BinConfig, FastConfig, FastTokenizer
from lerobot_salt.tokenizers.fast import dct_coefficients, inverse_dct
from tests.tokenizers._data import fitted_tokenizer, normalized_chunks, raw_fitting_data

K = 56  # T * D
ROOT = Path(__file__).resolve().parents[2]


def explicit_dct_ii(x: np.ndarray) -> np.ndarray:
    """Orthonormal DCT-II of (T, D) along time from its definition."""
    t_len = x.shape[0]
    t = np.arange(t_len)
    out = np.empty_like(x, dtype=np.float64)
    for f in range(t_len):
        s = math.sqrt((1.0 if f == 0 else 2.0) / t_len)
        out[f] = s * (np.cos(np.pi * f * (2 * t + 1) / (2 * t_len))[:, None] * x).sum(axis=0)
    return out


def test_dct_is_the_orthonormal_dct_ii_and_round_trips_exactly():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, size=(5, 8, 7))
    c = dct_coefficients(x)  # (5, 56)
    for i in range(5):
        np.testing.assert_allclose(c[i].reshape(8, 7), explicit_dct_ii(x[i]), atol=1e-12)
    np.testing.assert_allclose((c**2).sum(axis=1), (x**2).sum(axis=(1, 2)), rtol=1e-12)  # Parseval
    np.testing.assert_allclose(inverse_dct(c, 8, 7), x, atol=1e-12)  # exact without rounding


def test_frequency_major_order_on_a_hand_example():
    # T = 2: C[0] = (x0 + x1) / sqrt(2), C[1] = (x0 - x1) / sqrt(2); flattened f * D + d.
    x = np.array([[[0.1, 0.5, -0.2], [0.3, -0.5, -0.2]]])
    r = 1 / math.sqrt(2)
    expected = [0.4 * r, 0.0, -0.4 * r, -0.2 * r, 1.0 * r, 0.0]
    np.testing.assert_allclose(dct_coefficients(x)[0], expected, atol=1e-12)
    # The tokenizer spells round(10 * C) in that order.
    rng = np.random.default_rng(1)
    data = torch.from_numpy(np.concatenate([x, rng.uniform(-1, 1, size=(200, 2, 3))])).float()
    tok = FastTokenizer(FastConfig(chunk_size=2, action_dim=3, gripper_dims=[])).fit(data)
    enc = tok.encode(torch.from_numpy(x).float())
    assert tok.quantized_coefficients(enc.ids[0][enc.mask[0]]).tolist() == [3, 0, -3, -1, 7, 0]
    np.testing.assert_allclose(scipy_dct(x[0], norm="ortho", axis=0).reshape(-1), expected, atol=1e-12)


def test_round_trip_error_is_bounded_by_the_quantization_step():
    tok = fitted_tokenizer("fast")
    for seed in (0, 1):  # fitting data and held-out data
        x = normalized_chunks(tok, seed)
        enc = tok.encode(x)
        dec = tok.decode(enc.ids, enc.mask)
        assert bool(dec.valid.all())
        # |rounding error| <= 0.5 / scale per coefficient; the orthonormal inverse keeps the L2 norm.
        bound = math.sqrt(8) * 0.5 / tok.scale
        assert (dec.actions - x).abs().max().item() <= bound + 1e-6
        assert torch.equal(dec.actions[..., 6], x[..., 6])  # binary gripper exact
    x = normalized_chunks(tok, 0)
    lengths = tok.encode(x).mask.sum(dim=1).double()
    assert tok.tokens_per_chunk == pytest.approx(lengths.mean().item())
    assert tok.max_tokens_per_chunk == int(lengths.max())
    assert tok.tokens_per_chunk < K  # BPE compresses
    assert tok.bits_per_timestep == pytest.approx(tok.tokens_per_chunk * math.log2(tok.vocab_size) / 8)


def test_rate_matched_scale_hits_the_target_mean():
    tok = fitted_tokenizer("fast", target_tokens_per_chunk=7.0)
    target, tol = 7.0, tok.config.target_tolerance
    assert abs(tok.tokens_per_chunk - target) <= tol * target
    x = normalized_chunks(tok, 0)
    assert tok.encode(x).mask.sum(dim=1).double().mean().item() == pytest.approx(tok.tokens_per_chunk)
    assert tok.scale < 10.0 and tok.config.scale == tok.scale  # coarser than the default, written back


def test_save_from_pretrained_gives_identical_encode_decode(tmp_path):
    tok = fitted_tokenizer("fast")
    raw = torch.from_numpy(raw_fitting_data(seed=1)[1])
    tok.save_pretrained(tmp_path / "fast")
    loaded = ActionTokenizer.from_pretrained(tmp_path / "fast")
    assert isinstance(loaded, FastTokenizer)
    for k, v in tok.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v), k
    a, b = tok.encode(tok.normalize(raw)), loaded.encode(loaded.normalize(raw))
    assert torch.equal(a.ids, b.ids) and torch.equal(a.mask, b.mask)
    assert torch.equal(tok.decode(a.ids, a.mask).actions, loaded.decode(b.ids, b.mask).actions)
    assert loaded.tokens_per_chunk == tok.tokens_per_chunk and loaded.scale == tok.scale


def test_state_travels_inside_a_parent_module():
    """A policy holding the tokenizer as a sub-module restores it with strict load_state_dict."""
    tok = fitted_tokenizer("fast")
    parent = nn.Module()
    parent.tokenizer = tok
    fresh = nn.Module()
    fresh.tokenizer = FastTokenizer(FastConfig())
    fresh.load_state_dict(parent.state_dict(), strict=True)
    x = normalized_chunks(tok, 1)[:32]
    assert torch.equal(fresh.tokenizer.encode(x).ids, tok.encode(x).ids)


@pytest.mark.parametrize("name", ["bin", "fast"])
def test_push_to_hub_uploads_a_loadable_artifact(name, tmp_path, monkeypatch):
    hub, calls = tmp_path / "hub", []

    class FakeApi:
        def __init__(self, token=None):
            calls.append(("init", token))

        def create_repo(self, repo_id, private=None, exist_ok=False, repo_type=None):
            calls.append(("create_repo", repo_id, private, exist_ok, repo_type))

        def upload_folder(self, repo_id, folder_path, commit_message):
            calls.append(("upload_folder", repo_id, commit_message))
            shutil.copytree(folder_path, hub / repo_id)
            return f"https://huggingface.co/{repo_id}/commit/0123"

    def fake_snapshot_download(repo_id, revision=None):
        calls.append(("snapshot_download", repo_id, revision))
        return str(hub / repo_id)

    monkeypatch.setattr(base, "HfApi", FakeApi)
    monkeypatch.setattr(base, "snapshot_download", fake_snapshot_download)
    tok = fitted_tokenizer(name)
    url = tok.push_to_hub(f"user/{name}-tok", private=True, token="hf_fake")
    assert url.endswith("/commit/0123")
    assert ("create_repo", f"user/{name}-tok", True, True, "model") in calls
    assert sorted(p.name for p in (hub / "user" / f"{name}-tok").iterdir()) == [
        "README.md",
        "model.safetensors",
        "tokenizer_config.json",
    ]
    loaded = ActionTokenizer.from_pretrained(f"user/{name}-tok")
    assert ("snapshot_download", f"user/{name}-tok", None) in calls
    x = normalized_chunks(tok, 1)[:16]
    assert torch.equal(loaded.encode(x).ids, tok.encode(x).ids)


def _real_sequences(tok, n=4):
    enc = tok.encode(normalized_chunks(tok, 1)[:n])
    return [enc.ids[i][enc.mask[i]] for i in range(n)]


def test_malformed_sequences_are_flagged_never_silent_zeros():
    tok = fitted_tokenizer("fast")
    seqs = _real_sequences(tok)
    cases = {
        "truncated": seqs[0][:-1],
        "extra token": torch.cat([seqs[1], seqs[1][:1]]),
        "out of range": torch.cat([seqs[2][:-1], torch.tensor([tok.vocab_size + 5])]),
        "negative id": torch.cat([torch.tensor([-1]), seqs[3]]),
        "empty": torch.zeros(0, dtype=torch.long),
        "well formed": seqs[0],
    }
    width = max(len(s) for s in cases.values())
    ids = torch.zeros(len(cases), width, dtype=torch.long)
    mask = torch.zeros(len(cases), width, dtype=torch.bool)
    for i, s in enumerate(cases.values()):
        ids[i, : len(s)], mask[i, : len(s)] = s, True
    dec = tok.decode(ids, mask)
    assert dec.valid.tolist() == [False, False, False, False, False, True]
    assert torch.isfinite(dec.actions).all() and dec.actions.abs().max() <= 1.0
    # The truncated row keeps its best-effort low-pass reconstruction, not the reference's zero chunk.
    assert dec.actions[0].abs().sum() > 0
    assert not tok.is_complete(cases["truncated"]) and tok.is_complete(cases["well formed"])
    # Pad id 0 is a real id: the mask is what tells padding apart.
    padded = torch.cat([seqs[0], torch.zeros(3, dtype=torch.long)])[None]
    assert not tok.decode(padded).valid.any()
    assert tok.decode(padded, torch.arange(padded.shape[1])[None] < len(seqs[0])).valid.all()


def test_on_invalid_raise_and_hold(tmp_path):
    tok = fitted_tokenizer("fast")
    seqs = _real_sequences(tok, 2)
    ids = torch.zeros(2, len(seqs[1]), dtype=torch.long)
    mask = torch.zeros_like(ids, dtype=torch.bool)
    ids[0, : len(seqs[0]) - 1], mask[0, : len(seqs[0]) - 1] = seqs[0][:-1], True  # truncated
    ids[1], mask[1] = seqs[1], True
    tok.save_pretrained(tmp_path / "fast")
    raising = ActionTokenizer.from_pretrained(tmp_path / "fast", on_invalid="raise")
    with pytest.raises(ValueError, match=r"sample 0: \d+ coefficients instead of 56"):
        raising.decode(ids, mask)
    holding = ActionTokenizer.from_pretrained(tmp_path / "fast", on_invalid="hold")
    with pytest.raises(ValueError, match="needs prev_action"):
        holding.decode(ids, mask)
    prev = torch.tensor([[0.3, -0.2, 0.1, 0.0, 0.5, -0.5, 1.0], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]])
    dec = holding.decode(ids, mask, prev_action=prev)
    assert dec.valid.tolist() == [False, True]
    still = tok.normalize(torch.zeros(1, 7))[0]  # the normalized image of a raw zero delta
    torch.testing.assert_close(dec.actions[0, :, :6], still[:6].expand(8, 6))
    assert dec.actions[0, :, 6].tolist() == [1.0] * 8  # the previous gripper, held
    assert torch.equal(dec.actions[1], tok.decode(ids, mask).actions[1])  # valid rows untouched


def test_constrained_decoding_helpers_always_reach_a_valid_chunk():
    tok = fitted_tokenizer("fast")
    counts = tok.token_symbol_counts
    assert counts.shape == (tok.vocab_size,) and int(counts.min()) >= 1
    assert torch.equal(tok.valid_token_ids, torch.arange(tok.vocab_size))
    for s in _real_sequences(tok):
        assert tok.count_symbols(s) == K and tok.is_complete(s)
    rng = np.random.default_rng(0)
    for _ in range(20):  # a random "policy" masked to ids that still fit
        prefix: list[int] = []
        while not tok.is_complete(prefix):
            allowed = torch.nonzero(counts <= K - tok.count_symbols(prefix)).flatten().numpy()
            prefix.append(int(rng.choice(allowed)))
        assert len(prefix) <= K
        dec = tok.decode(torch.tensor([prefix]))
        assert bool(dec.valid.all()) and dec.actions.abs().max() <= 1.0
    assert not tok.is_complete([tok.vocab_size])


def test_fit_errors_and_unfitted_use():
    tok = FastTokenizer(FastConfig())
    with pytest.raises(RuntimeError, match="not fitted"):
        tok.encode(torch.zeros(1, 8, 7))
    x = normalized_chunks(fitted_tokenizer("bin"), 0)
    with pytest.raises(ValueError, match="lower `scale` or raise `vocab_size`"):
        FastTokenizer(FastConfig(scale=1000.0, vocab_size=64)).fit(x)
    with pytest.raises(ValueError, match="outside \\[-1, 1\\]"):
        tok.fit(x * 3)
    with pytest.raises(ValueError, match="on_invalid must be"):
        FastConfig(on_invalid="zeros")


def test_out_of_range_coefficients_are_clipped_with_a_warning(caplog):
    rng = np.random.default_rng(0)
    quiet = torch.from_numpy(rng.uniform(-0.1, 0.1, size=(300, 8, 7))).float()
    tok = FastTokenizer(FastConfig(gripper_dims=[])).fit(quiet)
    with caplog.at_level(logging.WARNING, logger="lerobot_salt.tokenizers.fast"):
        enc = tok.encode(torch.ones(1, 8, 7))
    assert "outside the fitted range" in caplog.text
    dec = tok.decode(enc.ids, enc.mask)
    assert bool(dec.valid.all())
    # The DC coefficient saturates at the fitted maximum instead of being dropped.
    assert tok.quantized_coefficients(enc.ids[0])[0] == int(tok.coeff_max)


@pytest.mark.parametrize("name, config_cls", [("bin", BinConfig), ("fast", FastConfig)])
def test_shipped_cli_configs_decode_into_the_config_classes(name, config_cls):
    """configs/tokenizer/{bin,fast}.json (--config_path of lerobot-salt-train-tokenizer) name only real fields."""
    raw = json.loads((ROOT / "configs" / "tokenizer" / f"{name}.json").read_text())["tokenizer"]
    assert raw.pop("type") == name
    assert set(raw) <= {f.name for f in dataclasses.fields(config_cls)}
    cfg = draccus.decode(config_cls, raw)
    assert all(getattr(cfg, k) == v for k, v in raw.items())


def test_hold_chunk_with_a_gripper_range_that_excludes_zero():
    # A raw 0 is outside this gripper's declared range [0.2, 1]: "hold" must not normalize it as a gripper.
    stats = ActionStats(q01=torch.tensor([-0.1] * 6 + [0.2]), q99=torch.tensor([0.1] * 6 + [1.0]))
    hold = FastTokenizer(FastConfig(), stats).hold_chunk(
        torch.tensor([[0.0] * 6 + [1.0], [0.0] * 6 + [-1.0]])
    )
    assert hold.shape == (2, 8, 7)
    assert hold[:, :, :6].abs().max().item() == 0.0 and hold[:, :, 6].tolist() == [[1.0] * 8, [-1.0] * 8]
