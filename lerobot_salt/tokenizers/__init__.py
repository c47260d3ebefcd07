"""Action tokenizers behind one interface: Bin, FAST, residual VQ-VAE, and SALT.

SALT is a VQ-VAE trained with the language-alignment objective; it saves and loads as a VQ-VAE.
"""

# First, as before the move: the registry (and the CLI's list of types) keeps its order vqvae, salt, bin, fast.
from lerobot_salt.tokenizers.salt import SaltConfig  # noqa: F401  (registers "salt" and its objective)

# isort: split
from lerobot_salt.tokenizers.base import (
    ActionTokenizer,
    Decoded,
    StopRule,
    TokenIds,
    TokenizerConfig,
    TrainingObjective,
    get_tokenizer_class,
    register_tokenizer,
)
from lerobot_salt.tokenizers.bin import BinConfig, BinTokenizer
from lerobot_salt.tokenizers.fast import FastConfig, FastTokenizer
from lerobot_salt.tokenizers.fast.interop import LeRobotFastConfig  # noqa: F401  (registers "fast_lerobot")
from lerobot_salt.tokenizers.normalization import ActionStats, compute_action_stats
from lerobot_salt.tokenizers.vqvae import VQVAEConfig, VQVAETokenizer

__all__ = [
    "ActionStats",
    "ActionTokenizer",
    "BinConfig",
    "BinTokenizer",
    "Decoded",
    "FastConfig",
    "FastTokenizer",
    "StopRule",
    "TokenIds",
    "TokenizerConfig",
    "TrainingObjective",
    "VQVAEConfig",
    "VQVAETokenizer",
    "compute_action_stats",
    "get_tokenizer_class",
    "register_tokenizer",
]
