"""Use the ``salt_action_tokenizer`` processor step inside your own LeRobot ``DataProcessorPipeline``.

The step turns a batch's *normalized* action chunk into token ids, exactly as LeRobot's FAST
``ActionTokenizerProcessorStep`` does for ``pi0_fast``: the ids go into the batch as ``action.tokens``
(B, L) int64 with ``action.token_mask`` (B, L) bool; the action itself is left in place. It does not
normalize: put LeRobot's ``NormalizerProcessorStep`` in front of it, fed with the tokenizer's own q01/q99
(``tokenizer_dataset_stats``, QUANTILES mode), so the action is normalized exactly once.

This example builds such a pipeline with a step of your own after it (a token-usage counter), runs it on
DataLoader batches of a LeRobotDataset, saves it with ``save_pretrained`` (the tokenizer's weights go into
the pipeline's safetensors: no reference to the tokenizer directory is kept) and reloads it::

    python examples/3_processor_step_in_pipeline.py --tokenizer_dir=outputs/examples/quickstart/tokenizer \\
        --dataset_root=outputs/synthetic_bridge --output_dir=outputs/examples/pipeline
"""

import argparse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from lerobot.configs import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.lerobot_types import EnvTransition, TransitionKey
from lerobot.processor import (
    DataProcessorPipeline,
    NormalizerProcessorStep,
    ProcessorStep,
    ProcessorStepRegistry,
)
from lerobot.utils.constants import ACTION, ACTION_TOKEN_MASK, ACTION_TOKENS

import lerobot_salt  # noqa: F401  (registers "salt_action_tokenizer"; LeRobot's CLIs import the plugin themselves)
from lerobot_salt.tokenizers import ActionTokenizer
from lerobot_salt.tokenizers.processor import (
    ACTION_NORMALIZATION_MODE,
    SaltActionTokenizerProcessorStep,
    tokenizer_dataset_stats,
)


@ProcessorStepRegistry.register("example_token_usage")
@dataclass
class TokenUsageStep(ProcessorStep):
    """Your own step: counts how often each token id occurs in the batches that pass (real tokens only)."""

    vocab_size: int = 256
    counts: torch.Tensor = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.counts is None:
            self.counts = torch.zeros(self.vocab_size, dtype=torch.int64)

    def __call__(self, transition: EnvTransition) -> EnvTransition:
        data = transition.get(TransitionKey.COMPLEMENTARY_DATA) or {}
        if ACTION_TOKENS in data:  # absent at inference (no action to tokenize)
            ids = data[ACTION_TOKENS][data[ACTION_TOKEN_MASK]]
            self.counts += torch.bincount(ids.cpu(), minlength=self.vocab_size)
        return transition

    def get_config(self) -> dict[str, Any]:
        return {"vocab_size": self.vocab_size}

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"counts": self.counts}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.counts = state["counts"].clone()

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


def build_pipeline(tok: ActionTokenizer) -> DataProcessorPipeline:
    """normalize the action with the tokenizer's statistics -> tokenize -> count token usage."""
    normalizer = NormalizerProcessorStep(
        features={ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(tok.config.action_dim,))},
        norm_map={FeatureType.ACTION: ACTION_NORMALIZATION_MODE},
        stats=tokenizer_dataset_stats(tok),  # the action entry is the tokenizer's q01 / q99
    )
    steps = [
        normalizer,
        SaltActionTokenizerProcessorStep(tokenizer=tok),
        TokenUsageStep(vocab_size=tok.vocab_size),
    ]
    return DataProcessorPipeline(steps=steps, name="my_action_pipeline")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tokenizer_dir", required=True, help="a saved tokenizer (directory or Hub repo id)")
    p.add_argument("--dataset_repo_id", default="local/synthetic_bridge")
    p.add_argument("--dataset_root", required=True)
    p.add_argument("--output_dir", required=True, help="where the pipeline is saved")
    p.add_argument("--batch_size", type=int, default=32)
    p.add_argument("--num_batches", type=int, default=4)
    return p.parse_args(argv)


def main(argv=None) -> dict:
    args = parse_args(argv)
    tok = ActionTokenizer.from_pretrained(args.tokenizer_dir)
    pipeline = build_pipeline(tok)

    # Frames with their next chunk_size actions (steps past an episode's end are padded, see action_is_pad).
    meta = LeRobotDataset(args.dataset_repo_id, root=args.dataset_root)
    dataset = LeRobotDataset(
        args.dataset_repo_id,
        root=args.dataset_root,
        delta_timestamps={ACTION: [i / meta.fps for i in range(tok.config.chunk_size)]},
    )
    loader = torch.utils.data.DataLoader(dataset, batch_size=args.batch_size, shuffle=False)
    first = None
    for i, batch in enumerate(loader):
        if i == args.num_batches:
            break
        out = pipeline(batch)  # a batch dict in, a batch dict out, with action.tokens / action.token_mask
        first = first or {"raw": batch[ACTION], "tokens": out[ACTION_TOKENS], "mask": out[ACTION_TOKEN_MASK]}
    usage = pipeline.steps[-1].counts
    print(f"action.tokens {tuple(first['tokens'].shape)}; {int((usage > 0).sum())}/{tok.vocab_size} ids used")

    # Save and reload: the tokenizer travels inside the pipeline's safetensors.
    out_dir = Path(args.output_dir)
    pipeline.save_pretrained(out_dir)
    loaded = DataProcessorPipeline.from_pretrained(out_dir, config_filename="my_action_pipeline.json")
    same_counts = torch.equal(loaded.steps[-1].counts, usage)  # the counter's state was saved too
    again = loaded({ACTION: first["raw"]})  # (this batch is counted again by the reloaded counter)
    same = same_counts and torch.equal(again[ACTION_TOKENS], first["tokens"])
    print(f"saved to {out_dir}; the reloaded pipeline gives the same tokens and counts: {same}")
    return {
        "first": first,
        "usage": usage,
        "reloaded_same": same,
        "saved": sorted(p.name for p in out_dir.iterdir()),
    }


if __name__ == "__main__":
    main()
