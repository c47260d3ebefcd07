"""Start ``salt_minivla`` from a trained Prismatic VLM: its vision towers, projector and LM (``--policy.pretrained_vlm``).

The SALT paper fine-tunes from miniVLA's base VLM ``prism-qwen25-extra-dinosiglip-224px+0_5b`` (Belkhale &
Sadigh 2024, built with the Prismatic code of Karamcheti et al. 2024). A Prismatic run directory holds

    <run>/config.json                        {"model": {"model_id", "vision_backbone_id", "llm_backbone_id",
                                                        "arch_specifier", "image_resize_strategy", ...}, ...}
    <run>/checkpoints/latest-checkpoint.pt   {"model": {"projector": {...}, "llm_backbone": {...},
                                                        ["vision_backbone": {...}]}, ["optimizer": ...]}

Convention (the wire format, docs/prismatic.md has the sources): the checkpoint keeps only the modules the last
training stage trained. Prismatic's VLM stage (``finetune``) freezes the towers, so a base VLM such as
miniVLA's has no ``vision_backbone``: its towers are timm's pretrained DINOv2 / SigLIP, here the transformers
towers of ``vision_backbones`` (the same released weights). A full fine-tune (``full-finetune``,
``vla-full-train``) also saves ``vision_backbone``, whose timm ViT weights are mapped onto those towers.
Inside each module the keys are its ``state_dict`` keys:

    vision_backbone  "<featurizer>.<timm ViT key>", featurizer "dino_featurizer" / "siglip_featurizer" (fused
                     towers, concatenated channel-wise in that order) or "featurizer" (one tower)
    projector        "projector.{0,2,4}.{weight,bias}" (fused-gelu-mlp: Linear, GELU, Linear, GELU, Linear) or
                     "projector.{0,2}.*" (gelu-mlp)
    llm_backbone     "llm.<transformers causal-LM key>" (the vocabulary as Prismatic resized it: miniVLA adds 256
                     "<|extra_i|>" tokens and pads to a multiple of 64, 151,936 rows for Qwen2.5)

timm -> transformers (exact; ``tests/policies/test_prismatic.py`` checks the patch features against timm's
forward): the fused ``attn.qkv`` rows split into query / key / value (in that order); ``ls1`` / ``ls2.gamma``
-> layer scales; DINOv2 (``no_embed_class``): timm's ``cls_token`` already holds the class position code, so
transformers' class position is zero and its patch positions are timm's ``pos_embed``; ``reg_token`` ->
``register_tokens``; timm's final ``norm`` -> ``layernorm`` / ``post_layernorm`` (unused at layer -2). The
blocks after the feature layer and SigLIP's attention-pool head (``attn_pool.*``) are unused by Prismatic's
layer -2 patch features and are skipped. timm (0.9.10, Prismatic's pin) runs SigLIP with the exact (erf) GELU
where transformers' SigLIP config says ``gelu_pytorch_tanh``: the tower takes timm's, which the VLM was
trained on.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from lerobot_salt.policies.salt_minivla.backbones import _config_from_dict

# Run-directory layout (prismatic/models/load.py).
CONFIG_FILE = "config.json"
CHECKPOINT_FILE = "checkpoints/latest-checkpoint.pt"
# The checkpoint's modules (PrismaticVLM.all_module_keys).
VISION, PROJECTOR, LLM = "vision_backbone", "projector", "llm_backbone"

# timm's normalization of each tower kind (timm 0.9.10 pretrained configs: DINOv2 IMAGENET_DEFAULT_*, SigLIP
# the ViT default IMAGENET_INCEPTION_*), applied after Prismatic's "resize-naive" resize to the image size.
IMAGENET_MEAN, IMAGENET_STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)
HALF = (0.5, 0.5, 0.5)
# Tower kind -> (transformers model_type that reproduces it, image mean, image std).
TOWER_KINDS = {
    "dinov2": ("dinov2_with_registers", IMAGENET_MEAN, IMAGENET_STD),
    "siglip": ("siglip_vision_model", HALF, HALF),
}
# Prismatic vision_backbone_id -> (image size, ((featurizer key prefix, tower kind), ...) in concat order)
# (prismatic/models/materialize.py, backbones/vision/{dinosiglip,dinov2,siglip}_vit.py; timm ids in docs).
VISION_BACKBONES = {
    "dinosiglip-vit-so-224px": (224, (("dino_featurizer", "dinov2"), ("siglip_featurizer", "siglip"))),
    "dinosiglip-vit-so-384px": (384, (("dino_featurizer", "dinov2"), ("siglip_featurizer", "siglip"))),
    "dinov2-vit-l": (224, (("featurizer", "dinov2"),)),
    "siglip-vit-so400m": (224, (("featurizer", "siglip"),)),
    "siglip-vit-so400m-384px": (384, (("featurizer", "siglip"),)),
}
# Prismatic llm_backbone_id -> the transformers LM it wraps (prismatic/models/backbones/llm/qwen25.py).
LLM_BACKBONES = {
    "qwen25-0_5b-extra": "Qwen/Qwen2.5-0.5B",
    "qwen25-0_5b-pure": "Qwen/Qwen2.5-0.5B",
    "qwen25-1_5b-pure": "Qwen/Qwen2.5-1.5B",
    "qwen25-3b-pure": "Qwen/Qwen2.5-3B",
    "qwen25-7b-pure": "Qwen/Qwen2.5-7B",
}
# timm keys that Prismatic's layer -2 patch features never read (besides the blocks after the feature layer).
UNUSED_TIMM_PREFIXES = ("attn_pool.", "head.", "fc_norm.")


class PrismaticCheckpointError(ValueError):
    """A Prismatic checkpoint that does not fit ``salt_minivla``: one line naming the file, key or field."""


@dataclass
class PrismaticVLM:
    """A loaded Prismatic run: its ``config.json`` model section and the checkpoint's module state dicts."""

    source: str
    model: dict[str, Any]
    weights: dict[str, dict[str, Tensor]]

    @property
    def has_vision(self) -> bool:
        """Whether the checkpoint holds the towers (a full fine-tune) or only projector + LM (a VLM stage)."""
        return VISION in self.weights

    @property
    def image_size(self) -> int:
        """The towers' input size (Prismatic resizes every image to it)."""
        return VISION_BACKBONES[self.model["vision_backbone_id"]][0]

    @property
    def featurizers(self) -> tuple[tuple[str, str], ...]:
        """(key prefix, tower kind) of each tower, in Prismatic's concatenation order."""
        return VISION_BACKBONES[self.model["vision_backbone_id"]][1]

    @property
    def fused_projector(self) -> bool:
        """``fused-gelu-mlp`` (True) or ``gelu-mlp`` (False)."""
        return self.model["arch_specifier"].endswith("fused-gelu-mlp")

    def _fail(self, message: str) -> PrismaticCheckpointError:
        return PrismaticCheckpointError(f"pretrained_vlm {self.source!r}: {message}")

    # ------------------------------------------------------------------------------------ records
    def fit_records(
        self, vision_names: list[str], vision_records: list[dict[str, Any]], lm_record: dict
    ) -> None:
        """Make the resolved backbone records (in place) build the modules this checkpoint's weights fit.

        The towers' architectures stay those of ``vision_backbones`` and the LM's that of ``lm_backbone``; the
        checkpoint sets what Prismatic changed: the input size, mean and std of each tower (timm's), SigLIP's
        exact GELU, a tower's position grid (when it holds the towers), and the LM's vocabulary rows.
        """
        if len(vision_records) != len(self.featurizers):
            raise self._fail(
                f"{self.model['vision_backbone_id']} has {len(self.featurizers)} tower(s) "
                f"{[k for _, k in self.featurizers]}, but vision_backbones names {len(vision_records)}: {vision_names}"
            )
        size = self.image_size
        for (prefix, kind), name, record in zip(self.featurizers, vision_names, vision_records, strict=True):
            model_type, mean, std = TOWER_KINDS[kind]
            if record["config"].get("model_type") != model_type:
                raise self._fail(
                    f"its {prefix} is a timm {kind} ViT, but vision backbone {name!r} is a "
                    f"{record['config'].get('model_type')!r}; give vision_backbones in Prismatic's order as "
                    f"{[TOWER_KINDS[k][0] for _, k in self.featurizers]} towers"
                )
            if not self.has_vision and list(record["image_size"]) != [size, size]:
                raise self._fail(
                    f"the towers read {size}x{size} px but vision backbone {name!r} reads "
                    f"{record['image_size']}; name towers of that input size in vision_backbones"
                )
            record.update(image_size=[size, size], image_mean=list(mean), image_std=list(std))
            if kind == "siglip":  # timm's nn.GELU (erf), not transformers' tanh approximation
                record["config"]["hidden_act"] = "gelu"
            if self.has_vision:
                self._fit_tower_record(prefix, kind, name, record)
        embed = self._get(LLM, "llm.model.embed_tokens.weight")
        lm_record["vocab_size"] = int(embed.shape[0])  # Prismatic's resized vocabulary

    def _fit_tower_record(self, prefix: str, kind: str, name: str, record: dict[str, Any]) -> None:
        """Check the checkpoint tower's depth and grid against ``record``; give DINOv2 the checkpoint's grid."""
        config = _config_from_dict(record["config"])
        depth = len({k.split(".")[2] for k in self.weights[VISION] if k.startswith(f"{prefix}.blocks.")})
        if depth != config.num_hidden_layers:
            raise self._fail(
                f"its {prefix} has {depth} blocks but vision backbone {name!r} has {config.num_hidden_layers} "
                "layers; name the tower architecture it was trained with in vision_backbones"
            )
        positions = int(self._get(VISION, f"{prefix}.pos_embed").shape[1])
        patch = int(self._get(VISION, f"{prefix}.patch_embed.proj.weight").shape[-1])
        grid = math.isqrt(positions)
        if grid * grid != positions or grid * patch != self.image_size:
            raise self._fail(
                f"{VISION}.{prefix}.pos_embed has {positions} positions of {patch} px patches, not the "
                f"{self.image_size} px square grid of {self.model['vision_backbone_id']}"
            )
        if kind == "dinov2":  # the stored grid, so that transformers never interpolates it
            record["config"]["image_size"] = self.image_size

    # ------------------------------------------------------------------------------------ weights
    def _get(self, module: str, key: str) -> Tensor:
        if key not in self.weights[module]:
            raise self._fail(
                f"the checkpoint has no {module}.{key}; not a Prismatic {self._arch()} checkpoint"
            )
        return self.weights[module][key]

    def _arch(self) -> str:
        return f"{self.model['vision_backbone_id']} + {self.model['llm_backbone_id']}"

    def load_towers(self, towers: list[nn.Module]) -> None:
        """Copy the checkpoint's timm towers into the (truncated) transformers towers; no-op without them."""
        if not self.has_vision:
            return
        used: set[str] = set()
        for (prefix, kind), tower in zip(self.featurizers, towers, strict=True):
            layers = int(tower.config.num_hidden_layers)
            if kind == "dinov2":
                mapping = _dinov2_keys(layers)
            else:  # a SigLIP tower may keep its (unused) pooling head: it takes timm's attn_pool
                mapping = _siglip_keys(layers, head=any(".head." in k for k in tower.state_dict()))
            state = {}
            for ours, (theirs, convert) in mapping.items():
                tensors = [self._get(VISION, f"{prefix}.{k}") for k in theirs]
                used.update(f"{prefix}.{k}" for k in theirs)
                state[ours] = convert(*tensors)
            _load_exact(tower, state, f"{VISION}.{prefix}", self._fail)
            depth = len({k.split(".")[2] for k in self.weights[VISION] if k.startswith(f"{prefix}.blocks.")})
            unused = [f"{prefix}.blocks.{i}." for i in range(layers, depth)]
            unused += [f"{prefix}.{p}" for p in UNUSED_TIMM_PREFIXES]
            used.update(k for k in self.weights[VISION] if k.startswith(tuple(unused)))
        unknown = sorted(set(self.weights[VISION]) - used)
        if unknown:
            raise self._fail(
                f"{VISION} key {unknown[0]!r} ({len(unknown)} unknown) has no place in the towers; not a Prismatic "
                f"{self.model['vision_backbone_id']} checkpoint"
            )

    def load_projector(self, projector: nn.Module) -> None:
        """Copy Prismatic's projector (``projector.N.*`` -> our ``mlp.N.*``)."""
        if self.fused_projector != (len(projector.mlp) == 5):
            raise self._fail(
                f"its projector is {self.model['arch_specifier']} but salt_minivla's is "
                f"{'fused-gelu-mlp' if len(projector.mlp) == 5 else 'gelu-mlp'} (fused exactly when several towers)"
            )
        state = {}
        for key, value in self.weights[PROJECTOR].items():
            if not key.startswith("projector."):
                raise self._fail(f"{PROJECTOR} key {key!r} is not a projector.<layer> key of Prismatic's MLP")
            state["mlp." + key.removeprefix("projector.")] = value
        _load_exact(projector, state, PROJECTOR, self._fail, theirs=lambda k: "projector." + k[len("mlp.") :])

    def load_lm(self, lm: nn.Module) -> None:
        """Copy Prismatic's LM (``llm.<key>`` -> ``<key>``) into the transformers causal LM."""
        state = {}
        for key, value in self.weights[LLM].items():
            if not key.startswith("llm."):
                raise self._fail(
                    f"{LLM} key {key!r} is not an llm.<transformers key> of Prismatic's LLM wrapper"
                )
            if not key.endswith("rotary_emb.inv_freq"):  # a buffer older transformers saved; recomputed
                state[key.removeprefix("llm.")] = value
        tied = "lm_head.weight" in state and getattr(lm.config, "tie_word_embeddings", False)
        if tied and not torch.equal(state["lm_head.weight"], state.get("model.embed_tokens.weight")):
            raise self._fail(
                f"{LLM}.llm.lm_head.weight differs from llm.model.embed_tokens.weight, but lm_backbone ties them"
            )
        _load_exact(lm, state, LLM, self._fail, theirs=lambda k: "llm." + k)


