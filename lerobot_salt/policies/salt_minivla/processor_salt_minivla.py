"""Pre- and post-processing pipelines of ``salt_minivla``, built from LeRobot's default steps.

    preprocessor:  rename_observations_processor -> to_batch_processor
                   -> normalizer_processor      (action: QUANTILES with the *tokenizer's* q01 / q99)
                   -> salt_minivla_prompt       (task -> prompt template -> LM token ids, left-padded)
                   -> device_processor
    postprocessor: unnormalizer_processor (the same tokenizer statistics) -> device_processor (cpu)

A factory composing LeRobot's default steps with one of ours, as ``policies/act/processor_act.py``. Actions
are normalized exactly once, by LeRobot's normalizer fed with the tokenizer's statistics, and unnormalized with
the same statistics, so the policy's decoded chunk comes back in dataset units. The tokenizer itself belongs
to the policy, which encodes its training targets from the normalized chunk: the pipelines hold only its
statistics (pipelines saved before, with a ``salt_action_tokenizer`` step, still load; the policy ignores the
ids that step adds). Both pipelines are saved with the policy and reloaded from JSON by ``lerobot-train
--resume``, fine-tuning and ``lerobot-eval``, which override the four default steps by name (device,
normalizer, rename, unnormalizer). The prompt step stores the LM tokenizer's ``tokenizer.json`` (as bytes), so
it needs neither the LM directory nor the hub once saved.

Axis letters: B batch, L_p prompt tokens.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from lerobot.configs import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.lerobot_types import EnvTransition, TransitionKey
from lerobot.processor import (
    NormalizerProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    ProcessorStep,
    ProcessorStepRegistry,
    UnnormalizerProcessorStep,
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)
from lerobot.utils.constants import ACTION, OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS
from tokenizers import Tokenizer

from lerobot_salt.policies.salt_minivla.configuration_salt_minivla import SaltMinivlaConfig
from lerobot_salt.policies.salt_minivla.modeling_salt_minivla import (
    check_tokenizer_fits,
    load_action_tokenizer,
)
from lerobot_salt.tokenizers.processor import (  # (also registers salt_action_tokenizer for old pipelines)
    check_normalizer_stats,
    tokenizer_dataset_stats,
)

logger = logging.getLogger(__name__)


@ProcessorStepRegistry.register(name="salt_minivla_prompt")
@dataclass
class SaltMinivlaPromptProcessorStep(ProcessorStep):
    """Format each task with the prompt template and tokenize it for the LM, left-padded.

    Writes ``observation.language.tokens`` (B, L_p) int64 and ``observation.language.attention_mask``
    (B, L_p) bool, padded on the left to the batch's longest prompt, so every prompt ends where the action
    tokens begin. A prompt longer than ``max_length`` loses words from the end of its instruction (never the
    template) and a warning says so.

    Attributes:
        lm_tokenizer: hub id or directory of the LM whose (fast) tokenizer to use; read on first use only.
        prompt_template: the prompt, with ``{instruction}`` replaced by the task string.
        max_length: longest prompt in tokens.
        task_key: complementary-data key of the task strings.
    """

    lm_tokenizer: str | None = None
    prompt_template: str = "{instruction}"
    max_length: int = 96
    task_key: str = "task"
    _tokenizer: Tokenizer | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if "{instruction}" not in self.prompt_template:
            raise ValueError(f"prompt_template must contain '{{instruction}}'; got {self.prompt_template!r}")
        if self.max_length < 1:
            raise ValueError(f"max_length must be >= 1, got {self.max_length}")

    @property
    def tokenizer(self) -> Tokenizer:
        """The LM's tokenizer (loaded from ``lm_tokenizer`` unless restored from a saved pipeline)."""
        if self._tokenizer is None:
            if self.lm_tokenizer is None:
                raise ValueError(
                    "salt_minivla_prompt has neither a saved tokenizer nor `lm_tokenizer` to load"
                )
            from transformers import AutoTokenizer

            hf = AutoTokenizer.from_pretrained(self.lm_tokenizer)
            if not getattr(hf, "is_fast", False):
                raise ValueError(
                    f"{self.lm_tokenizer!r} has no fast tokenizer (tokenizer.json), which the prompt step needs"
                )
            self._tokenizer = Tokenizer.from_str(hf.backend_tokenizer.to_str())
        return self._tokenizer

    def prompt(self, task: str) -> str:
        """The prompt of one task string."""
        return self.prompt_template.replace("{instruction}", task.strip())

    def encode(self, tasks: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """Task strings -> ids (B, L_p) and mask (B, L_p), left-padded to the longest prompt."""
        rows = [self._encode_one(t) for t in tasks]
        width = max(len(r) for r in rows)
        ids = torch.zeros(len(rows), width, dtype=torch.long)  # (B, L_p)
        mask = torch.zeros(len(rows), width, dtype=torch.bool)  # (B, L_p)
        for i, r in enumerate(rows):
            if r:
                ids[i, width - len(r) :] = torch.tensor(r, dtype=torch.long)
                mask[i, width - len(r) :] = True
        return ids, mask

    def _encode_one(self, task: str) -> list[int]:
        ids = self.tokenizer.encode(self.prompt(task)).ids
        if len(ids) <= self.max_length:
            return ids
        words = task.split()
        while words:
            words.pop()
            ids = self.tokenizer.encode(self.prompt(" ".join(words))).ids
            if len(ids) <= self.max_length:
                logger.warning(
                    "salt_minivla: the prompt of instruction %r is longer than max_prompt_tokens=%d; "
                    "truncated to %r",
                    task,
                    self.max_length,
                    " ".join(words),
                )
                return ids
        raise ValueError(
            f"the prompt template alone is {len(ids)} tokens, more than max_prompt_tokens={self.max_length}: "
            "raise --policy.max_prompt_tokens or shorten --policy.prompt_template"
        )

    def __call__(self, transition: EnvTransition) -> EnvTransition:
        """Add the prompt tokens to the observation."""
        new = transition.copy()
        complementary = new.get(TransitionKey.COMPLEMENTARY_DATA) or {}
        tasks = complementary.get(self.task_key)
        if tasks is None:
            raise ValueError(
                f"salt_minivla needs an instruction: no {self.task_key!r} in the batch (datasets give it per "
                "frame; at inference put the instruction in observation['task'])"
            )
        tasks = [tasks] if isinstance(tasks, str) else list(tasks)
        bad = [i for i, t in enumerate(tasks) if not isinstance(t, str)]
        if bad:
            raise ValueError(
                f"salt_minivla needs one instruction string per sample; {self.task_key!r} entry {bad[0]} of the "
                f"batch is {tasks[bad[0]]!r} ({type(tasks[bad[0]]).__name__}): set observation['task'] to the "
                "instruction text"
            )
        ids, mask = self.encode(tasks)
        observation = dict(new.get(TransitionKey.OBSERVATION) or {})
        observation[OBS_LANGUAGE_TOKENS] = ids
        observation[OBS_LANGUAGE_ATTENTION_MASK] = mask
        new[TransitionKey.OBSERVATION] = observation
        return new

    def get_config(self) -> dict[str, Any]:
        """JSON constructor kwargs (the tokenizer itself is in the state dict)."""
        return {
            "lm_tokenizer": self.lm_tokenizer,
            "prompt_template": self.prompt_template,
            "max_length": self.max_length,
            "task_key": self.task_key,
        }

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The LM tokenizer's JSON as a uint8 tensor, so a saved pipeline needs no tokenizer directory."""
        raw = self.tokenizer.to_str().encode("utf-8")
        return {"tokenizer_json": torch.frombuffer(bytearray(raw), dtype=torch.uint8).clone()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restore the LM tokenizer from its JSON bytes."""
        if set(state) != {"tokenizer_json"}:
            raise ValueError(
                f"salt_minivla_prompt state must hold exactly 'tokenizer_json', got {sorted(state)}"
            )
        self._tokenizer = Tokenizer.from_str(
            bytes(state["tokenizer_json"].cpu().numpy().tobytes()).decode("utf-8")
        )

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        """Declare the two language features it adds."""
        obs = dict(features.get(PipelineFeatureType.OBSERVATION, {}))
        obs[OBS_LANGUAGE_TOKENS] = PolicyFeature(type=FeatureType.LANGUAGE, shape=(self.max_length,))
        obs[OBS_LANGUAGE_ATTENTION_MASK] = PolicyFeature(type=FeatureType.LANGUAGE, shape=(self.max_length,))
        return {**features, PipelineFeatureType.OBSERVATION: obs}


def make_salt_minivla_pre_post_processors(
    config: SaltMinivlaConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """The policy's pipelines; LeRobot finds this function by name (``make_<type>_pre_post_processors``).

    Args:
        config: the policy config; ``config.action_tokenizer`` names the tokenizer whose statistics normalize
            the action (the only thing the pipelines take from it: the policy owns the tokenizer).
        dataset_stats: the dataset's statistics (``dataset.meta.stats``); the action entry is replaced by the
            tokenizer's q01 / q99.

    Raises:
        ValueError: when the tokenizer cannot be loaded or does not match the config.
    """
    if config.action_tokenizer is None:
        raise ValueError(
            "make_salt_minivla_pre_post_processors needs config.action_tokenizer (a tokenizer directory)"
        )
    tokenizer = load_action_tokenizer(config.action_tokenizer)
    check_tokenizer_fits(tokenizer, config)
    steps = make_default_policy_processor_steps(config, tokenizer_dataset_stats(tokenizer, dataset_stats))
    input_steps: list[ProcessorStep] = [
        steps.rename_observations,
        steps.add_batch_dim,
        steps.normalize,
        SaltMinivlaPromptProcessorStep(
            lm_tokenizer=config.lm_backbone,
            prompt_template=config.prompt_template,
            max_length=config.max_prompt_tokens,
        ),
        steps.to_device,
    ]
    output_steps: list[ProcessorStep] = [steps.unnormalize, steps.to_cpu]
    return make_policy_processor_pipelines(input_steps=input_steps, output_steps=output_steps)


def load_salt_minivla_processors(
    pretrained_path: str | Path, device: str | None = None
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Load a saved policy's pipelines as ``lerobot-eval`` does, on ``device`` (default: the best available).

    The device override lets a pipeline saved on a GPU load on a CPU-only machine.
    """
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.utils.device_utils import auto_select_torch_device

    config = PreTrainedConfig.from_pretrained(pretrained_path)
    target = device or auto_select_torch_device().type
    return make_pre_post_processors(
        config,
        pretrained_path=str(pretrained_path),
        preprocessor_overrides={"device_processor": {"device": target}},
    )


def validate_salt_minivla_processors(
    policy: Any,
    preprocessor: PolicyProcessorPipeline,
    postprocessor: PolicyProcessorPipeline,
) -> None:
    """Raise unless the pipelines hold every step the policy needs, with the policy's tokenizer statistics.

    Checks the normalizer, the prompt step and the unnormalizer, whose action q01 / q99 must equal those of
    the policy's tokenizer.
    """
    tok = policy.action_tokenizer

    def find(pipeline: PolicyProcessorPipeline, cls: type, what: str) -> Any:
        found = [s for s in pipeline.steps if isinstance(s, cls)]
        if not found:
            names = [type(s).__name__ for s in pipeline.steps]
            raise ValueError(f"the {pipeline.name} lost its {what} step; it has {names}")
        return found[0]

    normalizer = find(preprocessor, NormalizerProcessorStep, "normalizer_processor")
    find(preprocessor, SaltMinivlaPromptProcessorStep, "salt_minivla_prompt")
    unnormalizer = find(postprocessor, UnnormalizerProcessorStep, "unnormalizer_processor")
    check_normalizer_stats(tok, normalizer.stats)
    check_normalizer_stats(tok, unnormalizer.stats)
    if ACTION not in (getattr(unnormalizer, "features", None) or {}):
        raise ValueError("the unnormalizer does not unnormalize the action feature")
