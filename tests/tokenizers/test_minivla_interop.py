"""Import of a miniVLA (openvla-mini) VQ action tokenizer checkpoint (minivla_interop).

The fixture is a small re-implementation, in this file, of the key layout openvla-mini's
``vla-scripts/pretrain_vq.py`` saves (VQ-BeT's ``VqVae.state_dict()``: ``encoder`` / ``decoder`` as
``EncoderMLP`` = ``encoder`` Sequential + ``fc``, ``vq_embedding`` = a vector-quantize-pytorch ``ResidualVQ``
whose layers hold ``_codebook.{embed, embed_avg, cluster_size, initted}``, and the optimizer's state) plus its
``config.json``. The oracle is a reference forward computed in this file from the same weights, in their
units: gripper 0 / 1 and ``act_scale``, nearest code by ``torch.cdist`` as vector-quantize-pytorch does.
"""

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import save_file
from torch import nn

from lerobot_salt.tokenizers import ActionStats, ActionTokenizer
from lerobot_salt.tokenizers.minivla_interop import (
    MinivlaInteropConfig,
    codes_from_minivla_token_ids,
    import_minivla_vq,
    minivla_token_ids,
    read_openvla_statistics,
    run_import,
)
from lerobot_salt.tokenizers.normalization import canonicalize

T, D, G, K, LATENT, HIDDEN = 4, 3, 3, 16, 12, 10
GRIPPER = 2


class RefMLP(nn.Module):
    """VQ-BeT's EncoderMLP layout: ``encoder`` = Linear, ReLU, (Linear, ReLU) x n; then ``fc``."""

    def __init__(self, n_in: int, n_out: int, hidden: int = HIDDEN, n: int = 1):
        super().__init__()
        layers = [nn.Linear(n_in, hidden), nn.ReLU()]
        for _ in range(n):
            layers += [nn.Linear(hidden, hidden), nn.ReLU()]
        self.encoder = nn.Sequential(*layers)
        self.fc = nn.Linear(hidden, n_out)

    def forward(self, x):
        return self.fc(self.encoder(x))


class RefCodebook(nn.Module):
    def __init__(self, k: int, dim: int, heads: int = 1):
        super().__init__()
        embed = torch.randn(heads, k, dim)
        self.register_buffer("initted", torch.Tensor([True]))
        self.register_buffer("cluster_size", torch.rand(heads, k) * 3)
        self.register_buffer("embed_avg", embed * 2)
        self.register_buffer("embed", embed)


class RefLayer(nn.Module):
    def __init__(self, k: int, dim: int, heads: int = 1):
        super().__init__()
        self._codebook = RefCodebook(k, dim, heads)


class RefRVQ(nn.Module):
    def __init__(self, g: int, k: int, dim: int, heads: int = 1, project_to: int | None = None):
        super().__init__()
        self.layers = nn.ModuleList(
            RefLayer(k, dim if project_to is None else project_to, heads) for _ in range(g)
        )
        if project_to is not None:
            self.project_in = nn.Linear(dim, project_to)