def _load_exact(module: nn.Module, state: dict[str, Tensor], where: str, fail, theirs=lambda k: k) -> None:
    """Load ``state`` into ``module``: every key, every shape, nothing extra (a tied weight may be absent)."""
    own = module.state_dict()
    present = {own[k].data_ptr() for k in state if k in own}
    for key, param in own.items():
        if key not in state and param.data_ptr() not in present:
            raise fail(
                f"the checkpoint has no {where}.{theirs(key)} (for {key}); not a Prismatic checkpoint of this model"
            )
    for key, value in state.items():
        if key not in own:
            raise fail(
                f"{where}.{theirs(key)} has no place in salt_minivla's module; not a checkpoint of this model"
            )
        if tuple(value.shape) != tuple(own[key].shape):
            raise fail(
                f"{where}.{theirs(key)} has shape {tuple(value.shape)} but salt_minivla's {key} is "
                f"{tuple(own[key].shape)}; the backbones named in the policy config are not this checkpoint's"
            )
    module.load_state_dict(state, strict=False)


def _same(x: Tensor) -> Tensor:
    return x


def _qkv(part: int):
    """Rows ``part`` (0 query, 1 key, 2 value) of timm's fused qkv: its output is (3, heads, head_dim)-major."""
    return lambda x: x.chunk(3, dim=0)[part]


