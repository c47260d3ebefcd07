"""Small offline language models: a byte-level BPE text tokenizer and a Qwen2-architecture causal LM.

Real runs use a hub LM (``Qwen/Qwen2.5-0.5B``); tests, the demo and machines without internet use a model
built here and saved with ``save_pretrained``, so every consumer loads it through the same
``AutoModelForCausalLM.from_pretrained(path)`` / ``AutoTokenizer.from_pretrained(path)`` calls.

:func:`build_instruction_lm` pretrains such a model on a dataset's instructions so that, frozen, it can serve
SALT's alignment loss. What matters is not how well it models instructions but whether it *reads what comes
before them*: an LM that only ever saw ``[prompt][instruction]`` ignores any prefix, and a frozen LM that
ignores its prefix gives the tokenizer no alignment signal. So each pretraining example gets one of three
contexts before the prompt (:class:`ContextMixture`):

- none: ``[prompt][instruction]``, so the LM still models instructions without a prefix;
- words: a random subset of the instruction's own words, shuffled, as ordinary tokens;
- soft: 1..``max_slots`` continuous vectors shaped like SALT's prefix ``g * q_i + PE(i)``: each slot holds the
  mean input embedding of a few of the instruction's words (or nothing), plus Gaussian noise, times a random
  gain, plus the same positional encoding SALT adds. A soft prefix is not a word: it is off the embedding
  table, carries other content (noise here; reconstruction content in SALT), has an arbitrary scale and
  comes in slots at positions the LM never saw as words; this trains the LM to read word-like *directions*
  out of such vectors.

``lerobot-salt-check-lm`` (:mod:`lerobot_salt.lm.prefix_check`) measures the result: the cross-entropy drop
an optimised free prefix vector per verb class buys.

Axis letters: E rows, N prefix slots, W words per slot, H hidden size.
"""

from __future__ import annotations

import json
import logging
import math
import random
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from tokenizers import Tokenizer, decoders, models, pre_tokenizers, processors, trainers
from tqdm import tqdm
from transformers import PreTrainedTokenizerFast, Qwen2Config, Qwen2ForCausalLM

from lerobot_salt.atomic import atomic_directory
from lerobot_salt.lm.soft_prefix import (
    DEFAULT_PROMPT,
    TargetTokenizer,
    build_prefixed_inputs,
    embedding_rms,
    prompt_token_ids,
    sinusoidal_positions,
    target_token_nll,
)
from lerobot_salt.optim import warmup_cosine_lr

# Qwen2's end-of-text token; also used as the pad token, as Qwen2.5 base models do.
EOS_TOKEN = "<|endoftext|>"
# Provenance written next to a built model; it marks the directory as a built LM of ours.
BUILD_INFO_NAME = "lm_build.json"
# Every file a built LM directory may hold (transformers' model + tokenizer files, ours): what a rebuild into
# the same directory may replace. ``oracle_check.json`` is written after the build by ``lerobot-salt-build-lm``.
BUILT_LM_FILES = (
    "config.json", "generation_config.json", "model.safetensors", "model-*-of-*.safetensors",
    "model.safetensors.index.json", "tokenizer.json", "tokenizer_config.json", "special_tokens_map.json",
    "added_tokens.json", "chat_template.jinja", BUILD_INFO_NAME, "oracle_check.json",
)  # fmt: skip


def train_text_tokenizer(texts: Iterable[str], vocab_size: int = 512) -> PreTrainedTokenizerFast:
    """Train a byte-level BPE tokenizer (Qwen2-style, no BOS) on ``texts``.

    Args:
        texts: training strings (e.g. a dataset's ``task`` instructions).
        vocab_size: target vocabulary size, including the 256 byte symbols and the special token.
    """
    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    tok.post_processor = processors.ByteLevel(trim_offsets=False)
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size,
        special_tokens=[EOS_TOKEN],
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        min_frequency=1,
        show_progress=False,
    )
    tok.train_from_iterator(list(texts), trainer=trainer)
    return PreTrainedTokenizerFast(tokenizer_object=tok, eos_token=EOS_TOKEN, pad_token=EOS_TOKEN)


