import math
from dataclasses import dataclass, field

import draccus
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from lerobot_salt.tokenizers.base import ActionTokenizer, TokenizerConfig, get_tokenizer_class
from lerobot_salt.tokenizers.chunking import EpisodeBatch, collate_episodes, load_episodes, split_episodes
from lerobot_salt.tokenizers.normalization import canonicalize, compute_action_stats
from lerobot_salt.tokenizers.training import evaluate_reconstruction, warn_on_collapse
from lerobot_salt.tokenizers.vqvae import VQVAEConfig, VQVAETokenizer
from tests.tokenizers._data import sliding_chunks, synthetic_episodes

G, K, T, D = 3, 16, 4, 7


def tiny(**kw) -> VQVAETokenizer:
    cfg = VQVAEConfig(
        chunk_size=T,
        action_dim=D,
        num_quantizers=G,
        codebook_size=K,
        latent_dim=12,
        encoder_hidden=[16],
        **kw,
    )
    return VQVAETokenizer(cfg)


def normalized_chunks(n: int, seed: int = 0, t: int = T) -> torch.Tensor:
    """Uniform noise chunks in [-1, 1] with a binary gripper dim."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, t, D, generator=g) * 2 - 1
    return canonicalize(x, (6,))


def structured_chunks(n: int, seed: int = 0) -> torch.Tensor:
    """Compressible chunks: two random coefficients times fixed smooth (T, D) patterns, plus a gripper sign."""
    g = torch.Generator().manual_seed(seed)
    steps = torch.linspace(0, 1, T)[:, None]
    basis = torch.stack(
        [torch.sin(3 * steps + torch.arange(D)), torch.cos(2 * steps * torch.arange(D))]
    )  # (2, T, D)
    coef = torch.rand(n, 2, generator=g) * 2 - 1
    x = 0.6 * torch.einsum("nk,ktd->ntd", coef, basis)
    x[..., 6] = torch.where(coef[:, :1] > 0, 1.0, -1.0)
    return canonicalize(x, (6,))


def batch_of(chunks: torch.Tensor, mask: torch.Tensor | None = None) -> EpisodeBatch:
    c = chunks.shape[0]
    return EpisodeBatch(
        chunks=chunks,
        step_mask=torch.ones(c, chunks.shape[1], dtype=torch.bool) if mask is None else mask,
        episode_of_chunk=torch.zeros(c, dtype=torch.long),
        chunk_pos=torch.arange(c),
        tasks=["t"],
        episode_index=[0],
    )


def test_registered_and_parsed_from_the_cli():
    assert TokenizerConfig.get_choice_class("vqvae") is VQVAEConfig
    assert get_tokenizer_class("vqvae") is VQVAETokenizer

    @dataclass
    class Wrapper:
        tokenizer: TokenizerConfig = field(default_factory=VQVAEConfig)

    cfg = draccus.parse(
        Wrapper,
        args=["--tokenizer.type=vqvae", "--tokenizer.latent_dim=896", "--tokenizer.encoder_hidden=[64,32]"],
    ).tokenizer
    assert isinstance(cfg, VQVAEConfig) and cfg.latent_dim == 896 and cfg.encoder_hidden == [64, 32]
    assert (cfg.num_quantizers, cfg.codebook_size, cfg.decay, cfg.commitment_weight) == (7, 256, 0.8, 5.0)
    with pytest.raises(ValueError, match="decay"):
        VQVAEConfig(decay=1.5)


def test_architecture_and_rate_match_minivla():
    tok = VQVAETokenizer(VQVAEConfig())
    widths = [m.out_features for m in tok.encoder if isinstance(m, torch.nn.Linear)]
    assert tok.encoder[0].in_features == 56 and widths == [128, 128, 512]
    assert [m.out_features for m in tok.decoder if isinstance(m, torch.nn.Linear)] == [128, 128, 56]
    assert tok.vocab_size == 256 and tok.tokens_per_chunk == 7
    assert tok.bits_per_timestep == pytest.approx(7 * 8 / 8)
    assert tiny().bits_per_timestep == pytest.approx(G * math.log2(K) / T)


def test_encode_ids_in_range_mask_true_and_no_state_change():
    tok = tiny().train()
    x = normalized_chunks(40)
    before = {k: v.clone() for k, v in tok.state_dict().items()}
    enc = tok.encode(x)
    assert enc.ids.shape == (40, G) and enc.ids.dtype == torch.int64 and enc.mask.all()
    assert int(enc.ids.min()) >= 0 and int(enc.ids.max()) < K
    for k, v in tok.state_dict().items():
        assert torch.equal(v, before[k]), k
    with pytest.raises(ValueError, match="chunk length 5 does not match"):
        tok.encode(normalized_chunks(2, t=5))
    with pytest.raises(ValueError, match="action dim 6"):
        tok.encode(torch.zeros(2, T, 6))


def test_training_lowers_reconstruction_and_save_load_is_identical(tmp_path):
    torch.manual_seed(0)
    tok = tiny(threshold_dead_code=0.05)
    x = structured_chunks(256, seed=1)
    held = structured_chunks(64, seed=2)
    initial = evaluate_reconstruction(tok, batch_of(held))["l1"]
    opt = torch.optim.Adam(tok.parameters(), lr=3e-3)
    tok.train()
    for step in range(60):
        loss, metrics = tok.training_loss(batch_of(x[(step % 4) * 64 : (step % 4 + 1) * 64]))
        opt.zero_grad()
        loss.backward()
        opt.step()
    final = evaluate_reconstruction(tok, batch_of(held))
    assert final["l1"] < 0.5 * initial and final["valid_fraction"] == 1.0
    assert set(metrics) >= {"recon_l1", "commit_loss", "perplexity/g0", f"usage/g{G - 1}"}

    tok.stats_q01.copy_(torch.linspace(-2, 0, D))  # non-trivial stats must travel too
    path = tok.save_pretrained(tmp_path / "vq")
    loaded = ActionTokenizer.from_pretrained(path)
    assert isinstance(loaded, VQVAETokenizer) and loaded.config == tok.config
    for k, v in tok.state_dict().items():
        assert torch.equal(v, loaded.state_dict()[k]), k
    tok.eval()
    ids = tok.encode(held).ids
    assert torch.equal(loaded.encode(held).ids, ids)
    assert torch.equal(loaded.decode(ids).actions, tok.decode(ids).actions)


def test_training_loss_is_masked_l1_plus_vq_losses():
    tok = tiny().eval()
    x = normalized_chunks(10)
    mask = torch.ones(10, T, dtype=torch.bool)
    mask[3, 2:] = False
    out = tok(x)
    loss, metrics = tok.training_loss(batch_of(x, mask), output=out)
    err = (out.reconstruction - x).abs()[mask]  # (real steps, D)
    assert metrics["recon_l1"] == pytest.approx(err.mean().item(), rel=1e-6)
    torch.testing.assert_close(loss, err.mean() + out.rvq.commit_loss + out.rvq.codebook_loss)
    # Padded steps do not count: changing their targets leaves the loss unchanged.
    y = x.clone()
    y[3, 2:] = 0.123
    loss2, _ = tok.training_loss(batch_of(y, mask), output=out)
    torch.testing.assert_close(loss2, loss)


def test_encode_latents_keeps_the_graph():
    tok = tiny().train()
    z = tok.encode_latents(normalized_chunks(20))
    assert z.shape == (20, 12) and z.requires_grad
    z.pow(2).sum().backward()
    assert tok.encoder[0].weight.grad.abs().sum() > 0
    assert not tok.rvq.codebooks.requires_grad

    learn = tiny(learnable_codebook=True).train()
    learn.encode_latents(normalized_chunks(20)).pow(2).sum().backward()
    assert learn.encoder[0].weight.grad.abs().sum() > 0 and learn.rvq.codebooks.grad.abs().sum() > 0
    # Same state-dict keys in both modes: a SALT (learnable) artifact loads into a plain VQ-VAE.
    assert set(learn.state_dict()) == set(tok.state_dict())


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.integers(0, K - 1), min_size=G, max_size=G), min_size=1, max_size=8))
def test_every_in_range_sequence_decodes(rows):
    tok = _PROPERTY_TOK
    dec = tok.decode(torch.tensor(rows))
    assert dec.valid.all()
    a = dec.actions
    assert a.shape == (len(rows), T, D) and torch.isfinite(a).all() and a.abs().max() <= 1.0
    assert set(a[..., 6].unique().tolist()) <= {-1.0, 1.0}


@settings(max_examples=80, deadline=None)
@given(
    st.integers(1, 6).flatmap(
        lambda length: st.tuples(
            st.lists(
                st.lists(st.integers(-5, K + 5), min_size=length, max_size=length), min_size=1, max_size=5
            ),
            st.lists(st.lists(st.booleans(), min_size=length, max_size=length), min_size=5, max_size=5),
        )
    )
)
def test_any_id_sequence_gives_finite_chunk_or_invalid_flag(data):
    rows, masks = data
    ids = torch.tensor(rows)
    mask = torch.tensor(masks[: len(rows)])
    dec = _PROPERTY_TOK.decode(ids, mask)
    assert torch.isfinite(dec.actions).all() and dec.actions.abs().max() <= 1.0
    for b in range(len(rows)):
        real = ids[b][mask[b]]
        well_formed = real.numel() == G and bool(((real >= 0) & (real < K)).all())
        assert bool(dec.valid[b]) == well_formed
        if well_formed:  # the real tokens, wherever they sit, decode like the compact sequence
            torch.testing.assert_close(dec.actions[b], _PROPERTY_TOK.decode(real[None]).actions[0])


_PROPERTY_TOK = tiny().eval()


def test_decode_flags_malformed_rows_and_rejects_malformed_tensors():
    tok = tiny().eval()
    dec = tok.decode(torch.tensor([[0, 1, 2], [0, 1, K], [-1, 0, 0]]))
    assert dec.valid.tolist() == [True, False, False]
    assert tok.decode(torch.tensor([[0, 1]])).valid.tolist() == [False]  # too short
    assert tok.decode(torch.tensor([[0, 1, 2, 3]])).valid.tolist() == [False]  # too long
    # The base class's rule for every tokenizer (tests/tokenizers/test_ids.py).
    with pytest.raises(TypeError, match="integer dtype"):
        tok.decode(torch.zeros(2, G))
    with pytest.raises(ValueError, match="integer ids of shape"):
        tok.decode(torch.zeros(2, G, 1, dtype=torch.long))
    with pytest.raises(ValueError, match="mask shape"):
        tok.decode(torch.zeros(2, G, dtype=torch.long), torch.ones(2, G + 1, dtype=torch.bool))


def _train_on_bridge_like(train, stats, **config) -> VQVAETokenizer:
    torch.manual_seed(0)
    tok = VQVAETokenizer(VQVAEConfig(latent_dim=64, codebook_size=64, **config), stats)
    opt = torch.optim.AdamW(tok.parameters(), lr=1e-3)
    tok.train()
    for step in range(150):
        picked = [train[(step * 8 + i) % len(train)] for i in range(8)]
        loss, _ = tok.training_loss(collate_episodes(picked, tok.stats, 8))
        opt.zero_grad()
        loss.backward()
        opt.step()
    return tok.eval()


def test_healthy_code_usage_on_bridge_like_data(action_dataset, caplog):
    """Train on Bridge-like chunks (width 64, K = 64, 150 steps of 8 episodes): every group stays in use.

    Measured on the 27 train episodes (99 chunks), seed 0: the defaults (k-means init + dead-code re-seeding)
    give group perplexities ~55, 35, 20, 21, 16, 11, 10; without both, group 0 collapses to ~2 (and L1 rises
    from ~0.23 to ~0.30), which the collapse guard flags.
    """
    root, _ = action_dataset
    episodes = load_episodes("local/bridge_like", root)
    train_idx = set(split_episodes([e.index for e in episodes])[0])
    train = [e for e in episodes if e.index in train_idx]
    stats = compute_action_stats(np.concatenate([e.actions for e in train]))
    everything = collate_episodes(train, stats, 8)

    healthy = evaluate_reconstruction(_train_on_bridge_like(train, stats), everything)
    ppl = [healthy[f"perplexity/g{g}"] for g in range(7)]
    assert ppl[0] > 0.4 * min(everything.num_chunks, 64), ppl
    assert warn_on_collapse(healthy, 4.0, "test") == [], ppl

    plain = _train_on_bridge_like(train, stats, kmeans_init=False, threshold_dead_code=0.0)
    collapsed = evaluate_reconstruction(plain, everything)
    assert collapsed["perplexity/g0"] < 4.0 and collapsed["l1"] > healthy["l1"]
    assert 0 in warn_on_collapse(collapsed, 4.0, "test")
    assert "codebook collapse guard: group 0" in caplog.text


# ------------------------------------------------------------------------------------------------ prefixes
def _trained_on_synthetic(steps: int = 300) -> tuple[VQVAETokenizer, torch.Tensor]:
    """A small tokenizer (G = 3, K = 16) trained on 32 tiny synthetic episodes' chunks; 8 held-out episodes' chunks."""
    episodes = synthetic_episodes(n_episodes=40, length=40, seed=0)
    stats = compute_action_stats(np.concatenate(episodes))
    torch.manual_seed(0)
    # Wider than tiny() and the tuned recipe's commitment 0.25: at tiny()'s width and commitment 5 the codes
    # barely move in 300 steps (held-out L1 0.37 -> 0.35 over the groups, about the data's own mean |x|).
    cfg = VQVAEConfig(chunk_size=T, action_dim=D, num_quantizers=G, codebook_size=K, latent_dim=32,
                      encoder_hidden=[64], commitment_weight=0.25)  # fmt: skip
    tok = VQVAETokenizer(cfg, stats)
    train = tok.normalize(torch.from_numpy(sliding_chunks(episodes[:32], T)))  # (C, T, D)
    held = tok.normalize(torch.from_numpy(sliding_chunks(episodes[32:], T)))
    opt = torch.optim.Adam(tok.parameters(), lr=3e-3)
    tok.train()
    perm = torch.randperm(train.shape[0], generator=torch.Generator().manual_seed(0))
    for step in range(steps):
        idx = perm[(step * 64) % train.shape[0] :][:64]
        loss, _ = tok.training_loss(batch_of(train[idx]))
        opt.zero_grad()
        loss.backward()
        opt.step()
    return tok.eval(), held


def test_decode_prefix_is_decode_at_g_and_the_first_code_alone_at_1():
    tok, held = _trained_on_synthetic(steps=20)
    enc = tok.encode(held)
    full = tok.decode(enc.ids, enc.mask)
    pre = tok.decode_prefix(enc.ids, G, enc.mask)
    assert torch.equal(pre.actions, full.actions) and torch.equal(pre.valid, full.valid)
    # g = 1: the decoder on group 0's code vector alone (canonicalized as decode does).
    one = tok.decode_prefix(enc.ids, 1, enc.mask)
    with torch.no_grad():
        by_hand = tok.decoder(tok.rvq.codebooks[0, enc.ids[:, 0]]).view(-1, T, D)
    assert torch.allclose(one.actions, canonicalize(by_hand, (6,)), atol=1e-6) and bool(one.valid.all())
    assert not torch.allclose(one.actions, full.actions, atol=1e-3)  # the later groups do change the chunk
    # The prefix alone (g real tokens) decodes the same as the full row, and is valid; g < n_real < G is not.
    alone = tok.decode_prefix(enc.ids[:, :2], 2)
    assert torch.equal(alone.actions, tok.decode_prefix(enc.ids, 2).actions) and bool(alone.valid.all())
    mask = torch.ones_like(enc.ids, dtype=torch.bool)
    mask[:, 2:] = False
    assert torch.equal(tok.decode_prefix(enc.ids, 2, mask).actions, alone.actions)
    assert not bool(tok.decode_prefix(enc.ids[:, :2], 1).valid.any())
    with pytest.raises(ValueError, match=r"num_groups must be an int in \[1, 3\]"):
        tok.decode_prefix(enc.ids, 0)
    with pytest.raises(ValueError, match="num_groups"):
        tok.decode_prefix(enc.ids, G + 1)


def test_prefix_reconstruction_error_falls_with_the_groups_after_training():
    """300 steps on the tiny synthetic episodes: mean held-out L1 of the first g groups' decode, g = 1..G.

    Measured (seed 0): 0.331, 0.270, 0.236 held-out (0.303, 0.236, 0.206 on the training chunks).
    """
    tok, held = _trained_on_synthetic(steps=300)
    enc = tok.encode(held)
    l1 = [float((tok.decode_prefix(enc.ids, g).actions - held).abs().mean()) for g in range(1, G + 1)]
    assert l1[0] >= l1[1] >= l1[2], l1
    assert l1[2] < 0.8 * l1[0], l1  # the residual groups carry real detail, not a flat line


def test_prefix_groups_is_a_declared_capability():
    """Only the residual families declare a prefix ladder; the others refuse decode_prefix in one line."""
    from lerobot_salt.tokenizers import BinConfig, VQVAEConfig

    vq = VQVAEConfig(num_quantizers=3, codebook_size=8, latent_dim=8, encoder_hidden=[16]).build()
    assert vq.prefix_groups == 3
    binned = BinConfig(n_bins=4).build()
    assert binned.prefix_groups == 0
    with pytest.raises(NotImplementedError, match="no residual-group prefixes"):
        binned.decode_prefix(torch.zeros(1, 7, dtype=torch.long), 1)