# A block's query / key / value modules and its renamed modules (ours -> timm's), per transformers model.
_DINOV2_BLOCK = (
    ["attention.attention.query", "attention.attention.key", "attention.attention.value"],
    {"norm1": "norm1", "norm2": "norm2", "attention.output.dense": "attn.proj"},
)
_SIGLIP_BLOCK = (
    ["self_attn.q_proj", "self_attn.k_proj", "self_attn.v_proj"],
    {"layer_norm1": "norm1", "layer_norm2": "norm2", "self_attn.out_proj": "attn.proj"},
)


def _block_keys(
    ours: str, theirs: str, qkv: list[str], renamed: dict[str, str]
) -> dict[str, tuple[tuple[str, ...], Any]]:
    """One timm ViT block (``theirs``, e.g. ``blocks.3.``) -> a transformers encoder layer (``ours``).

    timm's fused ``attn.qkv`` splits into the ``qkv`` modules (query, key, value); the norms and the
    attention output take the ``renamed`` names (ours -> timm's); the MLP keeps timm's ``mlp.fc1`` / ``mlp.fc2``.
    """
    keys = {}
    for j, name in enumerate(qkv):
        for p in ("weight", "bias"):
            keys[f"{ours}{name}.{p}"] = ((f"{theirs}attn.qkv.{p}",), _qkv(j))
    for a, b in {**renamed, "mlp.fc1": "mlp.fc1", "mlp.fc2": "mlp.fc2"}.items():
        for p in ("weight", "bias"):
            keys[f"{ours}{a}.{p}"] = ((f"{theirs}{b}.{p}",), _same)
    return keys


