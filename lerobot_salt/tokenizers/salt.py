"""SALT: a residual VQ-VAE trained with a language-alignment loss through a frozen causal LM.

The objective (SALT paper, Sec. 3) for a batch of episodes is

    L = L_recon + L_VQ + lambda * L_align

where ``L_recon + L_VQ`` is the VQ-VAE's own loss over *every* chunk (masked L1 + commitment [+ codebook]) and
``L_align`` is the cross-entropy of the episode's instruction under a frozen LM given the episode's quantized
latents as a soft prefix::

    episode chunks (N, T, D) --encoder--> z (N, H) --residual VQ (STE)--> q_i = sum_g c_g[k_g]   (N, H)
        --prefix p_i = g * q_i + PE(i)--> [p_1 .. p_M][prompt tokens][instruction tokens]
        --frozen causal LM (teacher forcing)--> L_align = CE over the instruction tokens only

``align.ce_reduction`` says how the per-token CEs of a batch become ``L_align``: ``token`` (default; every
measured number so far) averages over all instruction tokens of the batch, so a long instruction weighs more;
``episode`` (the paper's) averages each episode's tokens first (1/L_e) and then the episodes, so each episode
weighs the same. The two agree when all instructions of a batch have one length.

``g`` is a learned scalar gain (``g = exp(log_gain)``, positive; initialised on the first batch so that
``g * q`` has the RMS of the LM's input embeddings), ``PE`` fixed sinusoidal encodings at that same RMS. The
latent width H equals the LM's hidden size (as in the paper), so no projection sits between tokenizer and LM.

**How the alignment gradient reaches the tokenizer.** The LM's weights never change: it is loaded frozen
(``requires_grad=False``, eval mode, bf16 on a GPU that supports it), kept out of this module's registration
(so it is neither in ``state_dict`` nor in the optimizer, nor moved by ``.to()``; it follows the batch's device
lazily), and only its input embeddings carry gradient back. The quantized latent the LM sees is
``q_st = sum_g c_g[k_g] + z - sg(z)`` (:mod:`lerobot_salt.tokenizers.rvq`), so ``dL/dz = dL/dq``: the
*encoder* always receives the alignment gradient (straight-through). What the *codebooks* receive depends on
their mode:

- ``learnable_codebook=False`` (EMA, the default, as for the VQ-VAE): codebooks get no gradient at all; each
  code follows the mean of the encoder outputs assigned to it, so alignment shapes the codebooks through where
  it moves ``z``: when the encoder pulls one verb's chunks apart from another's, the codes follow them.
- ``learnable_codebook=True``: the codebooks are parameters and each selected code ``c_g[k_g]`` receives
  ``dL_align/dq`` too (plus the codebook loss); the optimizer moves them. On the synthetic benchmark this gave
  less verb information at more reconstruction error than EMA (docs/salt.md, "What was tried").

**Episode batching.** All chunks of an episode form one prefix, in time order. An episode with more than
``align.max_chunks`` chunks is capped: its prefix keeps ``max_chunks`` chunks at evenly spaced positions
``round(k (N - 1) / (max_chunks - 1))``, k = 0..max_chunks-1 (first and last chunk always kept, so the prefix
still spans the whole motion); reconstruction still covers every chunk. Episodes are right-padded
(:mod:`lerobot_salt.lm.soft_prefix`), so the batch equals each episode computed alone; one LM forward per
batch. Episodes whose instruction is empty or missing are excluded from ``L_align`` (not from
reconstruction) and counted; instructions longer than ``align.max_instruction_tokens`` are truncated and
counted.

**Several processes** (``accelerate launch``, each process a share of the batch's episodes): ``L_align`` is
each process's share of the global batch's mean (per token or per episode, as ``ce_reduction`` says;
:func:`lerobot_salt.optim.mean_share`) and the gain is initialised from the RMS of every process's latents,
so W processes train as one process with the whole batch (the VQ-VAE part likewise,
:mod:`lerobot_salt.tokenizers.rvq`). Each process runs its own copy of the frozen LM. Exception:
``prefix_noise`` > 0 draws each process's noise (and its RMS) from its share alone, a different but equally
valid sample than one process would draw.

After training the LM is dropped: the saved artifact is a plain ``vqvae`` tokenizer (type ``"vqvae"``), which
a policy cannot tell from a VQ-VAE except by quality.

Axis letters: C chunks in a batch, E episodes, M prefix slots (<= max_chunks), H latent = LM hidden size,
T chunk steps (8), D action dims (7).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, fields
from typing import NamedTuple

import torch
from torch import nn

from lerobot_salt.lm.soft_prefix import (
    DEFAULT_PROMPT,
    TargetTokenizer,
    TokenNLL,
    build_prefixed_inputs,
    embedding_rms,
    load_frozen_lm,
    prompt_token_ids,
    resolve_dtype,
    sinusoidal_positions,
    target_token_nll,
)
from lerobot_salt.optim import all_sum, is_distributed, mean_share
from lerobot_salt.tokenizers.base import ActionTokenizer, TokenizerConfig, TrainingObjective
from lerobot_salt.tokenizers.chunking import Episode, EpisodeBatch, evenly_spaced
from lerobot_salt.tokenizers.vqvae import VQVAEConfig, VQVAETokenizer

logger = logging.getLogger(__name__)

CE_REDUCTIONS = ("token", "episode")


@dataclass
class AlignConfig:
    """The alignment loss: which frozen LM reads the prefix, how strongly, and in what format."""

    # Frozen causal LM (AutoModelForCausalLM): a hub id or a local directory (e.g. from lerobot-salt-build-lm).
    # Its hidden size must equal the tokenizer's latent_dim.
    lm: str = "Qwen/Qwen2.5-0.5B"
    # lambda, the weight of L_align against reconstruction + VQ. Chosen by a sweep (docs/salt.md).
    weight: float = 0.1
    # Describe prompt between the prefix and the instruction (the LM builder pretrains with this default).
    prompt: str = DEFAULT_PROMPT
    # At most this many chunks of an episode form its prefix (evenly spaced beyond it; see module docstring).
    max_chunks: int = 32
    # Instructions are truncated to this many LM tokens (and counted).
    max_instruction_tokens: int = 32
    # LM weights dtype: auto (bfloat16 on a CUDA GPU that supports it, else float32), float32, bfloat16, float16.
    dtype: str = "auto"
    # Add the sinusoidal positional encoding PE(i) to the prefix (the paper does).
    positional_encoding: bool = True
    # Gaussian noise added to the prefix content g * q in training mode, std in units of that content's RMS
    # over the batch (0: none, the paper's objective). Relative to the content, so the learned gain cannot
    # out-grow it: a channel of bounded signal-to-noise ratio, which L_align cannot exploit by memorising the
    # instruction words of training episodes (docs/salt.md, "What was tried").
    prefix_noise: float = 0.0
    # How per-token CEs become L_align: token (mean over all instruction tokens of the batch) or episode (the
    # paper's: mean over each episode's tokens, then over episodes). See the module docstring.
    ce_reduction: str = "token"

    def __post_init__(self) -> None:
        if self.ce_reduction not in CE_REDUCTIONS:
            raise ValueError(f"align.ce_reduction must be one of {CE_REDUCTIONS}, got {self.ce_reduction!r}")
        if self.prefix_noise < 0:
            raise ValueError(f"align.prefix_noise must be >= 0, got {self.prefix_noise}")
        if self.weight < 0:
            raise ValueError(f"align.weight (lambda) must be >= 0, got {self.weight}")
        if self.max_chunks < 1 or self.max_instruction_tokens < 1:
            raise ValueError(
                f"align.max_chunks and align.max_instruction_tokens must be >= 1, got {self.max_chunks} and "
                f"{self.max_instruction_tokens}"
            )
        if self.dtype not in ("auto", "float32", "bfloat16", "float16"):
            raise ValueError(f"align.dtype must be auto, float32, bfloat16 or float16; got {self.dtype!r}")


@TokenizerConfig.register_subclass("salt")
@dataclass
class SaltConfig(VQVAEConfig):
    """A residual VQ-VAE trained with SALT's alignment loss; saved as ``vqvae``.

    Differs from ``VQVAEConfig`` in one default: the latent width is Qwen2.5-0.5B's hidden size (the paper
    ties them). Everything else, the codebook mode included, is the VQ-VAE's, so a SALT run and a VQ-VAE run
    with the same flags differ only by ``lambda * L_align``.
    """

    display_name = "SALT"

    # Latent / code width = the LM's hidden size (Qwen2.5-0.5B: 896).
    latent_dim: int = 896
    # EMA codebooks, like the VQ-VAE: L_align reaches the encoder (straight-through) and the codes follow it.
    # True trains the codes by gradient as well (module docstring).
    learnable_codebook: bool = False
    # The alignment loss.
    align: AlignConfig = field(default_factory=AlignConfig)

    def vqvae_config(self) -> VQVAEConfig:
        """The same tokenizer as a plain ``VQVAEConfig`` (what is saved after training)."""
        return VQVAEConfig(**{f.name: getattr(self, f.name) for f in fields(VQVAEConfig)})

    def artifact_config(self) -> VQVAEConfig:
        """A SALT tokenizer saves as the plain ``vqvae`` it is (the base class's save-time hook)."""
        return self.vqvae_config()

    def make_objective(self, tokenizer: ActionTokenizer, episodes: list[Episode]) -> SaltObjective:
        """Reconstruction + VQ + ``lambda * L_align`` through the frozen LM (:func:`salt_objective`)."""
        return salt_objective(self, tokenizer, episodes)


# A SALT config builds the VQ-VAE's tokenizer class (inherited from VQVAEConfig, whose class declares it).


class FrozenLM:
    """The frozen LM with its text side; a plain object so ``nn.Module`` never registers it."""

    def __init__(self, lm: nn.Module, text_tokenizer, align: AlignConfig):
        self.lm = lm
        self.targets = TargetTokenizer(text_tokenizer, align.max_instruction_tokens)
        self.prompt_ids = prompt_token_ids(text_tokenizer, align.prompt)
        self.embedding_rms = embedding_rms(lm)
        self.hidden_size = int(lm.get_input_embeddings().weight.shape[1])

    def on(self, device: torch.device) -> nn.Module:
        """The LM on ``device`` (moved once, on first use there)."""
        if self.lm.get_input_embeddings().weight.device != device:
            self.lm.to(device)
        return self.lm


class AlignmentOutput(NamedTuple):
    """``L_align`` of a batch with its bookkeeping."""

    loss: torch.Tensor  # () CE in nats (align.ce_reduction); 0 (graph-connected) when no episode counts
    token_nll: TokenNLL  # per-token NLL and the batch position of its episode
    n_aligned: int  # episodes that entered L_align
    n_empty: int  # episodes excluded for an empty or missing instruction
    n_truncated: int  # instructions truncated to max_instruction_tokens
    n_capped: int  # episodes with more than max_chunks chunks (prefix subsampled)


def prefix_slots(batch: EpisodeBatch, max_chunks: int) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Which chunk fills each prefix slot: ``(index (E, M), mask (E, M), n_capped)``.

    ``index[e, k]`` is the position in ``batch.chunks`` of the chunk in slot k of episode e; episodes longer
    than ``max_chunks`` keep evenly spaced chunks (module docstring). Vectorised, no loop over chunks.
    """
    device = batch.chunks.device
    e_count = batch.num_episodes
    ep, pos = batch.episode_of_chunk.to(device), batch.chunk_pos.to(device)
    n_chunks = torch.bincount(ep, minlength=e_count)  # (E,)
    if bool((n_chunks == 0).any()):
        raise ValueError(
            f"episode(s) {torch.nonzero(n_chunks == 0).flatten().tolist()} of the batch have no chunk"
        )
    table = torch.full((e_count, int(pos.max()) + 1), -1, dtype=torch.long, device=device)
    table[ep, pos] = torch.arange(batch.num_chunks, device=device)  # (E, N_max) chunk index by position
    m = torch.clamp(n_chunks, max=max_chunks)  # (E,) slots per episode
    position = evenly_spaced(n_chunks, max_chunks).clamp(max=table.shape[1] - 1)  # (E, M)
    mask = torch.arange(position.shape[1], device=device)[None] < m[:, None]  # (E, M)
    index = table.gather(1, position)  # (E, M)
    if bool((index[mask] < 0).any()):
        raise ValueError("chunk_pos of an episode is not 0..N-1; cannot order its prefix")
    return index.clamp_min(0), mask, int((n_chunks > max_chunks).sum())


def reduce_token_nll(nll: torch.Tensor, row: torch.Tensor, num_rows: int, reduction: str) -> torch.Tensor:
    """``L_align`` from per-token NLLs ``nll`` (M,) of rows ``row`` (M,) in ``[0, num_rows)``.

    ``token``: ``mean(nll)``. ``episode``: ``mean_e (1 / L_e) sum_{t in e} nll_t`` over the rows that have at
    least one token.
    """
    if reduction == "token":
        return nll.mean()
    if reduction != "episode":
        raise ValueError(f"align.ce_reduction must be one of {CE_REDUCTIONS}, got {reduction!r}")
    sums = nll.new_zeros(num_rows).index_add(0, row, nll)  # (E,)
    counts = torch.bincount(row, minlength=num_rows)  # (E,)
    has = counts > 0
    return (sums[has] / counts[has].to(nll.dtype)).mean()


class SaltObjective(TrainingObjective):
    """``L_recon + L_VQ + lambda * L_align`` over batches of episodes; the LM stays frozen and unregistered.

    Args:
        tokenizer: the VQ-VAE being trained (``latent_dim`` must equal the LM's hidden size).
        align: the alignment settings.
        lm: the frozen causal LM.
        text_tokenizer: its tokenizer.
    """

    def __init__(self, tokenizer: VQVAETokenizer, align: AlignConfig, lm: nn.Module, text_tokenizer):
        super().__init__()
        self.tokenizer = tokenizer
        self.align = align
        self.frozen = FrozenLM(lm, text_tokenizer, align)
        latent = tokenizer.config.latent_dim
        if self.frozen.hidden_size != latent:
            raise ValueError(
                f"the LM {align.lm!r} has hidden size {self.frozen.hidden_size} but the tokenizer's latent_dim is "
                f"{latent}; SALT feeds latents to the LM directly: set --tokenizer.latent_dim="
                f"{self.frozen.hidden_size} (or pick an LM of width {latent})"
            )
        # g = exp(log_gain) > 0; set from the first batch (gain_initialized) so rms(g q) = rms(LM embeddings).
        self.log_gain = nn.Parameter(torch.zeros(()))
        self.register_buffer("gain_initialized", torch.tensor(False))
        pe = sinusoidal_positions(align.max_chunks, latent) * self.frozen.embedding_rms
        self.register_buffer(
            "positional", pe if align.positional_encoding else torch.zeros_like(pe), persistent=False
        )

    @property
    def gain(self) -> torch.Tensor:
        """The prefix gain g."""
        return self.log_gain.exp()

    def loss(self, batch: EpisodeBatch) -> tuple[torch.Tensor, dict[str, float]]:
        """One training step's loss: one VQ-VAE pass (one EMA step), then one LM forward."""
        out = self.tokenizer(batch.chunks)
        vq_loss, metrics = self.tokenizer.training_loss(batch, out)
        align = self.alignment(out.latents, batch)
        total = vq_loss + self.align.weight * align.loss
        metrics.update(
            {
                "align_loss": float(align.loss.detach()),
                "align_ppl": math.exp(min(float(align.loss.detach()), 50.0)),
                "align_gain": float(self.gain.detach()),
                "align_episodes": float(align.n_aligned),
                "align_empty_instructions": float(align.n_empty),
                "align_truncated_instructions": float(align.n_truncated),
                "align_capped_episodes": float(align.n_capped),
            }
        )
        return total, metrics

    def alignment(self, latents: torch.Tensor, batch: EpisodeBatch) -> AlignmentOutput:
        """``L_align`` of quantized latents (C, H) of ``batch``'s chunks (graph kept to encoder and codes)."""
        device = latents.device
        lm = self.frozen.on(device)
        index, mask, n_capped = prefix_slots(batch, self.align.max_chunks)  # (E, M)
        if self.training and not bool(self.gain_initialized):
            self._init_gain(latents.detach())
        content = self.gain * latents[index]  # (E, M, H)
        if self.training and self.align.prefix_noise > 0:
            rms = content.detach()[mask].pow(2).mean().sqrt()
            content = content + self.align.prefix_noise * rms * torch.randn_like(content)
        prefix = content + self.positional[: index.shape[1]]  # (E, M, H)
        tgt = self.frozen.targets(batch.tasks)
        rows = torch.nonzero(tgt.has_text).flatten()  # episodes that have an instruction
        if rows.numel() == 0:
            if self.training:
                mean_share(0, device)  # the other processes' share of the global mean waits on this count
            zero = self.log_gain * 0.0  # keeps every parameter in the graph (DDP) at value 0
            empty = TokenNLL(latents.new_zeros(0), torch.zeros(0, dtype=torch.long, device=device))
            return AlignmentOutput(zero, empty, 0, tgt.n_empty, tgt.n_truncated, n_capped)
        rows_d = rows.to(device)
        inputs = build_prefixed_inputs(
            lm.get_input_embeddings(),
            prefix[rows_d],
            mask[rows_d],
            self.frozen.prompt_ids,
            tgt.ids[rows],
            tgt.mask[rows],
        )
        nll = target_token_nll(lm, inputs)
        token_nll = TokenNLL(nll.nll, rows_d[nll.row])  # rows back to batch positions
        loss = reduce_token_nll(nll.nll, nll.row, int(rows.numel()), self.align.ce_reduction)
        if self.training:  # several processes: this one's share of the global batch's mean (else * 1.0)
            units = nll.nll.numel() if self.align.ce_reduction == "token" else int(nll.row.unique().numel())
            loss = loss * mean_share(units, device)
        return AlignmentOutput(loss, token_nll, int(rows.numel()), tgt.n_empty, tgt.n_truncated, n_capped)

    @torch.no_grad()
    def _init_gain(self, latents: torch.Tensor) -> None:
        """Set g so the prefix content has the RMS of the LM's input embeddings (over every process's latents)."""
        rms = latents.float().pow(2).mean().sqrt().clamp_min(1e-8)
        if is_distributed():  # the global batch's RMS, as one process holding it would compute
            sq, n = all_sum([float(latents.double().pow(2).sum()), float(latents.numel())], latents.device)
            rms = torch.tensor(math.sqrt(sq / n)).clamp_min(1e-8)
        self.log_gain.fill_(math.log(self.frozen.embedding_rms) - float(rms.log()))
        self.gain_initialized.fill_(True)


def count_instruction_issues(episodes: list[Episode], targets: TargetTokenizer) -> tuple[int, int]:
    """``(empty, truncated)`` instructions over ``episodes`` (what L_align will skip / cut)."""
    tokens = targets([ep.task for ep in episodes])
    return tokens.n_empty, tokens.n_truncated


def salt_objective(config: SaltConfig, tokenizer: ActionTokenizer, episodes: list[Episode]) -> SaltObjective:
    """The objective of ``--tokenizer.type=salt``: loads the frozen LM and builds :class:`SaltObjective`.

    The tokenizer keeps its ``SaltConfig``; it saves as a plain ``vqvae`` artifact through
    :meth:`SaltConfig.artifact_config` (read by ``config_dict`` at save time).
    """
    if not isinstance(config, SaltConfig):
        raise TypeError(f"the salt objective needs a SaltConfig, got {type(config).__name__}")
    # The dtype is chosen for the device training will run on; the LM is loaded on the CPU and follows the
    # batch's device on first use (the training loop moves only registered modules).
    train_device = "cuda" if torch.cuda.is_available() else "cpu"
    lm, text_tokenizer = load_frozen_lm(
        config.align.lm, resolve_dtype(config.align.dtype, train_device), "cpu"
    )
    objective = SaltObjective(tokenizer, config.align, lm, text_tokenizer)
    n_empty, n_trunc = count_instruction_issues(episodes, objective.frozen.targets)
    n_capped = sum(1 for ep in episodes if math.ceil(ep.length / config.chunk_size) > config.align.max_chunks)
    logger.info(
        "SALT: frozen LM %s (hidden %d, %s), lambda=%g; of %d train episodes %d have an empty instruction "
        "(excluded from L_align, kept for reconstruction), %d instructions exceed %d tokens (truncated), %d "
        "episodes exceed %d chunks (prefix subsampled)",
        config.align.lm, objective.frozen.hidden_size, lm.dtype, config.align.weight, len(episodes), n_empty,
        n_trunc, config.align.max_instruction_tokens, n_capped, config.align.max_chunks,
    )  # fmt: skip
    return objective
