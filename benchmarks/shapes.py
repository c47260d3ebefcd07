"""Backbone shapes of the benchmarks: miniVLA's real architectures, a tiny stand-in, random-weight builders.

Nothing is downloaded. Each architecture is written here from its checkpoint's ``config.json`` (the values
quoted beside it) and built with random weights; :func:`build_backbones` saves the towers and the LM with
``save_pretrained`` (model + image processor / text tokenizer), so that ``salt_minivla`` loads them through the
same ``from_pretrained(path)`` calls that load the hub ids, and a test can run the same code at the ``tiny``
size. Used by ``benchmarks/real_shapes.py`` (CPU, real shapes once) and ``benchmarks/gpu_suite.py``.

The LM's text tokenizer is a byte-level BPE trained on the synthetic instructions filled into miniVLA's Qwen
chat prompt (``MINIVLA_QWEN_PROMPT``): Qwen's own tokenizer is a download, and a BPE that has seen the prompt
spells it in about as many tokens as Qwen's does (the sequence length is what sets the cost). Its ids are a
subset of the LM's embedding rows; the action rows are appended after all ``vocab_size`` rows, as with Qwen.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

# Qwen/Qwen2.5-0.5B config.json: hidden 896, 24 layers, 14 query / 2 KV heads, MLP 4864, vocab 151,936 (the
# tokenizer has 151,665 tokens), tied embeddings, RoPE theta 1e6, RMSNorm eps 1e-6, context 32,768.
QWEN25_05B: dict[str, Any] = {
    "hidden_size": 896, "num_hidden_layers": 24, "num_attention_heads": 14, "num_key_value_heads": 2,
    "intermediate_size": 4864, "vocab_size": 151936, "max_position_embeddings": 32768, "rope_theta": 1000000.0,
    "rms_norm_eps": 1e-6, "tie_word_embeddings": True,
}  # fmt: skip
# facebook/dinov2-with-registers-large config.json: ViT-L/14 (1024 wide, 24 layers, 16 heads, MLP ratio 4),
# 4 register tokens, trained at 518 px (position embeddings interpolated to the 224 px input), LayerScale 1.0.
DINOV2_L14_REG4: dict[str, Any] = {
    "hidden_size": 1024, "num_hidden_layers": 24, "num_attention_heads": 16, "mlp_ratio": 4, "patch_size": 14,
    "num_register_tokens": 4, "image_size": 518, "layerscale_value": 1.0, "layer_norm_eps": 1e-6,
}  # fmt: skip
# google/siglip-so400m-patch14-224 vision_config: So400m/14 (1152 wide, 27 layers, 16 heads, MLP 4304), 224 px.
SIGLIP_SO400M14_224: dict[str, Any] = {
    "hidden_size": 1152, "num_hidden_layers": 27, "num_attention_heads": 16, "intermediate_size": 4304,
    "patch_size": 14, "image_size": 224, "layer_norm_eps": 1e-6,
}  # fmt: skip
# DINOv2's image processor (BitImageProcessor: resize 256, crop 224, ImageNet statistics); SigLIP's (224 x 224,
# mean = std = 0.5). The policy reads the crop size as the input size and resizes to it (Prismatic's
# "resize-naive").
IMAGENET_MEAN, IMAGENET_STD = [0.485, 0.456, 0.406], [0.229, 0.224, 0.225]


@dataclass(frozen=True)
class Shapes:
    """One set of backbone shapes: the two towers' configs, their input side, the LM's config."""

    name: str
    dino: dict[str, Any]
    siglip: dict[str, Any]
    image_size: int  # both towers' input side in px (a multiple of both patch sizes)
    lm: dict[str, Any]
    text_vocab: int  # BPE vocabulary of the LM's text tokenizer (<= lm["vocab_size"])


REAL = Shapes("real", DINOV2_L14_REG4, SIGLIP_SO400M14_224, 224, QWEN25_05B, text_vocab=2048)
# Same architectures and patch size, 4 x 4 patches; the LM's embedding is wider than its tokenizer, as Qwen's.
TINY = Shapes(
    "tiny",
    {**DINOV2_L14_REG4, "hidden_size": 32, "num_hidden_layers": 2, "num_attention_heads": 2, "mlp_ratio": 2,
     "image_size": 56},
    {**SIGLIP_SO400M14_224, "hidden_size": 48, "num_hidden_layers": 2, "num_attention_heads": 2,
     "intermediate_size": 96, "image_size": 56},
    56,
    {**QWEN25_05B, "hidden_size": 64, "num_hidden_layers": 2, "num_attention_heads": 4, "num_key_value_heads": 2,
     "intermediate_size": 128, "vocab_size": 1024, "max_position_embeddings": 512},
    text_vocab=512,
)  # fmt: skip
PRESETS = {s.name: s for s in (REAL, TINY)}


def get_shapes(name: str) -> Shapes:
    """The preset called ``name`` (``real`` or ``tiny``), with the valid names on a typo."""
    if name not in PRESETS:
        raise ValueError(f"unknown shapes preset {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[name]


def tower_configs(shapes: Shapes):
    """``(Dinov2WithRegistersConfig, SiglipVisionConfig)`` of ``shapes``."""
    from transformers import Dinov2WithRegistersConfig, SiglipVisionConfig

    return Dinov2WithRegistersConfig(**shapes.dino), SiglipVisionConfig(**shapes.siglip)


def lm_config(shapes: Shapes, eos_token_id: int | None = None):
    """The Qwen2 config of ``shapes`` (no BOS; EOS doubles as padding, as Qwen2.5 base models)."""
    from transformers import Qwen2Config

    return Qwen2Config(**shapes.lm, eos_token_id=eos_token_id, pad_token_id=eos_token_id, bos_token_id=None)


def parameter_counts(shapes: Shapes) -> dict[str, int]:
    """Parameters of each full backbone, counted on the meta device (no memory, no weights)."""
    from transformers import Dinov2WithRegistersModel, Qwen2ForCausalLM, SiglipVisionModel

    dino, siglip = tower_configs(shapes)
    with torch.device("meta"):
        models = {
            "dinov2": Dinov2WithRegistersModel(dino),
            "siglip": SiglipVisionModel(siglip),
            "lm": Qwen2ForCausalLM(lm_config(shapes)),
        }
    return {k: sum(p.numel() for p in m.parameters()) for k, m in models.items()}


def prompt_texts() -> list[str]:
    """The synthetic instructions, and each filled into miniVLA's Qwen prompt (the BPE's training text)."""
    from lerobot_salt.data.synthetic import instruction_corpus
    from lerobot_salt.policies.salt_minivla.configuration_salt_minivla import MINIVLA_QWEN_PROMPT

    instructions = instruction_corpus()
    return instructions + [MINIVLA_QWEN_PROMPT.format(instruction=t) for t in instructions]


def build_backbones(shapes: Shapes, out: Path, seed: int = 0) -> tuple[list[str], str]:
    """Save randomly initialised towers and LM of ``shapes`` under ``out`` (reused when present).

    Returns:
        ``([dinov2_dir, siglip_dir], lm_dir)``, for ``--policy.vision_backbones`` / ``--policy.lm_backbone``.
    """
    from transformers import (
        BitImageProcessor,
        Dinov2WithRegistersModel,
        Qwen2ForCausalLM,
        SiglipImageProcessor,
        SiglipVisionModel,
    )

    from lerobot_salt.lm.builder import train_text_tokenizer

    out = Path(out)
    s = shapes.image_size
    dino_dir, siglip_dir, lm_dir = out / "dinov2", out / "siglip", out / "lm"
    dino_cfg, siglip_cfg = tower_configs(shapes)
    if not (dino_dir / "preprocessor_config.json").is_file():
        torch.manual_seed(seed)
        Dinov2WithRegistersModel(dino_cfg).save_pretrained(dino_dir)
        BitImageProcessor(
            size={"shortest_edge": 256 * s // 224},
            crop_size={"height": s, "width": s},
            image_mean=IMAGENET_MEAN,
            image_std=IMAGENET_STD,
        ).save_pretrained(dino_dir)
    if not (siglip_dir / "preprocessor_config.json").is_file():
        torch.manual_seed(seed + 1)
        SiglipVisionModel(siglip_cfg).save_pretrained(siglip_dir)
        SiglipImageProcessor(size={"height": s, "width": s}).save_pretrained(siglip_dir)
    if not (lm_dir / "tokenizer.json").is_file():
        tokenizer = train_text_tokenizer(prompt_texts(), vocab_size=shapes.text_vocab)
        if len(tokenizer) > shapes.lm["vocab_size"]:
            raise ValueError(
                f"text tokenizer of {len(tokenizer)} ids > LM vocabulary {shapes.lm['vocab_size']}"
            )
        torch.manual_seed(seed + 2)
        Qwen2ForCausalLM(lm_config(shapes, tokenizer.eos_token_id)).save_pretrained(lm_dir)
        tokenizer.save_pretrained(lm_dir)  # written last: its presence marks a complete build
    return [str(dino_dir), str(siglip_dir)], str(lm_dir)