def _dinov2_keys(layers: int) -> dict[str, tuple[tuple[str, ...], Any]]:
    """Map each ``Dinov2WithRegistersModel`` key -> (timm keys, conversion)."""
    keys = {
        "embeddings.cls_token": (("cls_token",), _same),
        "embeddings.mask_token": (("cls_token",), lambda c: torch.zeros_like(c[0])),  # unused (no masking)
        "embeddings.register_tokens": (("reg_token",), _same),
        # No class position in timm (it is folded into cls_token): a zero row, then the patch positions.
        "embeddings.position_embeddings": (
            ("pos_embed",),
            lambda p: torch.cat([torch.zeros_like(p[:, :1]), p], 1),
        ),
        "embeddings.patch_embeddings.projection.weight": (("patch_embed.proj.weight",), _same),
        "embeddings.patch_embeddings.projection.bias": (("patch_embed.proj.bias",), _same),
        "layernorm.weight": (("norm.weight",), _same),
        "layernorm.bias": (("norm.bias",), _same),
    }
    for i in range(layers):
        ours, theirs = f"encoder.layer.{i}.", f"blocks.{i}."
        keys.update(_block_keys(ours, theirs, *_DINOV2_BLOCK))
        keys[f"{ours}layer_scale1.lambda1"] = ((f"{theirs}ls1.gamma",), _same)
        keys[f"{ours}layer_scale2.lambda1"] = ((f"{theirs}ls2.gamma",), _same)
    return keys