def tiny_qwen2_config(
    vocab_size: int,
    hidden_size: int = 64,
    num_hidden_layers: int = 2,
    num_attention_heads: int = 4,
    num_key_value_heads: int = 2,
    intermediate_size: int = 128,
    max_position_embeddings: int = 512,
    eos_token_id: int | None = None,
) -> Qwen2Config:
    """A Qwen2 config of the given (small) size; same architecture as Qwen2.5-0.5B."""
    return Qwen2Config(
        vocab_size=vocab_size,
        hidden_size=hidden_size,
        num_hidden_layers=num_hidden_layers,
        num_attention_heads=num_attention_heads,
        num_key_value_heads=num_key_value_heads,
        intermediate_size=intermediate_size,
        max_position_embeddings=max_position_embeddings,
        tie_word_embeddings=True,
        eos_token_id=eos_token_id,
        pad_token_id=eos_token_id,
        bos_token_id=None,
    )


def build_untrained_lm(texts: Iterable[str], out_dir: str | Path, vocab_size: int = 512, **size) -> Path:
    """Train a text tokenizer on ``texts``, build a randomly initialised tiny Qwen2 and save both.

    Returns the directory, loadable with ``AutoModelForCausalLM.from_pretrained``.
    """
    out = Path(out_dir)
    tokenizer = train_text_tokenizer(texts, vocab_size=vocab_size)
    config = tiny_qwen2_config(len(tokenizer), eos_token_id=tokenizer.eos_token_id, **size)
    model = Qwen2ForCausalLM(config)
    model.save_pretrained(out)
    tokenizer.save_pretrained(out)
    return out


# --------------------------------------------------------------------------- pretraining with contexts
@dataclass
class ContextMixture:
    """Which context precedes each pretraining example (fractions; the rest get no context)."""

    # Fraction of examples whose context is a random subset of the instruction's words, as tokens.
    words: float = 0.35
    # Fraction whose context is soft vectors shaped like SALT's prefix (see the module docstring).
    soft: float = 0.35
    # Soft contexts have 1..max_slots slots (set it near the number of chunks per episode SALT will use).
    max_slots: int = 16
    # Probability range of a soft slot carrying words; drawn per example, so some prefixes are sparse.
    slot_info: tuple[float, float] = (0.3, 1.0)
    # Words per informative slot: 1..max_words_per_slot, averaged.
    max_words_per_slot: int = 2
    # Gaussian noise added to each slot, std in units of the embedding RMS, drawn from [0, max_noise].
    max_noise: float = 1.0
    # Slot gain drawn log-uniformly from [1 / max_gain, max_gain]: SALT's gain g is learned, not fixed.
    max_gain: float = 2.0

    def __post_init__(self) -> None:
        if self.words < 0 or self.soft < 0 or self.words + self.soft > 1:
            raise ValueError(
                f"context fractions must be >= 0 and sum to <= 1, got {self.words} and {self.soft}"
            )
        if self.max_slots < 1 or self.max_words_per_slot < 1 or self.max_gain < 1:
            raise ValueError(
                f"need max_slots >= 1, max_words_per_slot >= 1, max_gain >= 1; got {self.max_slots}, "
                f"{self.max_words_per_slot}, {self.max_gain}"
            )


@dataclass
class LMPretrainConfig:
    """Size and pretraining schedule of an offline instruction LM."""

    # Architecture (Qwen2). hidden_size must equal the SALT tokenizer's latent width.
    hidden_size: int = 64
    num_hidden_layers: int = 2
    num_attention_heads: int = 4
    num_key_value_heads: int = 2
    intermediate_size: int = 256
    # BPE vocabulary trained on the instructions.
    vocab_size: int = 512
    # Prompt between context and instruction; SALT's `align.prompt` should be the same string.
    prompt: str = DEFAULT_PROMPT
    # Contexts before the prompt.
    context: ContextMixture = field(default_factory=ContextMixture)
    # Optimisation.
    steps: int = 2000
    batch_size: int = 64
    lr: float = 3e-3
    weight_decay: float = 0.01
    warmup_steps: int = 100
    # Instructions longer than this many tokens are truncated.
    max_instruction_tokens: int = 32
    seed: int = 0


