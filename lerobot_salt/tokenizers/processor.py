"""The LeRobot processor step that turns a batch's normalized action chunk into tokenizer ids.

It takes the place of LeRobot's ``ActionTokenizerProcessorStep`` (the FAST step of ``pi0_fast``) for any
lerobot-salt tokenizer (Bin, FAST, VQ-VAE, SALT) and keeps its contract: the ids and their mask go into
complementary data as ``action.tokens`` (B, L) int64 and ``action.token_mask`` (B, L) bool, which reach
``policy.forward`` as batch keys; the action itself stays in the transition.

    raw action (B, T, D) --NormalizerProcessorStep (QUANTILES, the tokenizer's stats)--> [-1, 1]
        --SaltActionTokenizerProcessorStep: check -> tokenizer.encode (canonicalizes: clip, gripper sign)
        --> complementary_data["action.tokens"], ["action.token_mask"]

The action is normalized exactly once, by LeRobot's ``NormalizerProcessorStep`` fed with the tokenizer's
statistics (:func:`tokenizer_dataset_stats` builds that stats dict); this step never applies the affine map.
At inference there is no action and the transition passes through unchanged.

Persistence is self-contained: ``get_config`` holds the tokenizer's config (JSON, with its ``type``) and
``state_dict`` the tokenizer's full ``state_dict`` (statistics, codebooks / decoder weights, FAST's BPE
bytes), so ``DataProcessorPipeline.save_pretrained`` writes everything into the pipeline's
``<name>_step_<i>_salt_action_tokenizer.safetensors`` and ``from_pretrained`` rebuilds the step from its
config, then loads that state, with no reference to a tokenizer directory or Hub repo.

Axis letters: B batch, T chunk steps (8), D action dims (7), L token positions.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from lerobot.configs import NormalizationMode, PipelineFeatureType, PolicyFeature
from lerobot.lerobot_types import EnvTransition, TransitionKey
from lerobot.processor import ProcessorStep, ProcessorStepRegistry
from lerobot.utils.constants import ACTION, ACTION_TOKEN_MASK, ACTION_TOKENS

from lerobot_salt.tokenizers.base import ActionTokenizer
from lerobot_salt.tokenizers.normalization import GRIPPER_TOLERANCE, lerobot_stats

logger = logging.getLogger(__name__)

# The LeRobot normalization mode that matches the tokenizers' statistics (q01/q99 -> [-1, 1]); set it for
# FeatureType.ACTION in the policy's `normalization_mapping`.
ACTION_NORMALIZATION_MODE = NormalizationMode.QUANTILES


def tokenizer_dataset_stats(
    tokenizer: ActionTokenizer,
    dataset_stats: dict[str, dict[str, Any]] | None = None,
    action_key: str = ACTION,
) -> dict[str, dict[str, Any]]:
    """Stats for LeRobot's (un)normalizer steps whose action entry is the tokenizer's own statistics.

    Args:
        tokenizer: the (fitted) tokenizer whose q01 / q99 define the action normalization.
        dataset_stats: the dataset's stats (e.g. ``dataset.meta.stats``) for the other keys; not modified.
        action_key: the action feature's key.

    Returns:
        A new dict: ``dataset_stats`` with ``action_key`` replaced by ``{"q01": (D,), "q99": (D,)}``
        (float32 numpy), for ``NormalizerProcessorStep`` / ``UnnormalizerProcessorStep`` in
        :data:`ACTION_NORMALIZATION_MODE`.
    """
    stats = dict(dataset_stats or {})
    stats[action_key] = lerobot_stats(tokenizer.stats)
    return stats


def _frame_of(complementary_data: dict[str, Any] | None, row: int, step: int) -> str:
    """``" (episode E, dataset index I + step)"`` from LeRobot's complementary data, when it has them."""
    parts = []
    for key, label in (("episode_index", "episode"), ("index", "dataset index")):
        value = (complementary_data or {}).get(key)
        if value is None:
            continue
        v = torch.as_tensor(value).reshape(-1)
        if v.numel() == 0:
            continue
        i = int(v[row if v.numel() > row else 0])
        parts.append(f"{label} {i + step}" if key == "index" else f"{label} {i}")
    return f" ({', '.join(parts)})" if parts else ""


