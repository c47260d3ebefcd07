r"""Build a small instruction LM for SALT's alignment loss from a dataset's instructions, offline, on CPU.

The model is a Qwen2-architecture causal LM with a byte-level BPE tokenizer trained on the instructions,
pretrained with contexts before the prompt so that, frozen, it reads a soft prefix
(:mod:`lerobot_salt.lm.builder`). It is saved as an ordinary Hugging Face model directory; when the dataset
has verb labels the oracle-prefix check (``lerobot-salt-check-lm``) runs on it and is written beside it::

    lerobot-salt-build-lm --root=outputs/synthetic_bridge --output_dir=outputs/lm/instr64 \
        --lm.hidden_size=64 --lm.steps=2000

    # then train SALT with it (latent_dim = the LM's hidden size)
    lerobot-salt-train-tokenizer --dataset.repo_id=local/synthetic_bridge --dataset.root=outputs/synthetic_bridge \
        --tokenizer.type=salt --tokenizer.latent_dim=64 --tokenizer.align.lm=outputs/lm/instr64 \
        --output_dir=outputs/tokenizers/salt

From a ready config: ``lerobot-salt-build-lm --config_path=configs/lm/instr64.json --root=... --output_dir=...``.
2000 steps of the 64-wide, 2-layer default take ~2-5 min on one CPU core.
"""

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs import parser
from lerobot.utils.utils import init_logging

from lerobot_salt.data.reading import check_dataset_dir, episode_instructions
from lerobot_salt.data.verbs import LABELS_FILE, VerbLabels
from lerobot_salt.lm.builder import LMPretrainConfig, build_instruction_lm
from lerobot_salt.lm.prefix_check import oracle_prefix_drop
from lerobot_salt.lm.soft_prefix import load_frozen_lm
from lerobot_salt.scripts import run_cli
from lerobot_salt.threads import configure_threads, lm_size_work

CHECK_FILE = "oracle_check.json"


@dataclass
class BuildLMConfig:
    """Options of ``lerobot-salt-build-lm``."""

    # Dataset folder (LeRobotDataset v3.0) whose episode instructions the LM is trained on.
    root: Path | None = None
    # Where to write the model directory (replaced atomically if it exists).
    output_dir: Path | None = None
    # Model size and pretraining schedule.
    lm: LMPretrainConfig = field(default_factory=LMPretrainConfig)
    # Run the oracle-prefix check afterwards when the dataset has meta/verb_labels.json.
    check: bool = True
    # Adam steps of that check.
    check_steps: int = 300
    # Torch CPU threads (null or 0: auto, lerobot_salt.threads.configure_threads; OMP_NUM_THREADS wins).
    num_threads: int | None = None

    def __post_init__(self) -> None:
        if self.root is None or self.output_dir is None:
            raise ValueError("--root (a dataset folder) and --output_dir are required")


@parser.wrap()
def build_lm(cfg: BuildLMConfig) -> dict:
    """Build the LM, then (optionally) measure its oracle-prefix drop; returns the check's result."""
    lm = cfg.lm
    configure_threads(
        cfg.num_threads, lm_size_work(lm.hidden_size, lm.num_hidden_layers, lm.intermediate_size)
    )
    check_dataset_dir(cfg.root)
    instructions = episode_instructions(cfg.root)
    texts = [instructions[i] for i in sorted(instructions)]
    logging.info(
        "building an instruction LM from %d episodes (%d unique instructions)", len(texts), len(set(texts))
    )
    out = build_instruction_lm(texts, cfg.output_dir, cfg.lm)
    logging.info("saved %s", out)
    if not (cfg.check and (Path(cfg.root) / LABELS_FILE).is_file()):
        return {}
    verbs = VerbLabels.load(cfg.root)
    idx = sorted(verbs.episodes)
    lm, text_tokenizer = load_frozen_lm(str(out), "float32")
    result = oracle_prefix_drop(
        lm, text_tokenizer, [instructions[i] for i in idx], [verbs.class_index(i) for i in idx],
        prompt=cfg.lm.prompt, steps=cfg.check_steps, max_instruction_tokens=cfg.lm.max_instruction_tokens,
    )  # fmt: skip
    (out / CHECK_FILE).write_text(json.dumps(result.to_dict(), indent=2))
    return result.to_dict()


def main() -> None:
    """Console entry point ``lerobot-salt-build-lm``."""
    init_logging()
    run_cli(build_lm)


if __name__ == "__main__":
    main()
