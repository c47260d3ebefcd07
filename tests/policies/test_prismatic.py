"""``--policy.pretrained_vlm``: a Prismatic checkpoint (miniVLA's base VLM layout) loaded into ``salt_minivla``.

timm is not a dependency, so the towers of the "Prismatic" checkpoint are a small re-implementation of timm
0.9.10's ``VisionTransformer`` (its parameter names, ``_pos_embed`` and ``Block``, and the patch tokens of
``get_intermediate_layers(n={depth - 2})`` that Prismatic reads) with random weights; the projector is
Prismatic's fused GELU MLP and the LLM a tiny Qwen2 whose vocabulary was padded, as Prismatic's is. They are
saved in Prismatic's exact layout (``checkpoints/latest-checkpoint.pt`` + ``config.json``) and loaded through the
policy's constructor; the policy's patch features, projector outputs and LM logits must equal the originals'.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.configs.types import FeatureType, PolicyFeature
from torch import nn
from transformers import (
    AutoConfig,
    BitImageProcessor,
    Dinov2WithRegistersConfig,
    Dinov2WithRegistersModel,
    Qwen2ForCausalLM,
    SiglipImageProcessor,
    SiglipVisionConfig,
    SiglipVisionModel,
)

from lerobot_salt.policies.salt_minivla import SaltMinivlaConfig, SaltMinivlaPolicy
from lerobot_salt.policies.salt_minivla.configuration_salt_minivla import SaltMinivlaConfigError
from lerobot_salt.policies.salt_minivla.prismatic import PrismaticCheckpointError
from lerobot_salt.tokenizers.bin import BinConfig, BinTokenizer
from lerobot_salt.tokenizers.normalization import ActionStats

IMAGE_KEY = "observation.images.image_0"
PROMPT = "In {instruction} Out"
# The tiny towers: DINOv2-reg4-like (width 32) and SigLIP-like (width 48), both 224 px in 14 px patches (16 x 16).
DINO = {"dim": 32, "depth": 3, "heads": 2, "hidden": 64}
SIGLIP = {"dim": 48, "depth": 3, "heads": 2, "hidden": 96}
LM_ROWS = 384  # the tiny LM's 320 rows + 64 "extra" rows, as Prismatic resizes the vocabulary
MINIVLA_MODEL = {
    "model_id": "prism-qwen25-extra-dinosiglip-224px+0_5b",
    "vision_backbone_id": "dinosiglip-vit-so-224px",
    "llm_backbone_id": "qwen25-0_5b-extra",
    "arch_specifier": "no-align+fused-gelu-mlp",
    "image_resize_strategy": "resize-naive",
    "llm_max_length": 32768,
}


# ------------------------------------------------------------------------ timm's ViT, as Prismatic runs it
class LayerScale(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.gamma = nn.Parameter(torch.ones(dim))

    def forward(self, x):
        return x * self.gamma


class TimmBlock(nn.Module):
    """timm ``Block``: x + ls1(attn(norm1(x))), then x + ls2(mlp(norm2(x))); fused qkv, exact GELU."""

    def __init__(self, dim: int, heads: int, hidden: int, layer_scale: bool):
        super().__init__()
        self.heads = heads
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = nn.Module()
        self.attn.qkv = nn.Linear(dim, 3 * dim)
        self.attn.proj = nn.Linear(dim, dim)
        self.ls1 = LayerScale(dim) if layer_scale else nn.Identity()
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = nn.Module()
        self.mlp.fc1 = nn.Linear(dim, hidden)
        self.mlp.fc2 = nn.Linear(hidden, dim)
        self.ls2 = LayerScale(dim) if layer_scale else nn.Identity()

    def forward(self, x):
        b, n, c = x.shape
        qkv = (
            self.attn.qkv(self.norm1(x)).reshape(b, n, 3, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        )
        q, k, v = qkv.unbind(0)
        a = F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(b, n, c)
        x = x + self.ls1(self.attn.proj(a))
        return x + self.ls2(self.mlp.fc2(F.gelu(self.mlp.fc1(self.norm2(x)))))


class TimmViT(nn.Module):
    """timm ``VisionTransformer`` (num_classes=0) with Prismatic's forward: layer depth-2, patch tokens only."""

    def __init__(self, dim, depth, heads, hidden, dino: bool, patch: int = 14, image: int = 224):
        super().__init__()
        n = (image // patch) ** 2
        self.patch_embed = nn.Module()
        self.patch_embed.proj = nn.Conv2d(3, dim, patch, stride=patch)
        self.prefix = 5 if dino else 0  # DINOv2-reg4: class + 4 registers; SigLIP: none
        if dino:
            self.cls_token = nn.Parameter(torch.zeros(1, 1, dim))
            self.reg_token = nn.Parameter(torch.zeros(1, 4, dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, n, dim))  # no_embed_class (DINOv2) / no class (SigLIP)
        self.blocks = nn.Sequential(*[TimmBlock(dim, heads, hidden, layer_scale=dino) for _ in range(depth)])
        self.norm = nn.LayerNorm(dim, eps=1e-6)
        if not dino:  # SigLIP's "map" pooling head: saved, unused by the patch features
            self.attn_pool = nn.Module()
            self.attn_pool.latent = nn.Parameter(torch.zeros(1, 1, dim))
            self.attn_pool.q, self.attn_pool.kv = nn.Linear(dim, dim), nn.Linear(dim, 2 * dim)
            self.attn_pool.proj, self.attn_pool.norm = nn.Linear(dim, dim), nn.LayerNorm(dim, eps=1e-6)
            self.attn_pool.mlp = nn.Module()
            self.attn_pool.mlp.fc1, self.attn_pool.mlp.fc2 = nn.Linear(dim, hidden), nn.Linear(hidden, dim)
        torch.nn.init.normal_(self.pos_embed, std=0.5)
        for name, p in self.named_parameters():
            if name.startswith("blocks") or name.endswith(("token", "latent")) or "patch_embed" in name:
                nn.init.normal_(p, mean=1.0 if "norm" in name and name.endswith("weight") else 0.0, std=0.2)
            if name.endswith("gamma"):
                nn.init.uniform_(p, 0.3, 1.0)  # layer scales far from 1, so that a swap would show

    def patch_features(self, x):
        x = self.patch_embed.proj(x).flatten(2).transpose(1, 2)  # (B, N, C)
        x = x + self.pos_embed  # no_embed_class: positions on the patches only, before the prefix joins
        if self.prefix:
            b = x.shape[0]
            x = torch.cat([self.cls_token.expand(b, -1, -1), self.reg_token.expand(b, -1, -1), x], dim=1)
        for i, block in enumerate(self.blocks):
            x = block(x)
            if i == len(self.blocks) - 2:
                return x[:, self.prefix :]
        raise AssertionError("unreachable")


def fused_projector(vision_dim: int, lm_dim: int) -> nn.Module:
    """Prismatic's ``FusedMLPProjector`` (its Sequential is the attribute ``projector``)."""
    module = nn.Module()
    module.projector = nn.Sequential(
        nn.Linear(vision_dim, 4 * vision_dim),
        nn.GELU(),
        nn.Linear(4 * vision_dim, lm_dim),
        nn.GELU(),
        nn.Linear(lm_dim, lm_dim),
    )
    return module


# ------------------------------------------------------------------------ fixtures
def write_run(run: Path, weights: dict, model: dict | None = None) -> Path:
    """A Prismatic run directory: config.json's model section and checkpoints/latest-checkpoint.pt."""
    (run / "checkpoints").mkdir(parents=True, exist_ok=True)
    (run / "config.json").write_text(json.dumps({"model": model or MINIVLA_MODEL, "seed": 7}))
    torch.save({"model": weights}, run / "checkpoints" / "latest-checkpoint.pt")
    return run


@pytest.fixture(scope="module")
def originals(tiny_lm_dir):
    """The "trained VLM": timm towers, fused projector, padded tiny Qwen2 (random weights, seed 1)."""
    torch.manual_seed(1)
    dino, siglip = TimmViT(**DINO, dino=True).eval(), TimmViT(**SIGLIP, dino=False).eval()
    lm = Qwen2ForCausalLM(AutoConfig.from_pretrained(tiny_lm_dir)).eval()
    lm.resize_token_embeddings(LM_ROWS, mean_resizing=False)
    projector = fused_projector(DINO["dim"] + SIGLIP["dim"], lm.config.hidden_size).eval()
    return {"dino": dino, "siglip": siglip, "lm": lm, "projector": projector}


def prismatic_weights(originals, vision: bool = True) -> dict[str, dict[str, torch.Tensor]]:
    """PrismaticVLM's module state dicts, as its save_checkpoint writes them (copies, free to edit)."""
    out = {
        "projector": {k: v.clone() for k, v in originals["projector"].state_dict().items()},
        "llm_backbone": {f"llm.{k}": v.clone() for k, v in originals["lm"].state_dict().items()},
    }
    if vision:
        out["vision_backbone"] = {
            f"{prefix}_featurizer.{k}": v.clone()
            for prefix in ("dino", "siglip")
            for k, v in originals[prefix].state_dict().items()
        }
    return out


@pytest.fixture(scope="module")
def tower_dirs(tmp_path_factory) -> list[Path]:
    """Architecture (+ own random weights and processor) of the towers, as the transformers hub ids give them.

    The DINOv2 config is at 518 px like ``facebook/dinov2-with-registers-large`` (37 x 37 positions); the
    checkpoint's towers are at Prismatic's 224 px.
    """
    out = tmp_path_factory.mktemp("prismatic_towers")
    torch.manual_seed(2)
    dino = Dinov2WithRegistersModel(
        Dinov2WithRegistersConfig(
            hidden_size=DINO["dim"], num_hidden_layers=DINO["depth"], num_attention_heads=DINO["heads"],
            mlp_ratio=DINO["hidden"] // DINO["dim"], patch_size=14, image_size=518,
        )
    )  # fmt: skip
    dino.save_pretrained(out / "dino")
    BitImageProcessor(
        size={"shortest_edge": 256},
        crop_size={"height": 224, "width": 224},
        image_mean=[0.485, 0.456, 0.406],
        image_std=[0.229, 0.224, 0.225],
    ).save_pretrained(out / "dino")
    SiglipVisionModel(
        SiglipVisionConfig(
            hidden_size=SIGLIP["dim"], num_hidden_layers=SIGLIP["depth"], num_attention_heads=SIGLIP["heads"],
            intermediate_size=SIGLIP["hidden"], patch_size=14, image_size=224,
        )
    ).save_pretrained(out / "siglip")  # fmt: skip
    SiglipImageProcessor(size={"height": 224, "width": 224}).save_pretrained(out / "siglip")
    return [out / "dino", out / "siglip"]


@pytest.fixture(scope="module")
def bin_tokenizer_dir(tmp_path_factory) -> Path:
    stats = ActionStats(q01=torch.tensor([-0.1] * 6 + [0.0]), q99=torch.tensor([0.1] * 6 + [1.0]))
    return BinTokenizer(BinConfig(n_bins=16), stats).save_pretrained(tmp_path_factory.mktemp("bin") / "tok")


def build_policy(run, towers, lm_dir, tokenizer_dir, **overrides) -> SaltMinivlaPolicy:
    config = SaltMinivlaConfig(
        **{
            "action_tokenizer": str(tokenizer_dir),
            "vision_backbones": [str(t) for t in towers],
            "lm_backbone": str(lm_dir),
            "pretrained_vlm": str(run),
            "prompt_template": PROMPT,
            "device": "cpu",
            "dtype": "float32",
            **overrides,
        }
    )
    config.input_features = {IMAGE_KEY: PolicyFeature(type=FeatureType.VISUAL, shape=(3, 224, 224))}
    config.output_features = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(7,))}
    return SaltMinivlaPolicy(config).eval()