def check_normalized_actions(
    x: torch.Tensor, tokenizer: ActionTokenizer, complementary_data: dict[str, Any] | None = None
) -> None:
    """Raise on a NaN/inf, or an off-convention gripper, in a normalized chunk batch (B, T, D).

    A gripper is off-convention when its raw value was outside the tokenizer's declared gripper range
    (normalized beyond ``[-1, 1]`` by more than ``2 * GRIPPER_TOLERANCE``). The message names the batch row,
    step and dim and, where ``complementary_data`` has them, the episode and dataset index.
    """
    finite = torch.isfinite(x)
    if not bool(finite.all()):
        b, t, d = (int(i) for i in (~finite).nonzero()[0])
        raise ValueError(
            f"action: non-finite value {x[b, t, d].item()} in batch row {b}, step {t}, dim {d}"
            f"{_frame_of(complementary_data, b, t)}: NaN/inf actions are never clipped or thresholded; fix or "
            "drop that frame of the dataset"
        )
    stats = tokenizer.stats
    limit = 1.0 + 2.0 * GRIPPER_TOLERANCE
    for g in stats.gripper_dims:
        out = x[..., g].abs() > limit
        if bool(out.any()):
            b, t = (int(i) for i in out.nonzero()[0])
            lo, hi = float(stats.q01[g]), float(stats.q99[g])
            raw = (float(x[b, t, g]) + 1.0) * (hi - lo) / 2.0 + lo
            raise ValueError(
                f"action: gripper dim {g} = {raw:.6g} (raw; {float(x[b, t, g]):.6g} normalized) in batch row {b}, "
                f"step {t}{_frame_of(complementary_data, b, t)} is outside the declared gripper range "
                f"[{lo:g}, {hi:g}] ({lo:g} closed, {hi:g} open); convert the dataset's gripper to that convention "
                "(a -1/+1 gripper: (g + 1) / 2, a 0/255 one: g / 255)"
            )