class _ContextSampler:
    """Draws the context of each example (module docstring) as prefix vectors for one batch."""

    def __init__(self, texts: Sequence[str], text_tokenizer, cfg: LMPretrainConfig):
        self.cfg = cfg.context
        self.words: dict[str, list[list[int]]] = {}
        for t in set(texts):
            self.words[t] = [
                text_tokenizer(" " + w, add_special_tokens=False)["input_ids"] for w in t.split()
            ]

    def sample(self, texts: Sequence[str], embed: torch.nn.Embedding, rng: random.Random):
        """Prefix vectors (E, N, H) and their left-aligned mask (E, N) for a batch of instructions.

        Word contexts are embedded (with gradient, like any input token); soft slots are built from the
        detached embeddings with one ``index_put`` (no loop over slots in torch).
        """
        c = self.cfg
        weight = embed.weight
        e_rows, hidden = len(texts), weight.shape[1]
        rms = float(weight.detach().pow(2).mean().sqrt())
        lengths = [0] * e_rows
        tok_rows, tok_pos, tok_ids = [], [], []  # word contexts: one entry per context token
        soft_rows, soft_slots, soft_ids, soft_w = [], [], [], []  # soft slots: weighted token embeddings
        noise = torch.zeros(e_rows)
        gain = torch.ones(e_rows)
        is_soft = torch.zeros(e_rows, dtype=torch.bool)
        for e, text in enumerate(texts):
            words = self.words[text]
            u = rng.random()
            if u < c.words:  # a shuffled random subset of the instruction's words, as tokens
                keep = rng.random()
                chosen = [w for w in words if rng.random() < keep]
                rng.shuffle(chosen)
                ids = [i for w in chosen for i in w]
                tok_rows += [e] * len(ids)
                tok_pos += list(range(len(ids)))
                tok_ids += ids
                lengths[e] = len(ids)
            elif u < c.words + c.soft:  # soft slots like SALT's prefix
                slots = rng.randint(1, c.max_slots)
                p_info = rng.uniform(*c.slot_info)
                for j in range(slots):
                    if words and rng.random() < p_info:
                        picked = rng.sample(words, min(len(words), rng.randint(1, c.max_words_per_slot)))
                        for w in picked:  # mean over words of the mean over each word's tokens
                            soft_rows += [e] * len(w)
                            soft_slots += [j] * len(w)
                            soft_ids += w
                            soft_w += [1.0 / (len(picked) * len(w))] * len(w)
                lengths[e] = slots
                is_soft[e] = True
                noise[e] = rng.uniform(0.0, c.max_noise)
                gain[e] = math.exp(rng.uniform(-math.log(c.max_gain), math.log(c.max_gain)))
        n = max(lengths + [1])
        vectors = torch.zeros(e_rows, n, hidden, dtype=weight.dtype)
        if tok_ids:
            vectors = vectors.index_put(
                (torch.tensor(tok_rows), torch.tensor(tok_pos)), embed(torch.tensor(tok_ids))
            )  # (E, N, H)
        if bool(is_soft.any()):
            content = torch.zeros(e_rows, n, hidden)
            if soft_ids:
                w = torch.tensor(soft_w)[:, None] * weight.detach()[torch.tensor(soft_ids)]
                content.index_put_((torch.tensor(soft_rows), torch.tensor(soft_slots)), w, accumulate=True)
            content = content + noise[:, None, None] * rms * torch.randn(e_rows, n, hidden)
            soft = gain[:, None, None] * content + rms * sinusoidal_positions(n, hidden)[None]  # (E, N, H)
            vectors = torch.where(is_soft[:, None, None], soft.to(vectors.dtype), vectors)
        mask = torch.arange(n)[None] < torch.tensor(lengths)[:, None]  # (E, N)
        return vectors * mask[..., None], mask


def pretrain_instruction_lm(
    model: Qwen2ForCausalLM, text_tokenizer, texts: Sequence[str], cfg: LMPretrainConfig
) -> list[float]:
    """Train ``model`` in place on ``texts`` with the context mixture; returns the loss per step."""
    texts = [t.strip() for t in texts if t and t.strip()]
    if not texts:
        raise ValueError("no non-empty instruction to pretrain the LM on")
    rng = random.Random(cfg.seed)
    torch.manual_seed(cfg.seed)
    sampler = _ContextSampler(texts, text_tokenizer, cfg)
    targets = TargetTokenizer(text_tokenizer, cfg.max_instruction_tokens)
    prompt = prompt_token_ids(text_tokenizer, cfg.prompt)
    embed = model.get_input_embeddings()
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, betas=(0.9, 0.98))

    # Linear warmup, then cosine from the end of the warmup to 0.1 x lr at the last step.
    decay_steps = max(1, cfg.steps - cfg.warmup_steps)
    model.train()
    losses = []
    bar = tqdm(range(cfg.steps), desc="pretrain LM", leave=False, mininterval=5)
    for step in bar:
        batch = [texts[rng.randrange(len(texts))] for _ in range(cfg.batch_size)]
        prefix, prefix_mask = sampler.sample(batch, embed, rng)
        tgt = targets(batch)
        inputs = build_prefixed_inputs(embed, prefix, prefix_mask, prompt, tgt.ids, tgt.mask)
        loss = target_token_nll(model, inputs).nll.mean()
        for group in opt.param_groups:
            group["lr"] = warmup_cosine_lr(
                step, cfg.lr, cfg.warmup_steps, decay_steps, min_ratio=0.1, decay_start=cfg.warmup_steps
            )
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        losses.append(loss.item())
        if step % 100 == 0:
            bar.set_postfix(loss=f"{sum(losses[-100:]) / len(losses[-100:]):.3f}")
    model.eval()
    return losses