@pytest.fixture(scope="module")
def loaded(originals, tower_dirs, tiny_lm_dir, bin_tokenizer_dir, tmp_path_factory):
    run = write_run(tmp_path_factory.mktemp("prismatic_run"), prismatic_weights(originals))
    return build_policy(run, tower_dirs, tiny_lm_dir, bin_tokenizer_dir)


def reference_features(originals, images: torch.Tensor) -> torch.Tensor:
    """Prismatic's fused patch features: each tower on its own normalization, concatenated channel-wise."""
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    dino = originals["dino"].patch_features((images - mean) / std)
    siglip = originals["siglip"].patch_features((images - 0.5) / 0.5)
    return torch.cat([dino, siglip], dim=-1)  # (B, 256, 80)


# ------------------------------------------------------------------------ same outputs as the originals
@torch.no_grad()
def test_patch_features_equal_timms(loaded, originals):
    images = torch.rand(2, 3, 224, 224, generator=torch.Generator().manual_seed(0))
    ours = loaded.model.vision(images)
    ref = reference_features(originals, images)
    assert ours.shape == (2, 256, DINO["dim"] + SIGLIP["dim"])
    torch.testing.assert_close(ours, ref, atol=2e-5, rtol=1e-5)
    assert ref.std() > 0.1  # features that a wrong mapping could not match by accident


