"""``salt_minivla``: a miniVLA-style policy over a frozen lerobot-salt action tokenizer (LeRobot plugin policy).

Importing this package registers the ``salt_minivla`` policy config and the ``salt_minivla_prompt``
processor step with LeRobot.
"""

from lerobot_salt.policies.salt_minivla.configuration_salt_minivla import (
    SaltMinivlaConfig,
    SaltMinivlaConfigError,
)
from lerobot_salt.policies.salt_minivla.evaluation import evaluate_policy_on_dataset
from lerobot_salt.policies.salt_minivla.modeling_salt_minivla import SaltMinivlaPolicy
from lerobot_salt.policies.salt_minivla.processor_salt_minivla import (
    SaltMinivlaPromptProcessorStep,
    load_salt_minivla_processors,
    make_salt_minivla_pre_post_processors,
    validate_salt_minivla_processors,
)

__all__ = [
    "SaltMinivlaConfig",
    "SaltMinivlaConfigError",
    "SaltMinivlaPolicy",
    "SaltMinivlaPromptProcessorStep",
    "evaluate_policy_on_dataset",
    "load_salt_minivla_processors",
    "make_salt_minivla_pre_post_processors",
    "validate_salt_minivla_processors",
]
