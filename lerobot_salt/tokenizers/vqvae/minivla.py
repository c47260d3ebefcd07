r"""Interop with miniVLA (openvla-mini): import its VQ action tokenizer as a lerobot-salt VQ-VAE tokenizer.

**The format** (openvla-mini's ``vla-scripts/pretrain_vq.py`` writes it with VQ-BeT's ``VqVae`` and a
vector-quantize-pytorch ``ResidualVQ``; ``prismatic/vla/action_tokenizer.py::VQActionTokenizer`` reads it,
e.g. ``vq/pretrain_modvq+mx-bridge_dataset+fach-7+ng-7+nemb-256+nlatent-512`` for Bridge)::

    <vq dir>/config.json          {"input_dim_h": T, "input_dim_w": D, "n_latent_dims": 512,
                                   "vqvae_n_embed": K, "vqvae_groups": G, "act_scale": 1.0, ...}
    <vq dir>/checkpoints/model.pt torch.save({"encoder": ..., "decoder": ..., "vq_embedding": ...,
                                              "optimizer": ...})  (state dicts; the optimizer's is not read)

A flattened copy of that dict (``encoder.encoder.0.weight``, ...) in ``checkpoints/model.safetensors`` is
read too. The ``.pt`` file is read with ``torch.load(weights_only=True)``: it never runs code.

**The architecture.** VQ-BeT's ``EncoderMLP`` is ``encoder = [Linear(in, h), ReLU, (Linear(h, h), ReLU) x n]``
then ``fc = Linear(h, out)``, for both the encoder (T*D -> latent) and the decoder (latent -> T*D); the
residual VQ has G layers of one Euclidean codebook of K codes each, decay 0.8, no projection. That is
:class:`~lerobot_salt.tokenizers.vqvae.VQVAETokenizer` with ``encoder_hidden = [h] * (n + 1)`` (ours mirrors
the encoder's widths in the decoder; theirs uses the same constant width, so the two agree). Chunks are
flattened time-major (``N T A -> N (T A)``) in both. The state-dict mapping (i = 0..n)::

    theirs                                         ours                      shape
    encoder.encoder.{2i}.weight / .bias            encoder.{2i}.*            (h, in) / (h,)
    encoder.fc.weight / .bias                      encoder.{2n+2}.*          (latent, h)
    decoder.encoder.{2i}.* , decoder.fc.*          decoder.{2i}.*, decoder.{2n+2}.*
    vq_embedding.layers.{g}._codebook.embed        rvq.codebooks[g]          (1, K, latent) -> (K, latent)
    vq_embedding.layers.{g}._codebook.embed_avg    rvq.embed_avg[g]          (1, K, latent)
    vq_embedding.layers.{g}._codebook.cluster_size rvq.cluster_size[g]       (1, K)
    vq_embedding.layers.{g}._codebook.initted      rvq.initted               (1,)  (all groups)
    vq_embedding.freeze_codebook                   (not kept: a training switch)
    optimizer                                      (not read)

Anything else (a ``project_in`` / ``project_out`` projection to another codebook width, several codebooks
per layer, affine codebook statistics, widths that do not chain, shapes that disagree with config.json) is
a layer our VQ-VAE does not have: the import refuses it with one line naming the key or the mismatch.
Training-only settings take miniVLA's values: EMA decay 0.8, commitment 5.0 (``VqVae.vqvae_update``'s
``vq_loss * 5``), no k-means init and no dead-code re-seeding (vector-quantize-pytorch's defaults).

**Inputs and units** (what must agree for the ids to mean the same thing). miniVLA feeds the VQ actions
normalized by OpenVLA's ``BOUNDS_Q99`` (``2 (x - q01) / (q99 - q01 + 1e-8) - 1``, clipped: our map, up to
that 1e-8) on every dim its ``dataset_statistics.json`` masks True, and the gripper *unnormalized*: Bridge's
binarized 0 (closed) / 1 (open). Ours feeds the gripper as -1 / +1. With ``gripper_convention="unit"`` (the
default, miniVLA's pipeline) the import folds ``g_theirs = (g_ours + 1) / 2`` into the encoder's first layer
and its inverse into the decoder's last, and likewise ``act_scale`` (their encoder divides by it, their
decoder multiplies): the imported tokenizer computes their function exactly in real arithmetic (floats:
within ~1e-6, see tests/tokenizers/test_minivla_interop.py); ``"signed"`` copies the weights bit for bit
(a checkpoint trained on -1 / +1 grippers, ``act_scale`` 1). The statistics come from miniVLA's
``dataset_statistics.json`` (:func:`read_openvla_statistics`) or a LeRobot dataset.

**LM token ids.** miniVLA writes code ``c`` of any group as LM token ``len(tokenizer) - 1 - c`` (the last K
ids of Qwen2.5's vocabulary with its extra tokens; :func:`minivla_token_ids`); our ids are the codes
themselves, which ``salt_minivla`` maps to its own action tokens. :func:`codes_from_minivla_token_ids`
turns miniVLA's generated tokens into ids this tokenizer decodes.

    lerobot-salt-minivla-interop --import_from=vq/pretrain_modvq+mx-bridge_dataset+fach-7+ng-7+nemb-256+nlatent-512 \
        --dataset_statistics=minivla/dataset_statistics.json --output_dir=outputs/minivla_vq

Axis letters: T chunk steps, D action dims, G residual groups, K codes per group, B batch.
"""

