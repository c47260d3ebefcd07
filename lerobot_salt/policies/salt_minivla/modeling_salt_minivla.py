"""``salt_minivla``: a miniVLA-style policy that predicts the action-token ids of a frozen tokenizer.

Belkhale & Sadigh 2024 (miniVLA) / Kim et al. 2024 (OpenVLA): a Prismatic VLM whose LM emits action tokens;
here the tokens are those of any lerobot-salt tokenizer (Bin, FAST, VQ-VAE or SALT), held by the policy as a
frozen sub-module that decodes them into an action chunk (the pi0-FAST pattern in LeRobot):

    image (B, 3, H, W) ─> vision tower(s) ─> patch features (B, N, C) ─> projector MLP ─> (B, N, H_lm) ─┐
    task ─> prompt template ─> LM tokenizer (preprocessor) ─> token embeddings (B, L_p, H_lm) ──────────┤
                                                                                                         v
      causal LM over [patches | prompt | action tokens] ─> logits over the allowed ids (action_vocab.py)
                                                                                                         │
      greedy, KV-cached decode ─> ids (B, 7) for VQ / SALT, (B, 56) for Bin, (B, ~L) for FAST ──────────┘
                                                                                                         │
      action_tokenizer.decode ─> normalized chunk (B, 8, 7) ─> action queue ─> postprocessor (unnormalize)

Two classes, as LeRobot's ACT: :class:`SaltMinivlaPolicy` is the LeRobot API and the one owner of the frozen
tokenizer (``action_tokenizer.*`` in the checkpoint); :class:`SaltMinivla` is the network (``model.*``: towers,
projector, LM, action vocabulary). Training is teacher-forced cross-entropy on the action tokens (over each
position's allowed ids), followed, with ``end_tokens`` (miniVLA's two), by the end tokens (over the LM's full
vocabulary): the policy encodes the preprocessor's normalized action chunk with its tokenizer
(:meth:`action_targets`); the prompt and the patches are context. At inference ``select_action`` executes
each decoded chunk open loop for ``n_action_steps`` steps (8, the paper's; 1 re-queries every step, as
miniVLA's SimplerEnv script). Checkpoints saved before the split (network keys at the top level) load unchanged.

Axis letters: B batch, N patches, L_p prompt tokens, L action-token positions, K ids per position block,
T chunk steps (8), D action dims (7), H_lm LM width.
"""

from __future__ import annotations

import logging
import os
from collections import deque
from pathlib import Path
from typing import Any, NamedTuple

import torch
import torch.nn.functional as F  # noqa: N812
from huggingface_hub import hf_hub_download
from huggingface_hub.constants import SAFETENSORS_SINGLE_FILE
from lerobot.configs import PreTrainedConfig
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import (
    ACTION,
    OBS_LANGUAGE_ATTENTION_MASK,
    OBS_LANGUAGE_TOKENS,
    OBS_STATE,
)
from lerobot.utils.device_utils import resolve_safetensors_device
from safetensors import safe_open
from safetensors.torch import load_file
from torch import Tensor, nn
from transformers import DynamicCache

from lerobot_salt.policies.salt_minivla.action_vocab import ActionVocabulary
from lerobot_salt.policies.salt_minivla.backbones import (
    Projector,
    VisionEncoder,
    build_lm,
    build_vision_tower,
    resolve_end_tokens,
    resolve_lm_backbone,
    resolve_vision_backbone,
)
from lerobot_salt.policies.salt_minivla.configuration_salt_minivla import SaltMinivlaConfig
from lerobot_salt.policies.salt_minivla.prismatic import PrismaticVLM, load_prismatic
from lerobot_salt.tokenizers.base import ActionTokenizer
from lerobot_salt.tokenizers.processor import encode_actions

logger = logging.getLogger(__name__)

# Prefix of the frozen tokenizer's entries in the policy's state dict / safetensors.
TOKENIZER_PREFIX = "action_tokenizer."
# Prefix of the network's entries (SaltMinivlaPolicy.model).
MODEL_PREFIX = "model."
# The network's entries in checkpoints saved before the policy / network split, at the top level then.
LEGACY_NETWORK_PREFIXES = ("vision.", "projector.", "state_projector.", "lm.")


def load_action_tokenizer(source: str) -> ActionTokenizer:
    """A tokenizer saved by ``lerobot-salt-train-tokenizer``, from a directory or a hub id, with a clear error."""
    path = Path(source).expanduser()
    looks_local = path.exists() or source.startswith((".", "/", "~")) or source.count("/") != 1
    if looks_local and not path.is_dir():
        raise FileNotFoundError(
            f"action tokenizer {source!r}: no such directory; pass --policy.action_tokenizer=<directory or hub id> "
            "of a tokenizer saved by `lerobot-salt-train-tokenizer`"
        )
    try:
        return ActionTokenizer.from_pretrained(str(path) if path.is_dir() else source)
    except Exception as e:
        where = "directory" if path.is_dir() else "hub repo (there is no local directory of that name)"
        raise ValueError(f"could not load the action tokenizer {source!r} as a {where}: {e}") from e


def tokenizer_from_state(config: dict[str, Any], state: dict[str, Tensor]) -> ActionTokenizer:
    """Rebuild a tokenizer from its config JSON and state dict (``ActionTokenizer.from_config``)."""
    return ActionTokenizer.from_config(config, state, where="action_tokenizer_config")


