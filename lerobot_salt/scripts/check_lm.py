r"""Can a frozen LM read a soft prefix? Measure its oracle-prefix drop on a dataset's instructions and verbs.

One free prefix vector per verb class is optimised on the frozen LM's cross-entropy (SALT's layout: prefix,
describe prompt, instruction); the held-out CE without a prefix, with one shared vector and with one vector
per class is reported in nats per instruction token (:mod:`lerobot_salt.lm.prefix_check`). A useful LM for
SALT has a clearly positive ``class_drop``; an LM that never saw context before an instruction has ~0::

    lerobot-salt-check-lm --lm=outputs/lm/instr64 --root=outputs/synthetic_bridge \
        --output=outputs/lm/instr64/oracle_check.json

    lerobot-salt-check-lm --lm=Qwen/Qwen2.5-0.5B --root=/data/bridge_lerobot --device=cuda --max_episodes=2000

Needs ``<root>/meta/verb_labels.json`` (``lerobot-salt-label-verbs``; synthetic datasets ship ground truth).
"""

import json
import logging
import random
from dataclasses import dataclass
from pathlib import Path

import draccus
import torch
from lerobot.utils.utils import init_logging

from lerobot_salt.atomic import atomic_write_json
from lerobot_salt.data.reading import episode_instructions
from lerobot_salt.data.verbs import VerbLabels
from lerobot_salt.lm.prefix_check import oracle_prefix_drop
from lerobot_salt.lm.soft_prefix import DEFAULT_PROMPT, load_frozen_lm
from lerobot_salt.scripts import run_cli
from lerobot_salt.threads import configure_threads, lm_work


@dataclass
class CheckLMConfig:
    """Options of ``lerobot-salt-check-lm``."""

    # The LM: a hub id (Qwen/Qwen2.5-0.5B) or a local directory.
    lm: str | None = None
    # Dataset folder with meta/verb_labels.json.
    root: Path | None = None
    # Describe prompt between prefix and instruction (use SALT's --tokenizer.align.prompt).
    prompt: str = DEFAULT_PROMPT
    # Adam steps per set of prefix vectors, learning rate (in units of the LM's embedding RMS), batch size.
    steps: int = 300
    lr: float = 0.05
    batch_size: int = 128
    # Held-out fraction (stratified by verb) on which the cross-entropies are reported.
    eval_fraction: float = 0.2
    # Instructions are truncated to this many tokens.
    max_instruction_tokens: int = 32
    # Use at most this many labelled episodes (a random subset, seed below); 0 uses all.
    max_episodes: int = 0
    seed: int = 0
    # LM dtype (auto: bfloat16 on a CUDA GPU that supports it, else float32) and device (auto: cuda if any).
    dtype: str = "auto"
    device: str = "auto"
    # Optional JSON file for the result.
    output: Path | None = None
    # Torch CPU threads (null or 0: auto, lerobot_salt.threads.configure_threads; OMP_NUM_THREADS wins).
    num_threads: int | None = None

    def __post_init__(self) -> None:
        if self.lm is None or self.root is None:
            raise ValueError("--lm (hub id or directory) and --root (dataset with verb labels) are required")


@draccus.wrap()
def check_lm(cfg: CheckLMConfig) -> dict:
    """Run the oracle-prefix check; returns (and optionally writes) its result."""
    configure_threads(cfg.num_threads, lm_work(cfg.lm))
    verbs = VerbLabels.load(cfg.root)
    instructions = episode_instructions(cfg.root)
    idx = sorted(i for i in verbs.episodes if i in instructions)
    if cfg.max_episodes and len(idx) > cfg.max_episodes:
        idx = sorted(random.Random(cfg.seed).sample(idx, cfg.max_episodes))
    device = ("cuda" if torch.cuda.is_available() else "cpu") if cfg.device == "auto" else cfg.device
    lm, text_tokenizer = load_frozen_lm(cfg.lm, cfg.dtype, device)
    result = oracle_prefix_drop(
        lm, text_tokenizer, [instructions[i] for i in idx], [verbs.class_index(i) for i in idx],
        prompt=cfg.prompt, steps=cfg.steps, lr=cfg.lr, batch_size=cfg.batch_size,
        eval_fraction=cfg.eval_fraction, max_instruction_tokens=cfg.max_instruction_tokens, seed=cfg.seed,
    ).to_dict()  # fmt: skip
    result["lm"] = cfg.lm
    logging.info("%s", json.dumps(result, indent=1))
    if cfg.output is not None:
        atomic_write_json(cfg.output, result)
    return result


def main() -> None:
    """Console entry point ``lerobot-salt-check-lm``."""
    init_logging()
    run_cli(check_lm)


if __name__ == "__main__":
    main()