def _siglip_keys(layers: int, head: bool) -> dict[str, tuple[tuple[str, ...], Any]]:
    """Map each ``SiglipVisionModel`` key -> (timm keys, conversion).

    With ``head``, transformers' pooling head takes timm's ``attn_pool`` (latent -> probe; its ``q`` and
    ``kv`` rows, query then key then value, -> the ``nn.MultiheadAttention`` in-projection).
    """
    v = "vision_model."
    keys = {
        f"{v}embeddings.patch_embedding.weight": (("patch_embed.proj.weight",), _same),
        f"{v}embeddings.patch_embedding.bias": (("patch_embed.proj.bias",), _same),
        f"{v}embeddings.position_embedding.weight": (("pos_embed",), lambda p: p[0]),  # (1, N, C) -> (N, C)
        f"{v}post_layernorm.weight": (("norm.weight",), _same),
        f"{v}post_layernorm.bias": (("norm.bias",), _same),
    }
    if head:
        h, a = f"{v}head.", "attn_pool."
        keys[f"{h}probe"] = ((f"{a}latent",), _same)
        keys[f"{h}attention.in_proj_weight"] = (
            (f"{a}q.weight", f"{a}kv.weight"),
            lambda q, kv: torch.cat([q, kv]),
        )
        keys[f"{h}attention.in_proj_bias"] = ((f"{a}q.bias", f"{a}kv.bias"), lambda q, kv: torch.cat([q, kv]))
        for ours, theirs in [
            ("attention.out_proj", "proj"),
            ("layernorm", "norm"),
            ("mlp.fc1", "mlp.fc1"),
            ("mlp.fc2", "mlp.fc2"),
        ]:
            for p in ("weight", "bias"):
                keys[f"{h}{ours}.{p}"] = ((f"{a}{theirs}.{p}",), _same)
    for i in range(layers):
        keys.update(_block_keys(f"{v}encoder.layers.{i}.", f"blocks.{i}.", *_SIGLIP_BLOCK))
    return keys