def write_checkpoint(
    root: Path, *, act_scale: float = 1.0, fmt: str = "pt", seed: int = 0, dec_hidden: int = HIDDEN, **vq_kw
) -> tuple[Path, dict]:
    """A miniVLA VQ folder with random weights; returns it and the reference modules."""
    torch.manual_seed(seed)
    ref = {
        "encoder": RefMLP(T * D, LATENT),
        "decoder": RefMLP(LATENT, T * D, hidden=dec_hidden),
        "vq_embedding": RefRVQ(G, K, LATENT, **vq_kw),
        "act_scale": act_scale,
    }
    with torch.no_grad():  # codes at the encoder's scale, each group finer (as a trained RVQ's are)
        z = ref["encoder"](torch.rand(G * K, T * D) * 2 - 1)  # (G*K, latent)
        for g, layer in enumerate(ref["vq_embedding"].layers):
            book = layer._codebook.embed
            if book.shape[-1] == LATENT:
                centre = z.mean(0) if g == 0 else 0.0
                book.copy_(((z[g * K : (g + 1) * K] - z.mean(0)) * 0.5**g + centre).expand_as(book))
    params = [p for m in ("encoder", "decoder") for p in ref[m].parameters()]
    opt = torch.optim.Adam(params, lr=1e-3, weight_decay=1e-4)
    sum(p.sum() for p in params).backward()
    opt.step()  # a real optimizer state (step counters, moments) in the checkpoint
    (root / "checkpoints").mkdir(parents=True)
    blob = {m: ref[m].state_dict() for m in ("encoder", "decoder", "vq_embedding")}
    if fmt == "pt":
        torch.save({**blob, "optimizer": opt.state_dict()}, root / "checkpoints" / "model.pt")
    else:
        flat = {f"{m}.{k}": v.contiguous() for m, sd in blob.items() for k, v in sd.items()}
        save_file(flat, str(root / "checkpoints" / "model.safetensors"))
    config = {
        "input_dim_w": D, "input_dim_h": T, "n_latent_dims": LATENT, "vqvae_n_embed": K, "vqvae_groups": G,
        "eval": False, "device": "cuda", "load_dir": None, "encoder_loss_multiplier": 1.0, "act_scale": act_scale,
    }  # fmt: skip
    (root / "config.json").write_text(json.dumps(config, indent=4))
    return root, ref


def codebooks(ref: dict) -> torch.Tensor:
    return torch.stack([layer._codebook.embed[0] for layer in ref["vq_embedding"].layers])  # (G, K, latent)


def to_theirs(x: torch.Tensor, unit: bool) -> torch.Tensor:
    """Our canonical chunks (gripper -1 / +1) in their input units (gripper 0 / 1 when ``unit``)."""
    x = x.clone()
    if unit:
        x[..., GRIPPER] = (x[..., GRIPPER] + 1) / 2
    return x


@torch.no_grad()
def reference_codes(ref: dict, chunks: torch.Tensor, unit: bool) -> torch.Tensor:
    """Their get_code: x / act_scale, flatten (N T A -> N (T A)), encoder, residual nearest codes (cdist)."""
    x = to_theirs(chunks, unit) / ref["act_scale"]
    residual = ref["encoder"](x.reshape(x.shape[0], -1))
    codes = []
    for book in codebooks(ref):
        idx = torch.cdist(residual, book).argmin(dim=1)
        residual = residual - book[idx]
        codes.append(idx)
    return torch.stack(codes, dim=1)


@torch.no_grad()
def reference_decode(ref: dict, codes: torch.Tensor, unit: bool) -> torch.Tensor:
    """Their draw_code_forward + get_action_from_latent, back in our units, then our decode contract."""
    books = codebooks(ref)
    latent = sum(books[g][codes[:, g]] for g in range(G))
    y = (ref["decoder"](latent) * ref["act_scale"]).reshape(-1, T, D)
    if unit:
        y[..., GRIPPER] = 2 * y[..., GRIPPER] - 1
    return canonicalize(y, (GRIPPER,))