@torch.no_grad()
def encode_actions(
    tokenizer: ActionTokenizer,
    action: torch.Tensor,
    width: int,
    complementary_data: dict[str, Any] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Normalized action chunk (B, T, D) or (T, D) -> (ids, mask), (B, W) or (W,), on the action's device.

    The ids are padded (id 0, mask False) to ``width`` positions; a batch whose longest encoding is wider is
    padded to that instead (with a warning), never truncated: a truncated target would teach a policy
    malformed sequences.

    Raises:
        ValueError: on a NaN/inf action or a gripper outside its declared range, before anything is clipped or
            thresholded; the message names the batch row and step and, when ``complementary_data`` holds
            LeRobot's ``episode_index`` / ``index``, the episode and frame.
    """
    if not isinstance(action, torch.Tensor):
        raise ValueError(f"action must be a torch.Tensor chunk (B, T, D), got {type(action).__name__}")
    single = action.ndim == 2
    x = action[None] if single else action  # (B, T, D)
    check_normalized_actions(x, tokenizer, complementary_data)
    enc = tokenizer.encode(x.float())
    ids, mask = enc.ids, enc.mask  # (B, L)
    if ids.shape[1] > width:
        logger.warning(
            "action tokens: the longest encoding in this batch has %d ids, more than %d; padding this batch "
            "to %d (raise max_action_tokens to keep a fixed width)",
            ids.shape[1],
            width,
            ids.shape[1],
        )
        width = ids.shape[1]
    pad = width - ids.shape[1]
    ids = torch.nn.functional.pad(ids, (0, pad), value=0).to(action.device)  # (B, W)
    mask = torch.nn.functional.pad(mask, (0, pad), value=False).to(action.device)  # (B, W)
    return (ids[0], mask[0]) if single else (ids, mask)


@ProcessorStepRegistry.register(name="salt_action_tokenizer")
@dataclass
class SaltActionTokenizerProcessorStep(ProcessorStep):
    """Encode the normalized action chunk into token ids (+ mask) in complementary data.

    Build it from a fitted tokenizer, ``SaltActionTokenizerProcessorStep(tokenizer=tok)``; pipelines rebuild
    it from ``tokenizer_config`` and then load the tokenizer's state with :meth:`load_state_dict` (a
    tokenizer passed as an override is kept instead).

    Attributes:
        tokenizer: the tokenizer object (not serialized: its config and state are).
        tokenizer_config: the tokenizer's JSON config with its ``type``; filled from ``tokenizer`` if given.
        max_action_tokens: width of ``action.tokens``; None uses ``tokenizer.max_tokens_per_chunk``. A batch
            whose longest encoding is wider is padded to that instead (with a warning), never truncated: a
            truncated target would teach the policy malformed sequences.
    """

    tokenizer: ActionTokenizer | None = field(default=None, repr=False)
    tokenizer_config: dict[str, Any] | None = None
    max_action_tokens: int | None = None

    # Whether `tokenizer` was given (kept over saved state, as LeRobot's normalizer keeps override stats).
    _tokenizer_provided: bool = field(default=False, init=False, repr=False)

    def __post_init__(self) -> None:
        self._tokenizer_provided = self.tokenizer is not None
        if self.tokenizer is None:
            if self.tokenizer_config is None:
                raise ValueError("SaltActionTokenizerProcessorStep needs `tokenizer` or `tokenizer_config`")
            self.tokenizer = ActionTokenizer.from_config(self.tokenizer_config)
        self.tokenizer_config = self.tokenizer.config_dict()
        self.tokenizer.eval()
        if self.max_action_tokens is not None and self.max_action_tokens < 1:
            raise ValueError(f"max_action_tokens must be >= 1 or None, got {self.max_action_tokens}")

    @property
    def width(self) -> int:
        """Token positions per sample in ``action.tokens`` (before any widening for long encodings)."""
        assert self.tokenizer is not None
        return self.max_action_tokens or self.tokenizer.max_tokens_per_chunk

    def __call__(self, transition: EnvTransition) -> EnvTransition:
        """Add ``action.tokens`` / ``action.token_mask`` to complementary data; pass through a None action."""
        self._current_transition = transition.copy()
        new_transition = self._current_transition
        action = new_transition.get(TransitionKey.ACTION)
        if action is None:  # inference: nothing to tokenize
            return new_transition
        tokens, mask = self.tokenize(
            action, complementary_data=new_transition.get(TransitionKey.COMPLEMENTARY_DATA)
        )
        complementary = dict(new_transition.get(TransitionKey.COMPLEMENTARY_DATA) or {})
        complementary[ACTION_TOKENS] = tokens
        complementary[ACTION_TOKEN_MASK] = mask
        new_transition[TransitionKey.COMPLEMENTARY_DATA] = complementary
        return new_transition

    def tokenize(
        self, action: torch.Tensor, complementary_data: dict[str, Any] | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalized action chunk (B, T, D) or (T, D) -> (ids, mask), (B, W) or (W,): :func:`encode_actions`."""
        assert self.tokenizer is not None
        return encode_actions(self.tokenizer, action, self.width, complementary_data)

    def get_config(self) -> dict[str, Any]:
        """JSON constructor kwargs: the tokenizer's config (with ``type``) and the token width."""
        assert self.tokenizer is not None
        # Read live: fitting after construction (FAST's rate matching) writes the chosen scale into the config.
        self.tokenizer_config = self.tokenizer.config_dict()
        return {"tokenizer_config": self.tokenizer_config, "max_action_tokens": self.max_action_tokens}

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The tokenizer's state dict, flat, contiguous, on CPU."""
        assert self.tokenizer is not None
        return {k: v.detach().cpu().contiguous() for k, v in self.tokenizer.state_dict().items()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Load the tokenizer's state (strict: every key must match).

        A tokenizer passed to the constructor wins: ``DataProcessorPipeline.from_pretrained(...,
        overrides={"salt_action_tokenizer": {"tokenizer": tok}})`` swaps in ``tok`` and ignores the saved state,
        as LeRobot's normalizer keeps override stats.
        """
        assert self.tokenizer is not None
        if self._tokenizer_provided:
            logger.info(
                "salt_action_tokenizer: keeping the tokenizer passed in; the saved state is not loaded"
            )
            return
        self.tokenizer.load_state_dict(state, strict=True)
        self.tokenizer.eval()

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        """Features are unchanged: the ids go to complementary data, the action stays (as LeRobot's FAST step)."""
        return features


def check_normalizer_stats(
    tokenizer: ActionTokenizer, normalizer_stats: dict[str, Any], action_key: str = ACTION
) -> None:
    """Raise when a normalizer's action stats differ from the tokenizer's (the ids would be off-distribution).

    Args:
        tokenizer: the tokenizer a pipeline's action-token step holds.
        normalizer_stats: the stats dict of the pipeline's ``NormalizerProcessorStep`` (``step.stats``).
        action_key: the action feature's key.
    """
    entry = normalizer_stats.get(action_key)
    if entry is None or "q01" not in entry or "q99" not in entry:
        raise ValueError(
            f"the normalizer has no q01/q99 stats for {action_key!r}: build it with "
            "tokenizer_dataset_stats(tokenizer, dataset_stats) and NormalizationMode.QUANTILES"
        )
    ours = lerobot_stats(tokenizer.stats)
    for name in ("q01", "q99"):
        theirs = np.asarray(torch.as_tensor(entry[name]).cpu(), dtype=np.float32).reshape(-1)
        if theirs.shape != ours[name].shape or not np.allclose(theirs, ours[name], rtol=0, atol=1e-6):
            raise ValueError(
                f"normalizer {action_key}.{name} {theirs.tolist()} differs from the tokenizer's "
                f"{ours[name].tolist()}: feed the normalizer tokenizer_dataset_stats(tokenizer, ...)"
            )
