"""Configuration of ``salt_minivla``: a miniVLA-style (Prismatic) policy over a frozen action tokenizer.

Belkhale & Sadigh 2024, "MiniVLA: A Better VLA with a Smaller Footprint" (openvla-mini), itself the
Prismatic VLM recipe of Karamcheti et al. 2024 / OpenVLA (Kim et al. 2024) with a Qwen2.5-0.5B LM. The
defaults take the *architecture* of miniVLA's ``prism-qwen25-extra-dinosiglip-224px-0_5b``: fused DINOv2
(ViT-L/14 with 4 registers) + SigLIP (So400m/14) patch features at 224 px, the second-to-last ViT layer, a
fused GELU MLP projector, Qwen2.5-0.5B, Qwen's chat prompt. By default they do not load that trained VLM: the
policy starts from raw Qwen2.5-0.5B, separately pretrained vision towers and a randomly initialised projector.
The paper fine-tunes from miniVLA's Prismatic checkpoint: ``--policy.pretrained_vlm=<run directory or hub id>``
(``configs/policy/salt_minivla_bridge.json``, the paper recipe) loads its projector and LM, and its towers
when the checkpoint holds them (docs/prismatic.md). Each decoded 8-step chunk is
executed open loop (``n_action_steps=8``), as the SALT paper does; miniVLA's SimplerEnv script instead
executes the first step and re-queries every step (``--policy.n_action_steps=1``). docs/deviations.md
lists every deviation from the paper and from miniVLA.

Fields marked *resolved* are filled by the policy the first time it is built (from the hub ids or local
directories named in the other fields) and saved with the policy, so that a saved policy rebuilds its
architecture and its frozen action tokenizer without access to the hub, the backbone directories or the
tokenizer directory; leave them unset on the command line.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

from draccus.utils import ParsingError
from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig
from lerobot.utils.constants import ACTION

logger = logging.getLogger(__name__)

# miniVLA's Qwen2.5 prompt (openvla-mini `QwenPromptBuilder`, model family "openvla"): the system prompt, the
# OpenVLA question as the user turn, then the assistant turn that the action tokens complete.
MINIVLA_QWEN_PROMPT = (
    "<|im_start|>system\nYou are Qwen, created by Alibaba Cloud. You are a helpful assistant.<|im_end|>\n"
    "<|im_start|>user\nWhat action should the robot take to {instruction}?<|im_end|>\n<|im_start|>assistant\n"
)

# miniVLA trains its LM on these two tokens after the action tokens: its Qwen prompt builder closes the
# assistant turn with <|im_end|> and ends the sequence with <|endoftext|> (openvla-mini RLDSBatchTransform,
# num_end_tokens = 2 for Qwen2TokenizerFast).
MINIVLA_END_TOKENS = ("<|im_end|>", "<|endoftext|>")

DTYPES = ("float32", "bfloat16")
ON_INVALID_CHUNK = ("warn", "raise")


class SaltMinivlaConfigError(ParsingError):
    """An invalid ``salt_minivla`` setting (raised by :class:`SaltMinivlaConfig` on construction).

    Deliberately not a ``ValueError``: draccus (the parser of ``lerobot-train`` / ``lerobot-eval``) turns a
    ``ValueError`` or ``TypeError`` from ``__post_init__`` into "Couldn't instantiate class SaltMinivlaConfig
    using the given arguments" and drops its message. A ``draccus.utils.ParsingError`` passes through with its
    text, so the CLI prints it as ``error: ... PreTrainedConfig: <this message>`` and exits 1.
    """


@PreTrainedConfig.register_subclass("salt_minivla")
@dataclass
class SaltMinivlaConfig(PreTrainedConfig):
    """Configuration for :class:`~lerobot_salt.policies.salt_minivla.SaltMinivlaPolicy`.

    Args:
        n_obs_steps: observation frames per prediction; the policy sees the current frame only (1).
        chunk_size: steps T per predicted chunk; must equal the tokenizer's ``chunk_size``.
        n_action_steps: steps of each decoded chunk executed open loop before predicting again (the paper
            executes the whole 8-step chunk; miniVLA's SimplerEnv script executes 1 and re-queries).
        normalization_mapping: LeRobot normalization per feature type. Actions use QUANTILES with the
            tokenizer's statistics (the one normalization of ``lerobot_salt.tokenizers.normalization``);
            images are normalized inside the policy per backbone; the state (an input only with
            ``use_state``) uses MEAN_STD then.
        use_state: also feed ``observation.state`` to the LM, as one prefix token (a GELU MLP from the state to
            the LM width) before the image patches. miniVLA does not (False, the paper recipe); a small policy
            trained from scratch on a CPU learns its chunks much faster with it (docs/closed_loop.md).
        aux_action_weight: 0 (the default; the paper recipe): the loss is the action tokens' cross-entropy.
            w > 0 adds ``w`` times the L1 of an auxiliary GELU-MLP head that regresses the normalized action chunk
            from the LM's state after the prompt (training only; actions are still decoded from the tokens):
            dense, ordinal gradients for the vision path, where a code's cross-entropy says only right or
            wrong (as pi0.5's "knowledge insulation" trains a continuous action expert beside FAST tokens).
        action_head_skip: add a learned, zero-initialised projection of [the state token, the mean image token]
            to the LM's state at every action position (and give both to the auxiliary head), so the
            observation reaches the action head beside the LM's own route (docs/closed_loop.md: it raised the
            held-out y error's image reliance from +6% to +19%). False (the default; the paper's architecture).
        aux_decode: a diagnostic (needs a policy trained with ``aux_action_weight > 0``): execute the auxiliary
            head's regressed chunk instead of decoding tokens, e.g. ``lerobot-eval --policy.aux_decode=true``,
            to tell what the LM knows from what its token head emits.
        batch_invariant: True (the default): ``select_action`` (the closed loop of ``lerobot-eval``) computes a
            batch one sample at a time (its prompt without the batch's left padding), so every sample's actions
            are bit for bit those of a batch of one and ``lerobot-eval --eval.batch_size=N`` plays exactly the
            sequential run's episodes. A batched matmul rounds differently from a single row (~1e-8 on the
            executed action) and SimplerEnv's contact physics amplifies that into other episodes
            (docs/simpler.md, "Speed"). False: one batched forward (faster on a GPU; results then depend on the
            batch size). ``predict_action_chunk`` (dataset evaluation) is always batched.
        action_tokenizer: directory or hub id of a tokenizer saved by ``lerobot-salt-train-tokenizer``
            (``bin``, ``fast``, ``vqvae``; a SALT tokenizer is saved as ``vqvae``).
        action_tokenizer_config: *resolved*: the tokenizer's config JSON (its weights are in the policy's
            safetensors, as the frozen sub-module ``action_tokenizer``).
        share_group_ids: residual-VQ tokenizers only: map all G groups to the same K LM ids (miniVLA's
            ``bridge_vq_extra``) instead of one block of K ids per group (the default; see ``action_vocab``).
        vision_backbones: one or more vision towers (hub ids or local directories loaded with transformers'
            ``from_pretrained``); with several, their patch features are concatenated channel-wise.
        vision_feature_layer: which hidden layer's patch features to use (-2: the second-to-last, as
            Prismatic); later layers are dropped from the model.
        image_keys: camera features fed to the policy, each as its own patch sequence; None uses every
            visual input feature of the dataset.
        vision_keypoints: 0 (the default; Prismatic): the towers' patch tokens. K > 0: each tower's feature
            map is pooled by a learned spatial softmax into K keypoints' expected (x, y) positions, fed as ONE
            token of 2K coordinates per camera (Levine et al. 2016; LeRobot's diffusion policy): a small tower
            trained from scratch localizes the object twice as well in half the steps (docs/closed_loop.md).
        freeze_vision_backbone: keep the vision towers frozen (OpenVLA / miniVLA fine-tune them: False).
        vision_backbone_configs: *resolved*: per backbone, its architecture config and image preprocessing
            (size, mean, std).
        pretrained_vlm: a Prismatic VLM run (directory with ``config.json`` + ``checkpoints/latest-checkpoint.pt``,
            that checkpoint file, or a hub id ``owner/name[/subdir]``), e.g. miniVLA's
            ``Stanford-ILIAD/prism-qwen25-extra-dinosiglip-224px-0_5b`` (the paper's start): its projector and LM,
            and its towers when saved (a VLM-stage checkpoint keeps the pretrained ones of ``vision_backbones``),
            replace the separate backbones and the random projector on the first build. ``vision_backbones``
            and ``lm_backbone`` still name the architectures and the LM tokenizer. None (the default): start
            from the separate backbones.
        lm_backbone: causal LM (hub id or local directory) with its tokenizer.
        lm_backbone_config: *resolved*: the LM's architecture config before the action rows were added.
        prompt_template: the instruction prompt; ``{instruction}`` is replaced by the task string.
        max_prompt_tokens: longest tokenized prompt; longer prompts lose words from the end of the
            instruction (with a warning), never the template.
        lowercase_instruction: lower-case the task string before it fills the template (miniVLA: True, at
            training and inference). False (the default, and what a config saved before the field loads as)
            keeps it as given.
        end_tokens: LM tokens (each one token of the LM's vocabulary) the LM is also trained to emit after each
            sample's action tokens, scored over the LM's full vocabulary; miniVLA's are ``MINIVLA_END_TOKENS``
            (``<|im_end|>``, ``<|endoftext|>``). Decoding is unchanged: it emits exactly the tokenizer's action
            tokens (its stop rule decides where a chunk ends), so end tokens only shape training. Empty (the
            default, and what a config saved before the field loads as): the loss covers the action tokens only.
        end_token_ids: *resolved*: the LM ids of ``end_tokens``.
        dtype: compute dtype. ``bfloat16``: mixed precision (fp32 master weights, bf16 autocast; lerobot-train
            turns it into Accelerate's ``bf16``), for GPUs; ``float32`` otherwise. On a CPU it falls back to
            float32 with a warning.
        gradient_checkpointing: recompute LM and vision activations in the backward pass to save memory.
        on_invalid_chunk: what the policy does when the tokenizer flags a decoded chunk as malformed:
            ``warn`` (log, count in ``policy.invalid_chunks``, execute the tokenizer's fallback chunk) or
            ``raise``.
        optimizer_lr: AdamW learning rate (OpenVLA / miniVLA: constant 2e-5).
        optimizer_weight_decay: AdamW weight decay (OpenVLA: 0).
        optimizer_grad_clip_norm: gradient clipping norm (Prismatic: 1.0).
    """

    # Input / output structure.
    n_obs_steps: int = 1
    chunk_size: int = 8
    n_action_steps: int = 8
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.QUANTILES,
        }
    )

    # Feed observation.state as one extra prefix token (miniVLA: False, images and instruction only).
    use_state: bool = False
    # > 0: add this weight times an auxiliary head's L1 regression of the normalized chunk (training only).
    aux_action_weight: float = 0.0
    # Add [state token, mean image token] (a zero-initialised projection) to every action position's LM state.
    action_head_skip: bool = False
    # Diagnostic: execute the auxiliary head's chunk instead of the decoded tokens (needs aux_action_weight > 0).
    aux_decode: bool = False
    # select_action one sample at a time: a sample's actions do not depend on the batch (batched eval == sequential).
    batch_invariant: bool = True

    # Action tokenizer (frozen).
    # Directory or hub id of a tokenizer saved by lerobot-salt-train-tokenizer (bin | fast | vqvae; SALT saves as vqvae).
    action_tokenizer: str | None = None
    # Resolved: the tokenizer's config JSON, saved so the policy reloads without the tokenizer directory.
    action_tokenizer_config: dict[str, Any] | None = None
    # Residual VQ only: all groups share one block of K LM ids (miniVLA) instead of one block per group.
    share_group_ids: bool = False

    # Vision.
    # Vision towers (hub ids or directories); several are fused channel-wise (miniVLA: DINOv2-L/14-reg4 + SigLIP-So400m).
    vision_backbones: list[str] = field(
        default_factory=lambda: ["facebook/dinov2-with-registers-large", "google/siglip-so400m-patch14-224"]
    )
    # Hidden layer whose patch tokens are used (Prismatic: -2, the second-to-last); later layers are dropped.
    vision_feature_layer: int = -2
    # Camera features to use (each adds one patch sequence); None = every visual input feature.
    image_keys: list[str] | None = None
    # 0: patch tokens (Prismatic); K > 0: K spatial-softmax keypoints per tower, one token of 2K coordinates.
    vision_keypoints: int = 0
    # Freeze the vision towers (OpenVLA and miniVLA fine-tune them).
    freeze_vision_backbone: bool = False
    # Resolved: architecture config and image preprocessing (size, mean, std) of each vision tower.
    vision_backbone_configs: list[dict[str, Any]] | None = None

    # Start from a trained Prismatic VLM (run dir or hub id; the paper: miniVLA's base VLM); None = separate backbones.
    pretrained_vlm: str | None = None

    # Language model.
    # Causal LM and its tokenizer (hub id or directory).
    lm_backbone: str = "Qwen/Qwen2.5-0.5B"
    # Resolved: the LM's architecture config (before the action rows are appended to its vocabulary).
    lm_backbone_config: dict[str, Any] | None = None
    # Instruction prompt; "{instruction}" is replaced by the task string (miniVLA's Qwen chat prompt).
    prompt_template: str = MINIVLA_QWEN_PROMPT
    # Longest tokenized prompt; longer instructions are cut at a word boundary with a warning.
    max_prompt_tokens: int = 96
    # Lower-case the task string in the prompt (miniVLA: true); false keeps it as given.
    lowercase_instruction: bool = False
    # LM tokens trained after the action tokens (miniVLA: ["<|im_end|>", "<|endoftext|>"]); [] = action tokens only.
    end_tokens: list[str] = field(default_factory=list)
    # Resolved: the LM ids of end_tokens.
    end_token_ids: list[int] | None = None

    # Precision and memory.
    # "bfloat16" (mixed precision, GPU) or "float32"; a CPU run falls back to float32.
    dtype: str = "bfloat16"
    # Recompute activations in the backward pass (LM and vision towers).
    gradient_checkpointing: bool = False

    # Inference.
    # A decoded chunk the tokenizer flags as malformed: "warn" (count, execute the tokenizer's fallback) | "raise".
    on_invalid_chunk: str = "warn"

    # Training preset (OpenVLA / miniVLA: AdamW, constant lr 2e-5, no weight decay, clip 1.0).
    optimizer_lr: float = 2e-5
    optimizer_weight_decay: float = 0.0
    optimizer_grad_clip_norm: float = 1.0

    # The base class defaults to pushing to the Hub (which then needs a repo_id); training offline is the norm.
    push_to_hub: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.action_tokenizer is None and self.action_tokenizer_config is None:
            raise SaltMinivlaConfigError(
                "salt_minivla needs an action tokenizer: pass --policy.action_tokenizer=<directory or hub id> "
                "of a tokenizer saved by `lerobot-salt-train-tokenizer` (bin, fast, vqvae or salt)"
            )
        if self.n_obs_steps != 1:
            raise SaltMinivlaConfigError(
                f"salt_minivla sees the current frame only; got n_obs_steps={self.n_obs_steps}"
            )
        if not 1 <= self.n_action_steps <= self.chunk_size:
            raise SaltMinivlaConfigError(
                f"n_action_steps must be in [1, chunk_size]. Got {self.n_action_steps} for `n_action_steps` "
                f"and {self.chunk_size} for `chunk_size`."
            )
        if not self.vision_backbones:
            raise SaltMinivlaConfigError(
                "vision_backbones must name at least one vision tower (hub id or directory)"
            )
        if self.vision_backbone_configs is not None and len(self.vision_backbone_configs) != len(
            self.vision_backbones
        ):
            raise SaltMinivlaConfigError(
                f"vision_backbone_configs has {len(self.vision_backbone_configs)} entries for "
                f"{len(self.vision_backbones)} vision_backbones; leave it unset, the policy fills it"
            )
        if not self.aux_action_weight >= 0:
            raise SaltMinivlaConfigError(
                f"aux_action_weight must be >= 0 (0: off); got {self.aux_action_weight}"
            )
        if self.aux_decode and not self.aux_action_weight > 0:
            raise SaltMinivlaConfigError(
                "aux_decode executes the auxiliary head, which only a policy trained with aux_action_weight > 0 has"
            )
        if self.vision_keypoints < 0:
            raise SaltMinivlaConfigError(
                f"vision_keypoints must be >= 0 (0: patch tokens); got {self.vision_keypoints}"
            )
        if self.vision_feature_layer >= 0:
            raise SaltMinivlaConfigError(
                f"vision_feature_layer counts from the end (-1, -2, ...); got {self.vision_feature_layer}"
            )
        if self.pretrained_vlm is not None and (
            not self.pretrained_vlm or self.vision_keypoints or self.vision_feature_layer != -2
        ):
            raise SaltMinivlaConfigError(
                f"pretrained_vlm={self.pretrained_vlm!r} needs a run directory or hub id, and Prismatic's patch "
                f"features: vision_feature_layer=-2 and vision_keypoints=0 (got {self.vision_feature_layer}, "
                f"{self.vision_keypoints})"
            )
        if "{instruction}" not in self.prompt_template:
            raise SaltMinivlaConfigError(
                f"prompt_template must contain '{{instruction}}'; got {self.prompt_template!r}"
            )
        if self.max_prompt_tokens < 1:
            raise SaltMinivlaConfigError(f"max_prompt_tokens must be >= 1, got {self.max_prompt_tokens}")
        if any(not isinstance(t, str) or not t for t in self.end_tokens):
            raise SaltMinivlaConfigError(
                f"end_tokens must be non-empty token strings of the LM's vocabulary; got {self.end_tokens!r}"
            )
        if self.end_token_ids is not None and len(self.end_token_ids) != len(self.end_tokens):
            raise SaltMinivlaConfigError(
                f"end_token_ids has {len(self.end_token_ids)} entries for {len(self.end_tokens)} end_tokens; "
                "leave it unset, the policy fills it"
            )
        if self.dtype not in DTYPES:
            raise SaltMinivlaConfigError(f"dtype must be one of {DTYPES}, got {self.dtype!r}")
        if self.on_invalid_chunk not in ON_INVALID_CHUNK:
            raise SaltMinivlaConfigError(
                f"on_invalid_chunk must be one of {ON_INVALID_CHUNK}, got {self.on_invalid_chunk!r}"
            )
        if self.dtype == "bfloat16" and self.device == "cpu":
            logger.warning("salt_minivla: dtype=bfloat16 is for GPUs; running on CPU in float32 instead.")
            self.dtype = "float32"
        if self.use_state and self.normalization_mapping.get("STATE") == NormalizationMode.IDENTITY:
            # The state token's MLP wants unit-scale inputs (EE metres, radians and a 0..1 gripper are not).
            self.normalization_mapping = {**self.normalization_mapping, "STATE": NormalizationMode.MEAN_STD}

    def validate_features(self) -> None:
        """Require a 1-D action output and the configured camera inputs (at least one)."""
        if ACTION not in (self.output_features or {}):
            raise ValueError(
                f"salt_minivla needs an {ACTION!r} output feature; got {sorted(self.output_features or {})}"
            )
        if len(self.output_features[ACTION].shape) != 1:
            raise ValueError(
                f"the action feature must be 1-D (D,), got shape {self.output_features[ACTION].shape}"
            )
        available = sorted(self.image_features)
        if not available:
            raise ValueError(
                f"salt_minivla needs at least one image input; the input features are {sorted(self.input_features or {})}"
            )
        missing = [k for k in self.image_keys or [] if k not in available]
        if missing:
            raise ValueError(
                f"image_keys {missing} are not image features of the dataset; available: {available}"
            )
        if self.use_state:
            state = self.robot_state_feature
            if state is None or len(state.shape) != 1:
                raise ValueError(
                    "use_state=true needs a 1-D observation.state input feature; the input features are "
                    f"{ {k: tuple(f.shape) for k, f in (self.input_features or {}).items()} }"
                )

    @property
    def state_dim(self) -> int:
        """Dimension of ``observation.state`` (0 when the policy does not read it)."""
        return int(self.robot_state_feature.shape[0]) if self.use_state else 0

    @property
    def camera_keys(self) -> list[str]:
        """The camera features the policy reads, in a fixed order."""
        return list(self.image_keys) if self.image_keys else sorted(self.image_features)

    @property
    def action_dim(self) -> int:
        """Action dimension D of the output feature."""
        return int(self.output_features[ACTION].shape[0])

    def get_optimizer_preset(self) -> AdamWConfig:
        """AdamW with the OpenVLA / miniVLA settings (constant learning rate)."""
        return AdamWConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> None:
        """No scheduler: OpenVLA and miniVLA train at a constant learning rate."""
        return None

    @property
    def observation_delta_indices(self) -> None:
        """The current frame only."""
        return None

    @property
    def action_delta_indices(self) -> list[int]:
        """The chunk to predict: the current and the next ``chunk_size - 1`` actions."""
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        """Rewards are not used."""
        return None