def check_tokenizer_fits(tokenizer: ActionTokenizer, config: SaltMinivlaConfig) -> None:
    """Raise when the tokenizer's chunk length or action dimension does not match the policy / dataset."""
    t, d = tokenizer.config.chunk_size, tokenizer.config.action_dim
    if t != config.chunk_size:
        raise ValueError(
            f"the action tokenizer encodes chunks of {t} steps but the policy predicts chunk_size="
            f"{config.chunk_size}: set --policy.chunk_size={t} or use a tokenizer trained with chunk_size="
            f"{config.chunk_size}"
        )
    if config.output_features and ACTION in config.output_features and d != config.action_dim:
        raise ValueError(
            f"the action tokenizer encodes {d}-D actions but the dataset's {ACTION!r} feature is "
            f"{config.action_dim}-D: train a tokenizer on this dataset (lerobot-salt-train-tokenizer)"
        )


class TeacherForced(NamedTuple):
    """:meth:`SaltMinivla.teacher_forced`'s outputs."""

    logits: Tensor  # (B, L, K) action logits over each position's allowed ids
    end_logits: Tensor | None  # (B, E, V) with end_tokens, else None
    aux_input: (
        Tensor  # the auxiliary head's input: the LM's state after the prompt (B, H_lm) [+ skip: (B, 3 H_lm)]
    )