@torch.no_grad()
def test_projector_and_lm_equal_originals(loaded, originals):
    feats = torch.randn(2, 5, DINO["dim"] + SIGLIP["dim"], generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(loaded.model.projector(feats), originals["projector"].projector(feats))
    ids = torch.randint(0, LM_ROWS, (2, 9), generator=torch.Generator().manual_seed(2))
    ours = loaded.model.lm(input_ids=ids).logits  # (B, L, 384 + action rows)
    assert loaded.model.action_vocab.start == LM_ROWS  # the action rows follow Prismatic's padded vocabulary
    torch.testing.assert_close(
        ours[..., :LM_ROWS], originals["lm"](input_ids=ids).logits, atol=1e-5, rtol=1e-5
    )


def test_records_take_prismatics_preprocessing(loaded):
    dino, siglip = loaded.config.vision_backbone_configs
    assert dino["image_size"] == siglip["image_size"] == [224, 224]
    assert dino["image_mean"] == [0.485, 0.456, 0.406] and siglip["image_mean"] == [0.5, 0.5, 0.5]
    assert (
        dino["config"]["image_size"] == 224
    )  # the checkpoint's 16 x 16 positions, not the hub config's 518 px
    assert siglip["config"]["hidden_act"] == "gelu"  # timm's exact GELU
    assert loaded.config.lm_backbone_config["vocab_size"] == LM_ROWS


@torch.no_grad()
def test_saved_policy_reloads_without_the_run(loaded, originals, tmp_path):
    loaded.save_pretrained(tmp_path / "policy")
    again = SaltMinivlaPolicy.from_pretrained(tmp_path / "policy").eval()
    images = torch.rand(1, 3, 224, 224, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(
        again.model.vision(images), reference_features(originals, images), atol=2e-5, rtol=1e-5
    )


@torch.no_grad()
def test_vlm_stage_checkpoint_keeps_the_pretrained_towers(
    originals, tower_dirs, tiny_lm_dir, bin_tokenizer_dir, tmp_path
):
    """Prismatic's VLM stage saves projector + LLM only: the towers are those of vision_backbones."""
    run = write_run(tmp_path / "run", prismatic_weights(originals, vision=False))
    policy = build_policy(run, tower_dirs, tiny_lm_dir, bin_tokenizer_dir)
    hub_dino = Dinov2WithRegistersModel.from_pretrained(tower_dirs[0])
    torch.testing.assert_close(
        policy.model.vision.towers[0].embeddings.position_embeddings, hub_dino.embeddings.position_embeddings
    )  # the 518 px grid, interpolated at run time as timm resampled it at load time
    assert policy.model.vision.towers[1].config.hidden_act == "gelu"
    w = originals["projector"].projector[0].weight
    torch.testing.assert_close(policy.model.projector.mlp[0].weight, w)


# ------------------------------------------------------------------------ one-line errors
def _error(run, tower_dirs, tiny_lm_dir, bin_tokenizer_dir, **overrides) -> str:
    with pytest.raises(PrismaticCheckpointError) as info:
        build_policy(run, tower_dirs, tiny_lm_dir, bin_tokenizer_dir, **overrides)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_missing_key_is_named(originals, tower_dirs, tiny_lm_dir, bin_tokenizer_dir, tmp_path):
    weights = prismatic_weights(originals)
    del weights["vision_backbone"]["siglip_featurizer.blocks.1.attn.qkv.bias"]
    msg = _error(write_run(tmp_path, weights), tower_dirs, tiny_lm_dir, bin_tokenizer_dir)
    assert "vision_backbone.siglip_featurizer.blocks.1.attn.qkv.bias" in msg


def test_shape_mismatch_is_named(originals, tower_dirs, tiny_lm_dir, bin_tokenizer_dir, tmp_path):
    weights = prismatic_weights(originals)
    weights["projector"]["projector.4.weight"] = torch.zeros(64, 32)
    msg = _error(write_run(tmp_path, weights), tower_dirs, tiny_lm_dir, bin_tokenizer_dir)
    assert "projector.projector.4.weight has shape (64, 32)" in msg and "(64, 64)" in msg


def test_unknown_timm_key_is_refused(originals, tower_dirs, tiny_lm_dir, bin_tokenizer_dir, tmp_path):
    weights = prismatic_weights(originals)
    weights["vision_backbone"]["dino_featurizer.blocks.0.attn.q_norm.weight"] = torch.ones(16)
    msg = _error(write_run(tmp_path, weights), tower_dirs, tiny_lm_dir, bin_tokenizer_dir)
    assert "'dino_featurizer.blocks.0.attn.q_norm.weight'" in msg


def test_wrong_arch_and_order_are_refused(originals, tower_dirs, tiny_lm_dir, bin_tokenizer_dir, tmp_path):
    weights = prismatic_weights(originals)
    clip = write_run(tmp_path / "clip", weights, {**MINIVLA_MODEL, "vision_backbone_id": "clip-vit-l"})
    assert "'clip-vit-l' is not supported; supported: [" in _error(
        clip, tower_dirs, tiny_lm_dir, bin_tokenizer_dir
    )
    run = write_run(tmp_path / "run", weights)
    msg = _error(run, tower_dirs[::-1], tiny_lm_dir, bin_tokenizer_dir)
    assert "dino_featurizer is a timm dinov2 ViT" in msg
    msg = _error(run, tower_dirs, "Qwen/Qwen2.5-1.5B", bin_tokenizer_dir)
    assert "set --policy.lm_backbone=Qwen/Qwen2.5-0.5B" in msg


def test_not_a_run_is_refused(tower_dirs, tiny_lm_dir, bin_tokenizer_dir, tmp_path):
    msg = _error(tmp_path, tower_dirs, tiny_lm_dir, bin_tokenizer_dir)
    assert "missing" in msg and "config.json" in msg
    msg = _error("no-such-owner/no-such-vlm", tower_dirs, tiny_lm_dir, bin_tokenizer_dir)
    assert "cannot get config.json from hub repo 'no-such-owner/no-such-vlm'" in msg
    with pytest.raises(SaltMinivlaConfigError, match="vision_keypoints=0"):
        SaltMinivlaConfig(action_tokenizer="x", pretrained_vlm=str(tmp_path), vision_keypoints=4)