def chunks(n: int = 64, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = (torch.rand(n, T, D, generator=g) * 2 - 1).clamp(-1, 1)
    x[..., GRIPPER] = torch.where(torch.rand(n, T, generator=g) > 0.5, 1.0, -1.0)
    return x


def test_signed_import_is_bit_exact(tmp_path):
    root, ref = write_checkpoint(tmp_path / "vq")
    tok = import_minivla_vq(root, gripper_dims=[GRIPPER], gripper_convention="signed")
    c = tok.config
    assert (c.chunk_size, c.action_dim, c.num_quantizers, c.codebook_size, c.latent_dim) == (
        T,
        D,
        G,
        K,
        LATENT,
    )
    assert c.encoder_hidden == [HIDDEN, HIDDEN] and c.decay == 0.8 and c.commitment_weight == 5.0
    assert torch.equal(tok.encoder[2].weight, ref["encoder"].encoder[2].weight)
    assert torch.equal(tok.decoder[4].bias, ref["decoder"].fc.bias)
    assert torch.equal(tok.rvq.cluster_size[1], ref["vq_embedding"].layers[1]._codebook.cluster_size[0])
    x = chunks()
    ids = tok.encode(x).ids
    want = reference_codes(ref, x, unit=False)
    assert torch.equal(ids, want)
    assert len(torch.unique(ids[:, 0])) > 3  # the batch exercises several codes, not one
    dec = tok.decode(ids)
    assert bool(dec.valid.all())
    assert torch.equal(dec.actions, reference_decode(ref, ids, unit=False))


@pytest.mark.parametrize("fmt", ["pt", "safetensors"])
def test_unit_gripper_and_act_scale_are_folded(tmp_path, fmt):
    root, ref = write_checkpoint(tmp_path / "vq", act_scale=1.7, fmt=fmt)
    tok = import_minivla_vq(root, gripper_dims=[GRIPPER])  # "unit": miniVLA's 0 / 1 gripper
    x = chunks(200)
    ids = tok.encode(x).ids
    assert torch.equal(ids, reference_codes(ref, x, unit=True))
    # Their function in our units: the fold is exact in real arithmetic; in float32 it moves results by
    # ~1e-7 relative (the folded weights round once).
    dec = tok.decode(ids)
    torch.testing.assert_close(dec.actions, reference_decode(ref, ids, unit=True), atol=1e-5, rtol=1e-5)
    # Without the fold the gripper input would be read 0 / 1 as -1 / +1: the codes differ.
    signed = import_minivla_vq(root, gripper_dims=[GRIPPER], gripper_convention="signed")
    assert not torch.equal(signed.encode(x).ids, ids)


def test_saved_artifact_round_trips_and_token_ids(tmp_path):
    root, ref = write_checkpoint(tmp_path / "vq")
    stats_file = tmp_path / "dataset_statistics.json"
    stats = {"bridge_dataset": {"action": {
        "q01": [-0.5, -0.2, 0.0], "q99": [0.5, 0.4, 1.0], "mask": [True, True, False], "mean": [0, 0, 0.5]},
        "num_transitions": 10}}  # fmt: skip
    stats_file.write_text(json.dumps(stats))
    out = run_import(
        MinivlaInteropConfig(
            import_from=str(root), output_dir=str(tmp_path / "ours"), dataset_statistics=str(stats_file),
            gripper_dims=[GRIPPER],
        )
    )  # fmt: skip
    tok = ActionTokenizer.from_pretrained(out)
    assert tok.config.type == "vqvae"
    torch.testing.assert_close(tok.stats.q01, torch.tensor([-0.5, -0.2, 0.0]))
    raw = torch.tensor([[[0.0, 0.1, 1.0]] * T, [[0.5, -0.2, 0.0]] * T])  # raw actions, gripper 0 / 1
    x = tok.normalize(raw)  # (0 - -0.5) / 1 * 2 - 1 = 0; gripper 1 -> +1
    assert x[0, 0].tolist() == pytest.approx([0.0, 2 * 0.3 / 0.6 - 1, 1.0])
    ids = tok.encode(x).ids
    assert torch.equal(ids, reference_codes(ref, x, unit=True))
    # miniVLA's LM ids: code c -> len(tokenizer) - 1 - c (code 0 is the last id), and back.
    lm = minivla_token_ids(ids, 151_665)
    assert int(minivla_token_ids(torch.tensor([[0]]), 151_665)) == 151_664
    assert torch.equal(codes_from_minivla_token_ids(lm, 151_665), ids)
    bad = codes_from_minivla_token_ids(
        torch.tensor([[151_665 - 1 - K] * G]), 151_665
    )  # one id below the range
    assert not bool(tok.decode(bad).valid.any())


def test_openvla_statistics_checks(tmp_path):
    path = tmp_path / "s.json"
    path.write_text(
        json.dumps({"a": {"action": {"q01": [0, 0, 0.1], "q99": [1, 2, 0.9], "mask": [True, False, False]}}})
    )
    with pytest.raises(ValueError, match=r"leaves dims \[1, 2\] unnormalized, but gripper_dims are \[2\]"):
        read_openvla_statistics(path, gripper_dims=(GRIPPER,))
    path.write_text(json.dumps({"a": {"action": {"q01": [0, 0, 0.1], "q99": [1, 2, 0.9]}}, "b": {}}))
    with pytest.raises(ValueError, match=r"holds \['a', 'b'\]: pass the dataset key"):
        read_openvla_statistics(path, gripper_dims=(GRIPPER,))
    st = read_openvla_statistics(path, "a", gripper_dims=(GRIPPER,))
    assert isinstance(st, ActionStats)
    assert st.q01.tolist() == [0, 0, 0] and st.q99.tolist() == [1, 2, 1]  # gripper fixed to (0, 1)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"heads": 2}, r"_codebook\.embed holds 2 codebooks per layer; ours has one"),
        ({"project_to": 6}, r"'vq_embedding\.project_in\.weight' is a layer our VQ-VAE does not have"),
        ({"dec_hidden": 7}, r"decoder hidden widths \[7, 7\] do not mirror the encoder's \[10, 10\]"),
    ],
)
def test_architecture_mismatch_is_one_line(tmp_path, kwargs, message):
    root, _ = write_checkpoint(tmp_path / "vq", **kwargs)
    with pytest.raises(ValueError, match=message) as err:
        import_minivla_vq(root, gripper_dims=[GRIPPER])
    assert "\n" not in str(err.value)