class SaltMinivla(nn.Module):
    """The network: vision tower(s) -> projector -> causal LM over [patches | prompt | action tokens].

    It knows the tokenizer only through its :class:`ActionVocabulary` (ids <-> LM rows, the stop rule); the
    policy that holds it owns the tokenizer. Submodules: ``vision``, ``projector``, ``state_projector``
    (``use_state`` only), ``lm`` and the ``action_vocab`` buffers.

    Args:
        config: the policy config (resolved backbones filled).
        tokenizer: the frozen action tokenizer (read for its vocabulary, not kept).
        load_weights: load the pretrained backbone weights (a first build); False builds them to be filled
            from a checkpoint.
        vlm: a first build's Prismatic VLM (``pretrained_vlm``): its towers (when it has them), projector and LM
            replace the separately pretrained backbones and the random projector.
    """

    def __init__(
        self,
        config: SaltMinivlaConfig,
        tokenizer: ActionTokenizer,
        load_weights: bool,
        vlm: PrismaticVLM | None = None,
    ):
        super().__init__()
        self.config = config
        towers_from_hub = load_weights and not (vlm is not None and vlm.has_vision)
        towers = [
            build_vision_tower(name, record, config.vision_feature_layer, load_weights=towers_from_hub)
            for name, record in zip(config.vision_backbones, config.vision_backbone_configs, strict=True)
        ]
        self.vision = VisionEncoder(towers, config.vision_backbone_configs, keypoints=config.vision_keypoints)
        self.lm = build_lm(
            config.lm_backbone, config.lm_backbone_config, load_weights=load_weights and vlm is None
        )
        if vlm is not None:  # before the action rows are appended, so that they are drawn from its embeddings
            vlm.load_towers(towers)
            vlm.load_lm(self.lm)
        self.action_vocab = ActionVocabulary(
            tokenizer, self.lm.get_input_embeddings().num_embeddings, share_group_ids=config.share_group_ids
        )
        end_ids = list(config.end_token_ids or [])
        bad = [i for i in end_ids if not 0 <= i < self.action_vocab.start]
        if bad:
            raise ValueError(
                f"end_token_ids {bad} are not ids of the LM's {self.action_vocab.start}-row vocabulary "
                f"(end_tokens={config.end_tokens})"
            )
        # (E,) LM ids trained after the action tokens; not saved (the config records them).
        self.register_buffer("end_ids", torch.tensor(end_ids, dtype=torch.long), persistent=False)
        # Append the action rows (first build: drawn from the mean and covariance of the existing embeddings).
        self.lm.resize_token_embeddings(self.action_vocab.end, mean_resizing=load_weights)
        self._check_context(config)
        lm_dim = int(self.lm.get_input_embeddings().embedding_dim)
        self.projector = Projector(self.vision.feature_dim, lm_dim, fused=len(towers) > 1)
        if vlm is not None:
            vlm.load_projector(self.projector)
        # use_state: the normalized state -> one LM-width token (the projector's gelu-mlp shape).
        self.state_projector = Projector(config.state_dim, lm_dim, fused=False) if config.use_state else None
        # action_head_skip: [state token, mean vision token] -> added to every action position's LM state
        # (zero-initialised: training starts from the plain policy).
        self.action_skip = nn.Linear(2 * lm_dim, lm_dim) if config.action_head_skip else None
        if self.action_skip is not None:
            nn.init.zeros_(self.action_skip.weight)
            nn.init.zeros_(self.action_skip.bias)
        # aux_action_weight > 0: the LM's last prompt state [+ the skip features] -> the normalized chunk (T * D).
        aux_in = (3 if config.action_head_skip else 1) * lm_dim
        self.aux_action_head = (
            Projector(aux_in, config.chunk_size * config.action_dim, fused=False)
            if config.aux_action_weight > 0
            else None
        )
        if config.freeze_vision_backbone:
            self.vision.requires_grad_(False)
        if config.gradient_checkpointing:
            for model in [self.lm, *towers]:
                if model.supports_gradient_checkpointing:
                    model.gradient_checkpointing_enable(
                        gradient_checkpointing_kwargs={"use_reentrant": False}
                    )

    def _check_context(self, config: SaltMinivlaConfig) -> None:
        """The longest sequence (patches + prompt + action tokens) must fit the LM's context window."""
        context = getattr(self.lm.config, "max_position_embeddings", None)
        patches = len(config.camera_keys) * self.vision.num_patches
        tokens = self.action_vocab.max_tokens + self.end_ids.numel()
        longest = patches + int(config.use_state) + config.max_prompt_tokens + tokens
        if context is not None and longest > context:
            raise ValueError(
                f"the LM's context is {context} positions but a sample needs up to {longest}: {patches} image "
                f"patches + max_prompt_tokens={config.max_prompt_tokens} + {tokens} action and end "
                "tokens; lower --policy.max_prompt_tokens or use fewer --policy.image_keys"
            )

    def autocast(self):
        """bfloat16 autocast on a CUDA device when ``config.dtype`` asks for it; a no-op otherwise."""
        device = next(self.lm.parameters()).device
        enabled = self.config.dtype == "bfloat16" and device.type == "cuda"
        return torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=enabled)

    def batch_size(self, batch: dict[str, Tensor]) -> int:
        """Samples in a batch, read from its first camera (the policy's one required input)."""
        key = self.config.camera_keys[0]
        if key not in batch:
            raise KeyError(
                f"batch has no image {key!r}; it has {sorted(k for k in batch if k.startswith('observation'))}"
            )
        return int(batch[key].shape[0])

    def _images(self, batch: dict[str, Tensor]) -> list[Tensor]:
        """The configured cameras as float (B, 3, H, W) in [0, 1]; uint8 images are scaled, others rejected.

        A non-finite value (NaN / inf) is an error naming the camera: it would otherwise flow through the towers
        into NaN logits, whose argmax is id 0 at every position, a "valid" chunk the robot would execute.
        """
        out = []
        for key in self.config.camera_keys:
            if key not in batch:
                raise KeyError(
                    f"batch has no image {key!r}; it has {sorted(k for k in batch if k.startswith('observation'))}"
                )
            x = batch[key]
            if x.ndim != 4 or x.shape[1] != 3:
                raise ValueError(
                    f"image {key!r} must be channel-first (B, 3, H, W); got shape {tuple(x.shape)}"
                )
            if x.dtype == torch.uint8:
                x = x.float() / 255.0
            elif not bool(torch.isfinite(x).all()):
                bad = (~torch.isfinite(x)).flatten(1).any(dim=1).nonzero().flatten().tolist()
                raise ValueError(
                    f"image {key!r} has non-finite values (NaN / inf) in sample(s) {bad} of the batch; "
                    "check the camera / dataset frames feeding it"
                )
            elif float(x.min()) < -1e-3 or float(x.max()) > 1.0 + 1e-3:
                raise ValueError(
                    f"image {key!r} has values in [{float(x.min()):.3g}, {float(x.max()):.3g}]; expected floats in "
                    "[0, 1] (LeRobot's image convention) or uint8"
                )
            out.append(x.float())
        return out

    def _state(self, batch: dict[str, Tensor]) -> Tensor:
        """The normalized ``observation.state`` (B, D_s) of a ``use_state`` policy, finite and of the right size."""
        if OBS_STATE not in batch:
            raise KeyError(
                f"this policy reads {OBS_STATE!r} (use_state=true) but the batch has only "
                f"{sorted(k for k in batch if k.startswith('observation'))}"
            )
        state = batch[OBS_STATE].float()
        if state.ndim != 2 or state.shape[1] != self.config.state_dim:
            raise ValueError(
                f"{OBS_STATE!r} must be (B, {self.config.state_dim}); got shape {tuple(state.shape)}"
            )
        if not bool(torch.isfinite(state).all()):
            bad = (~torch.isfinite(state)).any(dim=1).nonzero().flatten().tolist()
            raise ValueError(f"{OBS_STATE!r} has non-finite values in sample(s) {bad} of the batch")
        return state

    def check_inputs(self, batch: dict[str, Tensor]) -> tuple[list[Tensor], Tensor, Tensor | None]:
        """The checked cameras (float (B, 3, H, W) each), prompt ids (B, L_p) and state; errors name the samples.

        The state is the normalized ``observation.state`` (B, D_s) of a ``use_state`` policy, else None.
        """
        if OBS_LANGUAGE_TOKENS not in batch:
            raise KeyError(
                f"batch has no {OBS_LANGUAGE_TOKENS!r}: the preprocessor lacks its salt_minivla_prompt step "
                "(build it with make_salt_minivla_pre_post_processors)"
            )
        images = self._images(batch)
        text_ids = batch[OBS_LANGUAGE_TOKENS].long()  # (B, L_p)
        sizes = {key: int(img.shape[0]) for key, img in zip(self.config.camera_keys, images, strict=True)}
        if len({*sizes.values(), int(text_ids.shape[0])}) != 1:
            named = ", ".join(f"{key}: {n}" for key, n in sizes.items())
            raise ValueError(
                f"batch sizes differ: {named} image(s) but {text_ids.shape[0]} prompt(s) (task); give one "
                "instruction per sample (observation['task'] = a list of B strings) and one image per sample"
            )
        state = self._state(batch) if self.state_projector is not None else None
        return images, text_ids, state

    def embed_prefix(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """[State token,] patches of every camera, then the prompt: embeddings (B, S, H_lm) and mask (B, S)."""
        images, text_ids, state = self.check_inputs(batch)
        patches = [self.projector(self.vision(img)) for img in images]  # each (B, N, H_lm)
        if state is not None:
            patches.insert(0, self.state_projector(state)[:, None])  # (B, 1, H_lm)
        vis = torch.cat(patches, dim=1)  # (B, [1 +] cams * N, H_lm)
        text_mask = batch[OBS_LANGUAGE_ATTENTION_MASK].bool()  # (B, L_p), left-padded
        text = self.lm.get_input_embeddings()(text_ids).to(vis.dtype)  # (B, L_p, H_lm)
        vis_mask = torch.ones(vis.shape[:2], dtype=torch.bool, device=vis.device)
        return torch.cat([vis, text], dim=1), torch.cat([vis_mask, text_mask], dim=1)

    def skip_features(self, prefix: Tensor) -> Tensor:
        """(B, 2 H_lm): the state token (zeros without ``use_state``) and the mean of the image tokens."""
        start = int(self.config.use_state)
        n_vis = len(self.config.camera_keys) * self.vision.num_patches
        state = prefix[:, 0] if self.config.use_state else torch.zeros_like(prefix[:, 0])
        return torch.cat([state, prefix[:, start : start + n_vis].mean(dim=1)], dim=-1)

    def _skip(self, prefix: Tensor) -> Tensor | None:
        """``action_head_skip``'s features (B, 2 H_lm), computed once per prefix; None when disabled."""
        return None if self.action_skip is None else self.skip_features(prefix)

    def _action_states(self, hidden: Tensor, skip: Tensor | None) -> Tensor:
        """LM states at action positions (B, L', H_lm), plus the projected skip features when enabled."""
        return hidden if skip is None else hidden + self.action_skip(skip)[:, None]

    @staticmethod
    def _aux_input(prompt_state: Tensor, skip: Tensor | None) -> Tensor:
        """The auxiliary head's input: the LM's state after the prompt [, the skip features]."""
        return prompt_state if skip is None else torch.cat([prompt_state, skip], dim=-1)

    def target_sequence(self, targets: Tensor, mask: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """The LM ids trained after the prompt: each sample's action tokens, then the ``end_tokens``.

        Args:
            targets: tokenizer ids (B, L), padding (id 0) after each sample's real tokens.
            mask: (B, L) which ids are real (a prefix of every row, as the tokenizers encode).

        Returns:
            ``(ids, real, is_end)``, each (B, L + E): LM ids, which positions are real tokens, which are the
            end tokens. The end tokens follow each sample's last real action token (earlier in a FAST row
            shorter than L); without end tokens (E = 0) this is ``to_lm(targets)`` and ``mask``.
        """
        lm_ids = self.action_vocab.to_lm(targets)  # (B, L)
        e = self.end_ids.numel()
        if e == 0:
            return lm_ids, mask, torch.zeros_like(mask)
        b, length = targets.shape
        n = mask.sum(dim=1)  # (B,) real action tokens per sample
        cols = torch.arange(length + e, device=targets.device)
        if not torch.equal(mask, cols[None, :length] < n[:, None]):
            raise ValueError("action-token masks must be real tokens first, then padding, in every row")
        ids = F.pad(lm_ids, (0, e), value=0)  # (B, L + E)
        is_end = (cols[None] >= n[:, None]) & (cols[None] < n[:, None] + e)  # (B, L + E)
        ids[is_end] = self.end_ids.repeat(b)  # row-major: each row's E end positions in order
        return ids, cols[None] < (n + e)[:, None], is_end

    def teacher_forced(self, batch: dict[str, Tensor], targets: Tensor, mask: Tensor) -> TeacherForced:
        """Teacher-forced logits, given the true previous tokens.

        Returns:
            :class:`TeacherForced`: action logits (B, L, K) over each position's allowed ids; with
            ``end_tokens`` the end tokens' logits (B, E, V) over the LM's full vocabulary (None without); the
            auxiliary head's input: the LM's state after the prompt (B, H_lm), from which the first action
            token is predicted, with ``action_head_skip`` followed by the skip features (B, 3 H_lm).
        """
        prefix, prefix_mask = self.embed_prefix(batch)  # (B, S, H_lm), (B, S)
        seq, real, is_end = self.target_sequence(targets, mask)  # (B, L + E) each
        inputs = self.lm.get_input_embeddings()(seq[:, :-1]).to(prefix.dtype)
        embeds = torch.cat([prefix, inputs], dim=1)  # (B, S + L + E - 1, H_lm)
        attn = torch.cat([prefix_mask, real[:, :-1]], dim=1)
        hidden = self.lm.get_decoder()(
            inputs_embeds=embeds, attention_mask=attn.long(), position_ids=_positions(attn), use_cache=False
        ).last_hidden_state
        hidden = hidden[:, prefix.shape[1] - 1 :]  # (B, L + E, H_lm): the state before each target token
        head = self.lm.get_output_embeddings()
        skip = self._skip(prefix)
        logits = self.action_vocab.logits(self._action_states(hidden[:, : targets.shape[1]], skip), head)
        remaining = self.action_vocab.teacher_forced_remaining(targets, mask)  # (B, L)
        logits = self.action_vocab.constrain(logits, remaining)  # the stop rule's allowed ids only
        aux_input = self._aux_input(hidden[:, 0], skip)
        if self.end_ids.numel() == 0:
            return TeacherForced(logits, None, aux_input)
        end_logits = head(hidden[is_end]).view(targets.shape[0], self.end_ids.numel(), -1)  # (B, E, V)
        return TeacherForced(logits, end_logits, aux_input)

    def aux_action_chunk(self, batch: dict[str, Tensor]) -> Tensor:
        """The auxiliary head's normalized chunk (B, T, D) from the LM's state after the prompt (no tokens)."""
        if self.aux_action_head is None:
            raise ValueError(
                "aux_decode needs the auxiliary head: this policy was trained with aux_action_weight=0"
            )
        prefix, prefix_mask = self.embed_prefix(batch)  # (B, S, H_lm), (B, S); the prompt is left-padded
        hidden = self.lm.get_decoder()(
            inputs_embeds=prefix,
            attention_mask=prefix_mask.long(),
            position_ids=_positions(prefix_mask),
            use_cache=False,
        ).last_hidden_state[:, -1]  # (B, H_lm): the state the first action token is predicted from
        chunk = self.aux_action_head(self._aux_input(hidden, self._skip(prefix)).float())
        return chunk.view(prefix.shape[0], self.config.chunk_size, self.config.action_dim)

    def teacher_forced_logits(self, batch: dict[str, Tensor], targets: Tensor, mask: Tensor) -> Tensor:
        """Logits (B, L, K) over each position's allowed ids, given the true previous tokens."""
        return self.teacher_forced(batch, targets, mask).logits

    @torch.no_grad()
    def generate(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """Greedy, KV-cached, constrained decoding of one chunk per sample -> tokenizer ids (B, L), mask (B, L).

        :meth:`greedy`, and an error naming the samples whose logits were NaN.
        """
        ids, mask, nan = self.greedy(batch)
        raise_on_nan_logits(nan)
        return ids, mask

    @torch.no_grad()
    def greedy(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
        """Greedy, KV-cached, constrained decoding: ids (B, L), mask (B, L), and NaN logits seen (B,) bool.

        Without a stop rule (Bin, VQ) every sample gets ``tokens_per_chunk`` ids; with one (FAST) a sample stops
        when its ids complete a chunk (``action_vocab.greedy_step``) and pads with id 0 until all have. The
        ``end_tokens`` are never decoded: the chunk is complete without them (miniVLA's unconstrained
        ``generate`` instead runs until the LM emits its end token and prunes it).
        """
        vocab, embed, head = (
            self.action_vocab,
            self.lm.get_input_embeddings(),
            self.lm.get_output_embeddings(),
        )
        decoder = self.lm.get_decoder()
        prefix, attn = self.embed_prefix(batch)  # (B, S, H_lm), (B, S)
        skip = self._skip(prefix)  # (B, 2 H_lm) | None: the same for every decode step
        b, device = prefix.shape[0], prefix.device
        positions = _positions(attn)
        out = decoder(
            inputs_embeds=prefix,
            attention_mask=attn.long(),
            position_ids=positions,
            past_key_values=DynamicCache(),
            use_cache=True,
        )
        next_pos = positions[:, -1:] + 1  # (B, 1)
        ids = torch.zeros(b, vocab.max_tokens, dtype=torch.long, device=device)
        mask = torch.zeros(b, vocab.max_tokens, dtype=torch.bool, device=device)
        remaining = vocab.start_budget(b, device)  # (B,) what the stop rule still allows
        done = torch.zeros(b, dtype=torch.bool, device=device)
        nan = torch.zeros(b, dtype=torch.bool, device=device)
        for j in range(vocab.max_tokens):
            # 1. logits over position j's allowed ids, from the last hidden state
            last = self._action_states(out.last_hidden_state[:, -1:], skip)  # (B, 1, H_lm)
            logits = vocab.logits(last, head, first_position=j)[:, 0]  # (B, K)
            nan |= torch.isnan(logits).any(dim=-1)  # a NaN logit's argmax would be a silent id 0
            # 2. greedy id under the stop rule; samples done earlier record padding
            token, remaining, now_done = vocab.greedy_step(logits, remaining, done)
            ids[:, j], mask[:, j] = torch.where(done, 0, token), ~done
            done = now_done
            # 3. stop at the longest chunk, or once every sample's chunk is complete
            if j == vocab.max_tokens - 1 or bool(done.all()):
                break
            # 4. feed the id back in, one position on, through the KV cache
            attn = torch.cat([attn, torch.ones(b, 1, dtype=torch.bool, device=device)], dim=1)
            out = decoder(
                inputs_embeds=embed(vocab.to_lm(token[:, None], first_position=j)).to(prefix.dtype),
                attention_mask=attn.long(),
                position_ids=next_pos,
                past_key_values=out.past_key_values,
                use_cache=True,
            )
            next_pos = next_pos + 1
        return ids[:, : j + 1], mask[:, : j + 1], nan

    def action_token_input_embeddings(self) -> Tensor:
        """The LM input embeddings of the action tokens, (num_blocks, K, H_lm) float32 on CPU (the ``E_in`` probe).

        Row ``[g, k]`` embeds tokenizer id ``k`` of block ``g`` (residual group ``g`` for VQ / SALT with
        per-group ids; a single block otherwise).
        """
        vocab = self.action_vocab
        weight = self.lm.get_input_embeddings().weight[vocab.start : vocab.end]
        return weight.detach().float().cpu().view(vocab.num_blocks, vocab.k, -1).clone()


def raise_on_nan_logits(nan: Tensor) -> None:
    """The error for NaN action logits (B,) bool: a NaN logit's argmax would be a silent id 0."""
    if bool(nan.any()):
        raise ValueError(
            f"the LM gave NaN action logits for sample(s) {nan.nonzero().flatten().tolist()} of the batch "
            "(non-finite weights or inputs); no action is returned"
        )


def sample_of_batch(batch: dict[str, Any], i: int, size: int) -> dict[str, Any]:
    """Sample ``i`` of a preprocessed batch of ``size`` as the batch of one the preprocessor would have made.

    Per-sample tensors and lists are sliced to ``[i : i + 1]``; the prompt loses the left padding that only
    the batch's longer prompts needed (a batch of one is padded to its own length, i.e. not at all).
    """
    out: dict[str, Any] = {}
    for key, value in batch.items():
        per_sample = (isinstance(value, Tensor) and value.ndim > 0 and value.shape[0] == size) or (
            isinstance(value, list | tuple) and len(value) == size
        )
        out[key] = value[i : i + 1] if per_sample else value
    mask = out.get(OBS_LANGUAGE_ATTENTION_MASK)
    if mask is not None and OBS_LANGUAGE_TOKENS in out and bool(mask.bool().any()):
        start = int(mask[0].bool().int().argmax())  # the first real token; padding is on the left
        out[OBS_LANGUAGE_TOKENS] = out[OBS_LANGUAGE_TOKENS][:, start:]
        out[OBS_LANGUAGE_ATTENTION_MASK] = mask[:, start:]
    return out


class SaltMinivlaPolicy(PreTrainedPolicy):
    """The LeRobot policy: owns the frozen action tokenizer and the :class:`SaltMinivla` network (``model``).

    Training encodes the normalized action chunk with the tokenizer (the targets) and scores the network's
    teacher-forced logits; inference decodes the network's ids with the tokenizer into an action chunk that
    ``select_action`` serves step by step. The tokenizer is loaded once, here (from ``config.action_tokenizer``
    on a first build, from the checkpoint's ``action_tokenizer.*`` tensors otherwise); the pipelines only carry
    its statistics.
    """

    config_class = SaltMinivlaConfig
    name = "salt_minivla"

    def __init__(
        self,
        config: SaltMinivlaConfig,
        action_tokenizer: ActionTokenizer | None = None,
        dataset_stats: dict | None = None,
        dataset_meta: Any | None = None,
        from_checkpoint: bool = False,
        **kwargs: Any,
    ):
        """Build the policy.

        Args:
            config: the policy config; its *resolved* fields are filled on the first build.
            action_tokenizer: the tokenizer (``from_pretrained`` passes the one stored in the checkpoint);
                None loads ``config.action_tokenizer``.
            dataset_stats: unused (the action statistics are the tokenizer's); accepted from ``make_policy``.
            dataset_meta: unused; accepted from ``make_policy``.
            from_checkpoint: set by :meth:`from_pretrained`, which loads every weight after construction; a
                config whose backbones are already resolved (it comes from a saved policy) is refused
                otherwise, since its towers would be left uninitialized.
            **kwargs: ignored keyword arguments from LeRobot's factories.
        """
        super().__init__(config)
        config.validate_features()
        self.config: SaltMinivlaConfig = config
        tok = action_tokenizer if action_tokenizer is not None else self._load_configured_tokenizer(config)
        if config.action_tokenizer_config is not None and tok.config_dict() != config.action_tokenizer_config:
            raise ValueError(
                f"the action tokenizer ({tok.config_dict()}) differs from the one this policy was built with "
                f"({config.action_tokenizer_config}); a trained policy keeps its tokenizer: train anew to swap it"
            )
        config.action_tokenizer_config = tok.config_dict()
        check_tokenizer_fits(tok, config)
        self.action_tokenizer = tok.eval().requires_grad_(False)

        first_build = config.vision_backbone_configs is None or config.lm_backbone_config is None
        if not first_build and not from_checkpoint:
            raise ValueError(
                "this config records resolved backbones (vision_backbone_configs, lm_backbone_config): it comes "
                "from a saved policy, whose weights only SaltMinivlaPolicy.from_pretrained(<checkpoint>) loads; "
                "clear both fields to build a new policy from the pretrained backbones"
            )
        vlm = None
        if first_build:
            vlm = load_prismatic(config.pretrained_vlm, config.lm_backbone) if config.pretrained_vlm else None
            vision_records = [resolve_vision_backbone(n) for n in config.vision_backbones]
            lm_record = resolve_lm_backbone(config.lm_backbone)
            if vlm is not None:  # the records of the modules its weights fit (sizes, activation, vocabulary)
                vlm.fit_records(config.vision_backbones, vision_records, lm_record)
            config.vision_backbone_configs, config.lm_backbone_config = vision_records, lm_record
        if config.end_tokens and config.end_token_ids is None:
            config.end_token_ids = resolve_end_tokens(config.lm_backbone, config.end_tokens)
        self.model = SaltMinivla(config, tok, load_weights=first_build, vlm=vlm)
        self.invalid_chunks = 0  # chunks the tokenizer flagged as malformed since construction
        self.last_decode_steps = 0  # LM decode steps of the last predict_action_chunk call
        self.reset()

    @staticmethod
    def _load_configured_tokenizer(config: SaltMinivlaConfig) -> ActionTokenizer:
        if config.action_tokenizer is None:
            raise ValueError(
                "this policy config records a tokenizer but no weights were given: load a saved policy with "
                "SaltMinivlaPolicy.from_pretrained(<checkpoint>), or pass --policy.action_tokenizer=<directory>"
            )
        return load_action_tokenizer(config.action_tokenizer)

    # ------------------------------------------------------------------------------------ LeRobot API
    def generate_model_card(self, *args: Any, **kwargs: Any):
        """LeRobot's card, plus the plugin's install section and tags (lerobot_salt.tokenizers.card)."""
        from lerobot_salt.tokenizers.card import add_plugin_info

        return add_plugin_info(super().generate_model_card(*args, **kwargs), self.config)

    def get_optim_params(self) -> list[nn.Parameter]:
        """Trainable parameters: everything but the frozen tokenizer (and a frozen vision tower)."""
        return [p for p in self.parameters() if p.requires_grad]

    def reset(self) -> None:
        """Clear the action queue (called by LeRobot at every environment reset)."""
        self._action_queue: deque[Tensor] = deque(maxlen=self.config.n_action_steps)
        self._last_action: Tensor | None = None

    def train(self, mode: bool = True) -> SaltMinivlaPolicy:
        """Set train / eval mode; the tokenizer always stays in eval mode (it is frozen)."""
        super().train(mode)
        self.action_tokenizer.eval()
        return self

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        """Teacher-forced cross-entropy on the action tokens (and the ``end_tokens``) of a preprocessed batch.

        Returns:
            The mean loss over the batch's real action tokens, or with ``end_tokens`` over its action and end
            tokens together (miniVLA's mean over every labelled token), plus ``aux_action_weight`` times the
            auxiliary chunk regression's L1 when enabled; and ``{"loss", "token_accuracy"}`` (action tokens)
            as floats, plus ``end_token_accuracy`` with end tokens and ``aux_action_l1`` with the auxiliary head.
        """
        targets, mask = self.action_targets(batch)  # (B, L)
        out = self.model.teacher_forced(batch, targets, mask)  # (B, L, K), (B, E, V) | None, (B, H_lm)
        logits, end_logits = out.logits, out.end_logits
        with torch.no_grad():
            accuracy = (logits.argmax(-1) == targets)[mask].float().mean()
        metrics = {"token_accuracy": float(accuracy)}
        if end_logits is None:
            loss = F.cross_entropy(logits[mask].float(), targets[mask])
        else:
            end_targets = self.model.end_ids.expand(end_logits.shape[:2])  # (B, E)
            total = F.cross_entropy(logits[mask].float(), targets[mask], reduction="sum") + F.cross_entropy(
                end_logits.flatten(0, 1).float(), end_targets.flatten(), reduction="sum"
            )
            loss = total / (mask.sum() + end_targets.numel())
            with torch.no_grad():
                metrics["end_token_accuracy"] = float((end_logits.argmax(-1) == end_targets).float().mean())
        if self.model.aux_action_head is not None:
            aux = self.aux_action_l1(batch, out.aux_input)
            metrics["aux_action_l1"] = float(aux.detach())
            loss = loss + self.config.aux_action_weight * aux
        return loss, {"loss": float(loss.detach()), **metrics}

    def aux_action_l1(self, batch: dict[str, Tensor], aux_input: Tensor) -> Tensor:
        """The auxiliary head's mean L1 to the normalized chunk over its real (not padded) steps."""
        pred = self.model.aux_action_head(aux_input.float()).view(batch[ACTION].shape)  # (B, T, D)
        err = (pred - batch[ACTION].float()).abs()
        pad = batch.get(f"{ACTION}_is_pad")
        if pad is None:
            return err.mean()
        real = (~pad.bool()).unsqueeze(-1).to(err.dtype)  # (B, T, 1)
        return (err * real).sum() / (real.sum() * err.shape[-1]).clamp_min(1.0)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """Greedy constrained decoding of one chunk per sample -> normalized actions (B, T, D).

        With ``aux_decode`` (a diagnostic) the auxiliary head's regressed chunk instead: what the LM's state
        after the prompt knows, without its token head. One batched computation: a sample's chunk may differ
        in the last bits from the one it gets alone (:meth:`predict_action_chunk_per_sample` does not).
        """
        if self.config.aux_decode:
            return self.model.aux_action_chunk(batch)
        ids, mask = self.generate_action_ids(batch)
        actions, valid = self._decode(ids, mask, self._last_action)
        self._handle_invalid(valid)
        return actions

    @torch.no_grad()
    def predict_action_chunk_per_sample(self, batch: dict[str, Tensor]) -> Tensor:
        """``predict_action_chunk`` of every sample alone (:func:`sample_of_batch`), stacked -> (B, T, D).

        Each sample's chunk is bit for bit the one it gets in a batch of one (a batched matmul rounds
        differently from a single row). The whole batch is checked first and the NaN / malformed-chunk rules
        see the whole batch, so every error names the batch's samples as the batched computation would.
        """
        self.eval()
        size = self.model.batch_size(batch)
        self.model.check_inputs(batch)
        samples = [sample_of_batch(batch, i, size) for i in range(size)]
        if self.config.aux_decode:
            return torch.cat([self.model.aux_action_chunk(sample) for sample in samples])
        with self.model.autocast():
            greedy = [self.model.greedy(sample) for sample in samples]
        raise_on_nan_logits(torch.cat([nan for _, _, nan in greedy]))
        self.last_decode_steps = max(ids.shape[1] for ids, _, _ in greedy)
        prev = self._last_action
        decoded = [
            self._decode(ids, mask, None if prev is None else prev[i : i + 1])
            for i, (ids, mask, _) in enumerate(greedy)
        ]
        self._handle_invalid(torch.cat([valid for _, valid in decoded]))
        return torch.cat([actions for actions, _ in decoded])

    def _decode(self, ids: Tensor, mask: Tensor, prev: Tensor | None) -> tuple[Tensor, Tensor]:
        """The tokenizer's normalized chunks (B, T, D) and validity (B,) of ids / mask (B, L)."""
        if prev is None:  # episode start: the previous action is "gripper open, no motion"
            prev = torch.ones(ids.shape[0], self.config.action_dim)
        decoded = self.action_tokenizer.decode(ids, mask, prev_action=prev)  # invalid rows: its fallback
        return decoded.actions.to(ids.device), decoded.valid

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """One normalized action (B, D) per call, from the queue of the last decoded chunk.

        With ``batch_invariant`` (the default) the chunk of a batch is computed one sample at a time
        (:meth:`predict_action_chunk_per_sample`), so a sample's actions do not depend on the batch it is in
        and ``lerobot-eval --eval.batch_size=N`` plays the sequential run's episodes (docs/simpler.md).
        """
        self.eval()
        if len(self._action_queue) > 0:
            queued, now = self._action_queue[0].shape[0], self.model.batch_size(batch)
            if now != queued:
                raise ValueError(
                    f"select_action got a batch of {now} samples but its queued chunk was predicted for {queued}: "
                    "call policy.reset() whenever the environments change (lerobot-eval does at every rollout)"
                )
        if len(self._action_queue) == 0:
            per_sample = self.config.batch_invariant and self.model.batch_size(batch) > 1
            predict = self.predict_action_chunk_per_sample if per_sample else self.predict_action_chunk
            chunk = predict(batch)[:, : self.config.n_action_steps]  # (B, n, D)
            self._action_queue.extend(chunk.transpose(0, 1))
        action = self._action_queue.popleft()
        self._last_action = action.detach().cpu()  # what a tokenizer's fallback chunk may hold
        return action

    # ------------------------------------------------------------------------------------ tokens
    def action_targets(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """The training targets: the tokenizer's ids (B, L) and mask (B, L) of the batch's normalized action.

        ``L`` is the tokenizer's ``max_tokens_per_chunk`` (wider, with a warning, for a batch that needs it).
        Encoded in float32, outside autocast and with TF32 matmuls off (``lerobot-train`` turns them on), so
        the ids are the tokenizer's own encoding whatever the training precision.
        """
        if ACTION not in batch:
            raise KeyError(
                f"batch has no {ACTION!r}: training needs the normalized action chunk (B, {self.config.chunk_size}, "
                f"D) of the preprocessor's normalizer_processor (build it with make_salt_minivla_pre_post_processors)"
            )
        action = batch[ACTION]
        tf32 = torch.backends.cuda.matmul.allow_tf32
        try:
            torch.backends.cuda.matmul.allow_tf32 = False
            with torch.autocast(device_type=action.device.type, enabled=False):
                return encode_actions(
                    self.action_tokenizer, action, self.action_tokenizer.max_tokens_per_chunk, batch
                )
        finally:
            torch.backends.cuda.matmul.allow_tf32 = tf32

    @torch.no_grad()
    def teacher_forced_ids(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
        """``(predicted, targets, mask)``, each (B, L): the argmax of every teacher-forced position (evaluation)."""
        self.eval()
        targets, mask = self.action_targets(batch)
        with self.model.autocast():
            logits = self.model.teacher_forced_logits(batch, targets, mask)  # (B, L, K)
        return logits.argmax(-1), targets, mask

    @torch.no_grad()
    def generate_action_ids(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """The network's greedy, constrained ids (B, L) and mask (B, L); records ``last_decode_steps``."""
        self.eval()
        with self.model.autocast():
            ids, mask = self.model.generate(batch)
        self.last_decode_steps = ids.shape[1]
        return ids, mask

    def _handle_invalid(self, valid: Tensor) -> None:
        bad = int((~valid).sum())
        if not bad:
            return
        self.invalid_chunks += bad
        msg = (
            f"{bad} of {valid.numel()} decoded action chunks are malformed for the {self.action_tokenizer.config.type} "
            f"tokenizer ({self.invalid_chunks} so far)"
        )
        if self.config.on_invalid_chunk == "raise":
            raise ValueError(msg)
        logger.warning("%s; executing the tokenizer's fallback chunk (its on_invalid rule)", msg)

    # ------------------------------------------------------------------------------------ analysis
    def action_token_input_embeddings(self) -> Tensor:
        """The network's action-token input embeddings (:meth:`SaltMinivla.action_token_input_embeddings`)."""
        return self.model.action_token_input_embeddings()

    # ------------------------------------------------------------------------------------ loading
    @classmethod
    def from_pretrained(
        cls,
        pretrained_name_or_path: str | Path,
        *,
        config: PreTrainedConfig | None = None,
        revision: str | None = None,
        **kwargs: Any,
    ) -> SaltMinivlaPolicy:
        """Load a saved policy (directory or hub id); its tokenizer comes from the checkpoint itself."""
        hub_kwargs = {
            k: kwargs[k] for k in ("force_download", "token", "cache_dir", "local_files_only") if k in kwargs
        }
        if config is None:
            config = PreTrainedConfig.from_pretrained(
                pretrained_name_or_path, revision=revision, **hub_kwargs
            )
        if not isinstance(config, SaltMinivlaConfig):
            raise TypeError(
                f"{pretrained_name_or_path} holds a {type(config).__name__}, not a SaltMinivlaConfig"
            )
        if config.action_tokenizer_config is None:
            raise ValueError(f"{pretrained_name_or_path}: config.json records no action_tokenizer_config")
        model_file = _model_file(str(pretrained_name_or_path), revision, hub_kwargs)
        with safe_open(model_file, framework="pt", device="cpu") as f:
            state = {
                k[len(TOKENIZER_PREFIX) :]: f.get_tensor(k)
                for k in f.keys()  # noqa: SIM118  (safe_open is not a dict)
                if k.startswith(TOKENIZER_PREFIX)
            }
        if not state:
            raise ValueError(f"{model_file}: no {TOKENIZER_PREFIX}* weights; not a salt_minivla checkpoint")
        tokenizer = tokenizer_from_state(config.action_tokenizer_config, state)
        return super().from_pretrained(
            pretrained_name_or_path,
            config=config,
            revision=revision,
            action_tokenizer=tokenizer,
            from_checkpoint=True,
            **kwargs,
        )

    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        """Load every weight strictly: a missing or unexpected key is an error, not a log line.

        A checkpoint saved before the policy / network split (its network weights at the top level:
        ``lm.*``, ``vision.*``, ...) is read with those keys moved under ``model.``.
        """
        device = resolve_safetensors_device(map_location)
        state = load_file(model_file, device=device)
        state = {_current_key(k): v for k, v in state.items()}
        missing, unexpected = model.load_state_dict(state, strict=False)
        # Tied weights (the LM head sharing the input embedding) are saved once, as safetensors' save_model does.
        params = model.state_dict()
        saved = {params[k].data_ptr() for k in state if k in params}
        missing = [k for k in missing if params[k].data_ptr() not in saved]
        if missing or unexpected:
            raise RuntimeError(
                f"Error(s) in loading state_dict for {cls.__name__} from {model_file}: missing keys {missing}, "
                f"unexpected keys {unexpected}"
            )
        return model


def _current_key(key: str) -> str:
    """A state-dict key of any saved version -> today's (pre-split network keys move under ``model.``)."""
    return MODEL_PREFIX + key if key.startswith(LEGACY_NETWORK_PREFIXES) else key


def _positions(attn: Tensor) -> Tensor:
    """Position ids that skip padding: 0, 1, ... over the real tokens of each row (B, S)."""
    return (attn.long().cumsum(dim=1) - 1).clamp(min=0)


def _model_file(model_id: str, revision: str | None, hub_kwargs: dict[str, Any]) -> str:
    if os.path.isdir(model_id):
        return os.path.join(model_id, SAFETENSORS_SINGLE_FILE)
    return hf_hub_download(
        repo_id=model_id, filename=SAFETENSORS_SINGLE_FILE, revision=revision, **hub_kwargs
    )