import json
import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from lerobot_salt.data.reading import ActionDatasetConfig
from lerobot_salt.tokenizers.normalization import ActionStats
from lerobot_salt.tokenizers.vqvae import VQVAEConfig, VQVAETokenizer

if __name__ == "__main__":  # `python -m`: run the package's copy (the one the tokenizer registry imported)
    from lerobot_salt.tokenizers.vqvae import minivla

    minivla.main()
    raise SystemExit(0)

logger = logging.getLogger(__name__)

CONFIG_NAME = "config.json"
CHECKPOINT_NAMES = ("checkpoints/model.pt", "checkpoints/model.safetensors")
GRIPPER_CONVENTIONS = ("unit", "signed")
# miniVLA's training-only settings (see the module docstring).
MINIVLA_DECAY, MINIVLA_COMMITMENT = 0.8, 5.0
_CODEBOOK_KEY = re.compile(r"vq_embedding\.layers\.(\d+)\._codebook\.(embed|embed_avg|cluster_size|initted)")


class MinivlaVQ(NamedTuple):
    """A miniVLA VQ checkpoint as read from disk (nothing checked against our architecture yet)."""

    config: dict[str, Any]  # config.json
    state: dict[str, torch.Tensor]  # flat ``encoder.*`` / ``decoder.*`` / ``vq_embedding.*`` tensors
    checkpoint: Path


# ----------------------------------------------------------------- reading
def _flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(tree, dict):
        return {prefix[:-1]: tree}
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        flat.update(_flatten(value, f"{prefix}{key}."))
    return flat


def read_minivla_vq(directory: str | os.PathLike) -> MinivlaVQ:
    """Read ``config.json`` and ``checkpoints/model.pt`` (or ``.safetensors``) of a miniVLA VQ directory.

    Raises:
        FileNotFoundError: no such directory, or no config / checkpoint in it.
        ValueError: a config that is not a JSON object, or a checkpoint that is not a dict of state dicts.
    """
    root = Path(directory)
    if not root.is_dir():
        raise FileNotFoundError(
            f"{root}: no such directory (expected a miniVLA VQ folder with {CONFIG_NAME})"
        )
    if not (root / CONFIG_NAME).is_file():
        raise FileNotFoundError(
            f"{root}: no {CONFIG_NAME}; is this a miniVLA VQ folder (vq/pretrain_vq+...)?"
        )
    try:
        config = json.loads((root / CONFIG_NAME).read_text())
    except ValueError as e:
        raise ValueError(f"{root / CONFIG_NAME} is not valid JSON ({e})") from e
    if not isinstance(config, dict):
        raise ValueError(f"{root / CONFIG_NAME} is not a JSON object")
    found = [root / name for name in CHECKPOINT_NAMES if (root / name).is_file()]
    if not found:
        raise FileNotFoundError(f"{root}: no {' or '.join(CHECKPOINT_NAMES)}")
    path = found[0]
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        flat = dict(load_file(str(path)))
    else:
        try:
            tree = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # pickle / zip errors, or an object weights_only refuses
            raise ValueError(f"{path}: not a weights-only torch checkpoint ({type(e).__name__}: {e})") from e
        if not isinstance(tree, dict):
            raise ValueError(f"{path}: expected a dict of state dicts, got {type(tree).__name__}")
        tree = {k: v for k, v in tree.items() if k != "optimizer"}  # Adam's state: not part of the model
        flat = _flatten(tree)
    for key, value in flat.items():
        if not isinstance(value, torch.Tensor):
            raise ValueError(f"{path}: {key!r} is a {type(value).__name__}, not a tensor")
    return MinivlaVQ(config=config, state=flat, checkpoint=path)