# ---------------------------------------------------------------------------------------- loading
def load_prismatic(source: str, lm_backbone: str) -> PrismaticVLM:
    """A Prismatic run from a directory, its ``checkpoints/<name>.pt`` file, or a hub id (``owner/name[/subdir]``).

    ``lm_backbone`` (the policy's) must be the hub LM the run wraps, or a local directory (whose architecture
    the LM weights are then checked against, key by key). The checkpoint is read with
    ``torch.load(weights_only=True)`` (tensors and containers only, no code).
    """
    config_path, checkpoint_path = _run_files(source)
    try:
        raw = json.loads(Path(config_path).read_text())
    except (OSError, ValueError) as e:
        raise PrismaticCheckpointError(f"pretrained_vlm {source!r}: cannot read {config_path}: {e}") from e
    if not isinstance(raw, dict) or not isinstance(raw.get("model"), dict):
        hint = (
            " (a VLA run; pass the base VLM's run directory)"
            if isinstance(raw, dict) and "vla" in raw
            else ""
        )
        raise PrismaticCheckpointError(
            f"pretrained_vlm {source!r}: {config_path} has no 'model' section{hint}"
        )
    model = raw["model"]
    for field in ("vision_backbone_id", "llm_backbone_id", "arch_specifier"):
        if not isinstance(model.get(field), str):
            raise PrismaticCheckpointError(f"pretrained_vlm {source!r}: {config_path} has no model.{field}")
    if model["vision_backbone_id"] not in VISION_BACKBONES:
        raise PrismaticCheckpointError(
            f"pretrained_vlm {source!r}: vision_backbone_id {model['vision_backbone_id']!r} is not supported; "
            f"supported: {sorted(VISION_BACKBONES)}"
        )
    if not model["arch_specifier"].endswith("gelu-mlp"):
        raise PrismaticCheckpointError(
            f"pretrained_vlm {source!r}: arch_specifier {model['arch_specifier']!r} is not supported; salt_minivla's "
            "projector is Prismatic's gelu-mlp (one tower) or fused-gelu-mlp (fused towers)"
        )
    known = LLM_BACKBONES.get(model["llm_backbone_id"])
    if known is not None and known != lm_backbone and not Path(lm_backbone).expanduser().is_dir():
        raise PrismaticCheckpointError(
            f"pretrained_vlm {source!r}: its LM is {model['llm_backbone_id']} ({known}) but lm_backbone is "
            f"{lm_backbone!r}; set --policy.lm_backbone={known}"
        )
    if model.get("image_resize_strategy", "resize-naive") != "resize-naive":
        raise PrismaticCheckpointError(
            f"pretrained_vlm {source!r}: image_resize_strategy {model['image_resize_strategy']!r} is not supported; "
            "salt_minivla resizes each image to the towers' size (Prismatic's resize-naive)"
        )
    try:
        try:  # memory-mapped: the tensors are read as they are copied into the policy
            checkpoint = torch.load(checkpoint_path, map_location="cpu", weights_only=True, mmap=True)
        except RuntimeError as e:  # a file in torch's legacy (non-zip) format cannot be mapped
            if "mmap" not in str(e):
                raise
            checkpoint = torch.load(checkpoint_path, map_location="cpu", weights_only=True)
    except Exception as e:  # unpickling errors span many lines: keep the first
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise PrismaticCheckpointError(
            f"pretrained_vlm {source!r}: cannot load {checkpoint_path} with torch.load(weights_only=True): {first}"
        ) from e
    weights = checkpoint.get("model") if isinstance(checkpoint, dict) else None
    if not isinstance(weights, dict) or PROJECTOR not in weights or LLM not in weights:
        found = sorted(weights) if isinstance(weights, dict) else type(weights).__name__
        raise PrismaticCheckpointError(
            f"pretrained_vlm {source!r}: {checkpoint_path} needs ['model']['{PROJECTOR}'] and ['model']['{LLM}']; "
            f"found {found}"
        )
    return PrismaticVLM(source=source, model=model, weights=weights)


def _run_files(source: str) -> tuple[Path, Path]:
    """(config.json, checkpoint) of a run directory, a checkpoint file in one, or a hub repo (downloaded)."""
    path = Path(source).expanduser()
    if path.is_file():
        if path.parent.name != "checkpoints":
            raise PrismaticCheckpointError(
                f"pretrained_vlm {source!r}: a checkpoint file must lie in <run>/checkpoints/ beside <run>/config.json"
            )
        run, checkpoint = path.parent.parent, path
    elif path.is_dir():
        run, checkpoint = path, path / CHECKPOINT_FILE
    elif source.startswith((".", "/", "~")) or len(source.split("/")) < 2:
        raise PrismaticCheckpointError(
            f"pretrained_vlm {source!r}: no such directory or file (a hub id reads owner/name[/subdir])"
        )
    else:
        return _download(source)
    for needed in (run / CONFIG_FILE, checkpoint):
        if not needed.is_file():
            raise PrismaticCheckpointError(
                f"pretrained_vlm {source!r}: missing {needed}; a Prismatic run holds {CONFIG_FILE} and {CHECKPOINT_FILE}"
            )
    return run / CONFIG_FILE, checkpoint


def _download(source: str) -> tuple[Path, Path]:
    """``owner/name[/subdir]``: the run's two files from that hub repo (TRI-ML/prismatic-vlms keeps one run per subdir)."""
    from huggingface_hub import hf_hub_download

    parts = source.split("/")
    repo, sub = "/".join(parts[:2]), "/".join(parts[2:])
    files = []
    for name in (CONFIG_FILE, CHECKPOINT_FILE):
        filename = f"{sub}/{name}" if sub else name
        try:
            files.append(Path(hf_hub_download(repo_id=repo, filename=filename)))
        except Exception as e:
            first = str(e).strip().splitlines()[0] if str(e).strip() else ""
            raise PrismaticCheckpointError(
                f"pretrained_vlm {source!r}: cannot get {filename} from hub repo {repo!r} ({type(e).__name__}: "
                f"{first}); download the run and pass its directory"
            ) from e
    return files[0], files[1]