def _is_built_lm(directory: Path) -> bool:
    """Whether ``directory`` holds an LM written by :func:`build_instruction_lm` (its ``lm_build.json``)."""
    try:
        info = json.loads((directory / BUILD_INFO_NAME).read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return isinstance(info, dict) and {"config", "final_loss"} <= set(info)


def build_instruction_lm(
    texts: Sequence[str], out_dir: str | Path, cfg: LMPretrainConfig | None = None
) -> Path:
    """Train a text tokenizer and a small Qwen2 on ``texts`` (with contexts) and save them atomically.

    Args:
        texts: instructions, one per episode (repeats weight the sampling like the dataset does).
        out_dir: target directory (``lerobot_salt.atomic.atomic_directory``: only a previous build's files
            are replaced; other files are kept).
        cfg: sizes and schedule.

    Returns:
        ``out_dir``, an ordinary Hugging Face model directory (``AutoModelForCausalLM.from_pretrained``),
        with ``lm_build.json`` recording the config and the loss curve's tail.
    """
    cfg = cfg or LMPretrainConfig()
    clean = [t.strip() for t in texts if t and t.strip()]
    if not clean:
        raise ValueError("no non-empty instruction to build the LM from")
    t0 = time.time()
    tokenizer = train_text_tokenizer(clean, vocab_size=cfg.vocab_size)
    config = tiny_qwen2_config(
        len(tokenizer),
        hidden_size=cfg.hidden_size,
        num_hidden_layers=cfg.num_hidden_layers,
        num_attention_heads=cfg.num_attention_heads,
        num_key_value_heads=cfg.num_key_value_heads,
        intermediate_size=cfg.intermediate_size,
        eos_token_id=tokenizer.eos_token_id,
    )
    torch.manual_seed(cfg.seed)
    model = Qwen2ForCausalLM(config)
    losses = pretrain_instruction_lm(model, tokenizer, clean, cfg)
    info = {
        "config": asdict(cfg),
        "n_instructions": len(clean),
        "n_unique_instructions": len(set(clean)),
        "final_loss": sum(losses[-100:]) / len(losses[-100:]),
        "embedding_rms": embedding_rms(model),
        "seconds": time.time() - t0,
    }
    logging.info(
        "built LM: final pretraining loss %.3f nats/token in %.0f s", info["final_loss"], info["seconds"]
    )
    out = Path(out_dir)
    with atomic_directory(
        out, owned=BUILT_LM_FILES, marker=BUILD_INFO_NAME, is_ours=_is_built_lm, kind="built instruction LM"
    ) as tmp:
        model.save_pretrained(tmp)
        tokenizer.save_pretrained(tmp)
        (tmp / BUILD_INFO_NAME).write_text(json.dumps(info, indent=2))
    return out


def ensure_instruction_lm(
    dataset_root: str | Path, out_dir: str | Path, cfg: LMPretrainConfig | None = None
) -> tuple[Path, bool]:
    """:func:`build_instruction_lm` on a dataset's instructions (one per episode), unless ``out_dir`` holds a build.

    Returns:
        ``(out_dir, skipped)``.
    """
    from lerobot_salt.data.reading import episode_instructions

    out = Path(out_dir)
    if (out / BUILD_INFO_NAME).is_file():
        logging.info("%s exists, skipped", out)
        return out, True
    instructions = episode_instructions(dataset_root)
    texts = [instructions[i] for i in sorted(instructions)]
    logging.info("building the instruction LM from %d episodes (%d unique)", len(texts), len(set(texts)))
    build_instruction_lm(texts, out, cfg)
    info = json.loads((out / BUILD_INFO_NAME).read_text())
    logging.info("instruction LM: final loss %.3f nats/token -> %s", info["final_loss"], out)
    return out, False