def read_openvla_statistics(
    path: str | os.PathLike, key: str | None = None, gripper_dims: tuple[int, ...] = (6,)
) -> ActionStats:
    """Action statistics from an OpenVLA / miniVLA ``dataset_statistics.json`` (``{name: {"action": ...}}``).

    ``q01`` / ``q99`` are taken as they are on the dims the file's ``mask`` normalizes; the unnormalized dims
    (mask False) must be exactly ``gripper_dims``, whose statistics become our fixed (0, 1).

    Raises:
        FileNotFoundError / ValueError: no file, no ``key`` (or several datasets and no ``key``), missing
            fields, or a mask that disagrees with ``gripper_dims``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (expected miniVLA's dataset_statistics.json)")
    raw = json.loads(path.read_text())
    if not isinstance(raw, dict) or not raw:
        raise ValueError(f"{path}: expected {{dataset name: {{'action': {{'q01', 'q99', ...}}}}}}")
    if key is None:
        if len(raw) != 1:
            raise ValueError(f"{path} holds {sorted(raw)}: pass the dataset key (--dataset_key)")
        key = next(iter(raw))
    if key not in raw:
        raise ValueError(f"{path}: no dataset {key!r}; it holds {sorted(raw)}")
    action = (raw[key] or {}).get("action") if isinstance(raw[key], dict) else None
    if not isinstance(action, dict) or "q01" not in action or "q99" not in action:
        raise ValueError(f"{path}: {key}.action has no q01 / q99")
    q01 = torch.tensor(action["q01"], dtype=torch.float32)
    q99 = torch.tensor(action["q99"], dtype=torch.float32)
    if "mask" in action:
        unnormalized = [d for d, m in enumerate(action["mask"]) if not m]
        if unnormalized != sorted(gripper_dims):
            raise ValueError(
                f"{path}: {key}.action.mask leaves dims {unnormalized} unnormalized, but gripper_dims are "
                f"{sorted(gripper_dims)}: only gripper dims may be (pass --gripper_dims={unnormalized})"
            )
    for g in gripper_dims:
        if not 0 <= g < q01.numel():
            raise ValueError(f"gripper_dims {list(gripper_dims)} out of range for {q01.numel()} action dims")
        q01[g], q99[g] = 0.0, 1.0
    return ActionStats(q01=q01, q99=q99, gripper_dims=tuple(gripper_dims))


# ----------------------------------------------------------------- mapping
def _mlp_layers(state: dict[str, torch.Tensor], part: str) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """The (weight, bias) pairs of one VQ-BeT ``EncoderMLP`` in order: ``encoder.{0,2,..}`` then ``fc``."""
    pattern = re.compile(rf"{part}\.encoder\.(\d+)\.(weight|bias)")
    linear = sorted({int(m.group(1)) for k in state if (m := pattern.fullmatch(k))})
    if linear != list(range(0, 2 * len(linear), 2)):
        raise ValueError(
            f"{part}: Linear layers at {part}.encoder.{linear}, expected 0, 2, 4, ... (Linear, ReLU pairs)"
        )
    names = [f"{part}.encoder.{i}" for i in linear] + [f"{part}.fc"]
    layers = []
    for name in names:
        if f"{name}.weight" not in state or f"{name}.bias" not in state:
            raise ValueError(f"missing {name}.weight / {name}.bias: not a VQ-BeT EncoderMLP")
        layers.append((state[f"{name}.weight"], state[f"{name}.bias"]))
    for (w0, _), (w1, _), name in zip(layers[:-1], layers[1:], names[1:], strict=True):
        if w1.shape[1] != w0.shape[0]:
            raise ValueError(
                f"{name}.weight takes {w1.shape[1]} inputs but the layer before has {w0.shape[0]}"
            )
    return layers


def _expected(config: dict[str, Any], name: str, found: int, what: str) -> None:
    if name in config and int(config[name]) != found:
        raise ValueError(f"{CONFIG_NAME} has {name}={config[name]} but the checkpoint's {what} is {found}")


def minivla_to_vqvae(
    vq: MinivlaVQ,
    gripper_dims: tuple[int, ...] | list[int] = (6,),
    gripper_convention: str = "unit",
) -> tuple[VQVAEConfig, dict[str, torch.Tensor]]:
    """Our config and model state (without statistics) for a miniVLA VQ checkpoint, or a one-line refusal.

    Raises:
        ValueError: an architecture our VQ-VAE does not have (the message names the key or the mismatch), a
            config.json that disagrees with the weights, or an unknown ``gripper_convention``.
    """
    if gripper_convention not in GRIPPER_CONVENTIONS:
        raise ValueError(
            f"gripper_convention={gripper_convention!r} is not one of {list(GRIPPER_CONVENTIONS)}"
        )
    state, config = vq.state, vq.config
    mlp_keys = re.compile(r"(encoder|decoder)\.(encoder\.\d+|fc)\.(weight|bias)")
    for key in state:
        if not (
            mlp_keys.fullmatch(key) or _CODEBOOK_KEY.fullmatch(key) or key == "vq_embedding.freeze_codebook"
        ):
            raise ValueError(
                f"{vq.checkpoint}: {key!r} is a layer our VQ-VAE does not have "
                "(only VQ-BeT EncoderMLPs and a projection-free Euclidean ResidualVQ import)"
            )
    enc, dec = _mlp_layers(state, "encoder"), _mlp_layers(state, "decoder")
    hidden = [int(w.shape[0]) for w, _ in enc[:-1]]
    dec_hidden = [int(w.shape[0]) for w, _ in dec[:-1]]
    if dec_hidden != hidden[::-1]:
        raise ValueError(
            f"decoder hidden widths {dec_hidden} do not mirror the encoder's {hidden} (our decoder mirrors it)"
        )
    flat, latent = int(enc[0][0].shape[1]), int(enc[-1][0].shape[0])
    if int(dec[0][0].shape[1]) != latent or int(dec[-1][0].shape[0]) != flat:
        raise ValueError(
            f"decoder maps {dec[0][0].shape[1]} -> {dec[-1][0].shape[0]}, expected latent {latent} -> {flat}"
        )
    for name in ("input_dim_h", "input_dim_w"):
        if name not in config:
            raise ValueError(f"{CONFIG_NAME} has no {name} (the chunk shape T x D)")
    t, d = int(config["input_dim_h"]), int(config["input_dim_w"])
    if t * d != flat:
        raise ValueError(
            f"{CONFIG_NAME} has input_dim_h * input_dim_w = {t} * {d}, but the encoder takes {flat}"
        )
    _expected(config, "n_latent_dims", latent, "latent width")
    if "hidden_dim" in config and any(h != int(config["hidden_dim"]) for h in hidden):
        raise ValueError(
            f"{CONFIG_NAME} has hidden_dim={config['hidden_dim']}, the encoder has widths {hidden}"
        )

    groups = sorted({int(m.group(1)) for k in state if (m := _CODEBOOK_KEY.fullmatch(k))})
    if not groups or groups != list(range(len(groups))):
        raise ValueError(f"vq_embedding: codebook layers {groups}, expected 0..G-1")
    codebooks, embed_avg, cluster_size, initted = [], [], [], []
    for g in groups:
        key = f"vq_embedding.layers.{g}._codebook"
        if f"{key}.embed" not in state:
            raise ValueError(f"missing {key}.embed")
        embed = state[f"{key}.embed"]
        if embed.ndim == 3 and embed.shape[0] != 1:
            raise ValueError(f"{key}.embed holds {embed.shape[0]} codebooks per layer; ours has one")
        embed = embed.reshape(embed.shape[-2:]) if embed.ndim == 3 else embed
        if embed.ndim != 2 or embed.shape[1] != latent:
            raise ValueError(
                f"{key}.embed has shape {tuple(state[f'{key}.embed'].shape)}, expected (1, K, {latent})"
            )
        k = int(embed.shape[0])
        codebooks.append(embed.float())
        embed_avg.append(state.get(f"{key}.embed_avg", embed).reshape(k, latent).float())
        cluster_size.append(state.get(f"{key}.cluster_size", torch.ones(k)).reshape(k).float())
        initted.append(bool(state.get(f"{key}.initted", torch.ones(1)).bool().all()))
    ks = {int(c.shape[0]) for c in codebooks}
    if len(ks) != 1:
        raise ValueError(
            f"vq_embedding: codebook sizes differ across layers ({sorted(ks)}); ours share one K"
        )
    k = ks.pop()
    _expected(config, "vqvae_n_embed", k, "codebook size")
    _expected(config, "vqvae_groups", len(groups), "number of residual layers")
    if not all(initted):
        raise ValueError(
            "vq_embedding: a codebook was never initialised (initted False): an untrained checkpoint"
        )

    ours = VQVAEConfig(
        chunk_size=t, action_dim=d, gripper_dims=list(gripper_dims), num_quantizers=len(groups),
        codebook_size=k, latent_dim=latent, encoder_hidden=hidden, decay=MINIVLA_DECAY,
        commitment_weight=MINIVLA_COMMITMENT, kmeans_init=False, threshold_dead_code=0.0,
    )  # fmt: skip
    enc, dec = _fold_units(
        enc, dec, t, d, tuple(gripper_dims), gripper_convention, float(config.get("act_scale", 1.0))
    )
    model: dict[str, torch.Tensor] = {}
    for part, layers in (("encoder", enc), ("decoder", dec)):
        for i, (w, b) in enumerate(layers):
            model[f"{part}.{2 * i}.weight"], model[f"{part}.{2 * i}.bias"] = w.float(), b.float()
    model["rvq.codebooks"] = torch.stack(codebooks)  # (G, K, latent)
    model["rvq.embed_avg"] = torch.stack(embed_avg)  # (G, K, latent)
    model["rvq.cluster_size"] = torch.stack(cluster_size)  # (G, K)
    model["rvq.initted"] = torch.tensor(True)
    return ours, model


def _fold_units(
    enc: list[tuple[torch.Tensor, torch.Tensor]],
    dec: list[tuple[torch.Tensor, torch.Tensor]],
    t: int,
    d: int,
    gripper_dims: tuple[int, ...],
    convention: str,
    act_scale: float,
) -> tuple[list[tuple[torch.Tensor, torch.Tensor]], list[tuple[torch.Tensor, torch.Tensor]]]:
    """Fold their input and output units into the first encoder layer and the last decoder layer.

    Input ``x_theirs = (a x_ours + c) / act_scale``, output ``y_ours = (act_scale y_theirs - c) / a``, with
    a = 1/2, c = 1/2 on gripper dims under the ``"unit"`` convention (a = 1, c = 0 elsewhere).

    With a = 1, c = 0 and act_scale 1 the weights are returned untouched (bit for bit).
    """
    a, c = torch.ones(d, dtype=torch.float64), torch.zeros(d, dtype=torch.float64)
    if convention == "unit":
        a[list(gripper_dims)], c[list(gripper_dims)] = 0.5, 0.5
    if bool((a == 1).all()) and bool((c == 0).all()) and act_scale == 1.0:
        return enc, dec
    a, c = a.repeat(t), c.repeat(t)  # (T*D,), time-major like the flattened chunk
    (w0, b0), (wl, bl) = enc[0], dec[-1]
    w0d, wld = w0.double(), wl.double()  # folded in float64, rounded once to our float32
    first = ((w0d * (a / act_scale)).float(), (b0.double() + w0d @ (c / act_scale)).float())
    last = (((act_scale / a)[:, None] * wld).float(), ((act_scale * bl.double() - c) / a).float())
    return [first, *enc[1:]], [*dec[:-1], last]


def import_minivla_vq(
    directory: str | os.PathLike,
    *,
    stats: ActionStats | None = None,
    gripper_dims: tuple[int, ...] | list[int] = (6,),
    gripper_convention: str = "unit",
) -> VQVAETokenizer:
    """A miniVLA VQ folder as a :class:`VQVAETokenizer` (in eval mode), ``stats`` as its normalization.

    Args:
        directory: the VQ folder (``config.json``, ``checkpoints/model.pt``).
        stats: the statistics raw actions get before encoding (:func:`read_openvla_statistics` gives
            miniVLA's); None: identity, for callers that normalize themselves.
        gripper_dims: binary gripper dims (Bridge: [6]).
        gripper_convention: ``"unit"`` (the checkpoint saw grippers as 0 / 1, miniVLA's pipeline) or
            ``"signed"`` (as -1 / +1); see the module docstring.

    Raises:
        FileNotFoundError / ValueError: see :func:`read_minivla_vq` and :func:`minivla_to_vqvae`.
    """
    config, model = minivla_to_vqvae(read_minivla_vq(directory), gripper_dims, gripper_convention)
    if stats is not None and stats.action_dim != config.action_dim:
        raise ValueError(f"stats have {stats.action_dim} dims, the checkpoint's actions {config.action_dim}")
    tok = VQVAETokenizer(config, stats)
    tok.load_state_dict({**model, "stats_q01": tok.stats_q01, "stats_q99": tok.stats_q99}, strict=True)
    return tok.eval()


def minivla_token_ids(codes: torch.Tensor, tokenizer_len: int) -> torch.Tensor:
    """Our ids (codes, (B, G)) as miniVLA's LM token ids: ``tokenizer_len - 1 - code`` (its VQActionTokenizer)."""
    return tokenizer_len - 1 - codes


def codes_from_minivla_token_ids(token_ids: torch.Tensor, tokenizer_len: int) -> torch.Tensor:
    """Our ids (B, G) from miniVLA's LM token ids; out-of-range tokens stay out of range (decode flags them)."""
    return tokenizer_len - 1 - token_ids


# ----------------------------------------------------------------- CLI
@dataclass
class MinivlaInteropConfig:
    """``--import_from=<miniVLA VQ folder>``, ``--output_dir``, and where the statistics come from.

    Statistics: ``--dataset_statistics=<miniVLA dataset_statistics.json>`` (with ``--dataset_key`` when it
    holds several datasets; the statistics miniVLA normalized with) or ``--dataset.root=<LeRobot dataset>``
    (computed on its actions at q01 / q99).
    """

    import_from: str = ""
    output_dir: str = ""
    dataset_statistics: str | None = None
    dataset_key: str | None = None
    # The LeRobot dataset an import may take its statistics from (instead of --dataset_statistics).
    dataset: ActionDatasetConfig = field(default_factory=ActionDatasetConfig)
    gripper_dims: list[int] = field(default_factory=lambda: [6])
    # "unit": the checkpoint saw grippers as 0 / 1 (miniVLA's pipeline); "signed": as -1 / +1.
    gripper_convention: str = "unit"


def run_import(cfg: MinivlaInteropConfig) -> Path:
    """What the CLI does; returns the directory written."""
    if not cfg.import_from or not cfg.output_dir:
        raise ValueError("--import_from=<miniVLA VQ folder> and --output_dir are required")
    if (cfg.dataset_statistics is None) == (cfg.dataset.root is None):
        raise ValueError(
            "pass exactly one of --dataset_statistics=<miniVLA dataset_statistics.json> or "
            "--dataset.root=<LeRobot dataset> (the normalization statistics)"
        )
    vq = read_minivla_vq(cfg.import_from)  # fails before the statistics are read
    minivla_to_vqvae(vq, cfg.gripper_dims, cfg.gripper_convention)
    if cfg.dataset_statistics is not None:
        stats = read_openvla_statistics(cfg.dataset_statistics, cfg.dataset_key, tuple(cfg.gripper_dims))
    else:
        from lerobot_salt.data.reading import check_dataset_dir, load_episodes
        from lerobot_salt.tokenizers.chunking import locate_in_episodes
        from lerobot_salt.tokenizers.normalization import compute_action_stats

        check_dataset_dir(cfg.dataset.root)
        episodes = load_episodes(cfg.dataset.repo_id, cfg.dataset.root, action_key=cfg.dataset.action_key)
        stats = compute_action_stats(
            np.concatenate([ep.actions for ep in episodes]),
            tuple(cfg.gripper_dims),
            locate=locate_in_episodes(episodes),
        )
    tok = import_minivla_vq(
        cfg.import_from, stats=stats, gripper_dims=cfg.gripper_dims, gripper_convention=cfg.gripper_convention
    )
    out = tok.save_pretrained(cfg.output_dir)
    c = tok.config
    logger.info(
        "imported %s: %d x %d chunks, %d groups of %d codes, latent %d, hidden %s; saved to %s",
        vq.checkpoint, c.chunk_size, c.action_dim, c.num_quantizers, c.codebook_size, c.latent_dim,
        c.encoder_hidden, out,
    )  # fmt: skip
    return out


def main() -> None:
    """``lerobot-salt-minivla-interop`` (LeRobot's parser and logging, like every CLI here)."""
    from lerobot.configs import parser
    from lerobot.utils.utils import init_logging

    from lerobot_salt.scripts import run_cli

    init_logging()
    run_cli(parser.wrap()(run_import))