def test_config_mismatch_and_missing_files(tmp_path):
    root, _ = write_checkpoint(tmp_path / "vq")
    cfg = json.loads((root / "config.json").read_text())
    (root / "config.json").write_text(json.dumps({**cfg, "vqvae_n_embed": 256}))
    with pytest.raises(ValueError, match=r"vqvae_n_embed=256 but the checkpoint's codebook size is 16"):
        import_minivla_vq(root, gripper_dims=[GRIPPER])
    (root / "config.json").write_text(json.dumps({**cfg, "input_dim_h": 8}))
    with pytest.raises(ValueError, match=r"input_dim_h \* input_dim_w = 8 \* 3, but the encoder takes 12"):
        import_minivla_vq(root, gripper_dims=[GRIPPER])
    with pytest.raises(FileNotFoundError, match="no such directory"):
        import_minivla_vq(tmp_path / "nope")
    (root / "checkpoints" / "model.pt").unlink()
    with pytest.raises(
        FileNotFoundError, match=r"no checkpoints/model\.pt or checkpoints/model\.safetensors"
    ):
        import_minivla_vq(root)


def test_pickled_code_is_refused(tmp_path):
    root, _ = write_checkpoint(tmp_path / "vq")
    torch.save(
        {"encoder": {"x": np.float64}}, root / "checkpoints" / "model.pt"
    )  # a global weights_only refuses
    with pytest.raises(ValueError, match="not a weights-only torch checkpoint"):
        import_minivla_vq(root)


def test_cli_parses_and_imports(tmp_path, monkeypatch, capsys):
    """The CLI's parser path (LeRobot's parser.wrap on run_import, as main() calls it) in this process."""
    from lerobot.configs import parser

    from lerobot_salt.scripts import run_cli

    root, ref = write_checkpoint(tmp_path / "vq", act_scale=2.0)
    stats_file = tmp_path / "dataset_statistics.json"
    stats_file.write_text(
        json.dumps({"x": {"action": {"q01": [-1, -1, 0], "q99": [1, 1, 1], "mask": [1, 1, 0]}}})
    )
    out = tmp_path / "ours"
    argv = [
        "lerobot-salt-minivla-interop", f"--import_from={root}", f"--dataset_statistics={stats_file}",
        f"--gripper_dims=[{GRIPPER}]", f"--output_dir={out}",
    ]  # fmt: skip
    monkeypatch.setattr(sys, "argv", argv)
    run_cli(parser.wrap()(run_import))
    tok = ActionTokenizer.from_pretrained(out)
    x = chunks(32, seed=3)
    assert torch.equal(tok.encode(x).ids, reference_codes(ref, x, unit=True))
    monkeypatch.setattr(sys, "argv", [*argv[:1], f"--import_from={tmp_path / 'missing'}", *argv[2:]])
    capsys.readouterr()
    with pytest.raises(SystemExit) as done:
        run_cli(parser.wrap()(run_import))
    err = capsys.readouterr().err
    assert done.value.code == 1 and err.count("\n") == 1 and err.startswith("error: ")
    assert "missing: no such directory" in err and not (tmp_path / "missing").exists()
