"""Push a saved action tokenizer to the Hugging Face Hub and load it back by repo id.

A tokenizer artifact is a directory (``tokenizer_config.json`` + ``model.safetensors`` + ``README.md``
card). ``push_to_hub`` uploads it in one commit through ``huggingface_hub`` (with the training run's
``metrics.json``, ``training_curves.png`` and ``train_config.json`` when they sit beside it, as
``lerobot-salt-train-tokenizer --push_to_hub=true --hub_repo_id=...`` does); ``from_pretrained`` downloads
a snapshot into the Hub cache and loads it, checking the weights' sha256.

Log in first (``hf auth login``, or ``HF_TOKEN``), then::

    python examples/2_tokenizer_hub.py --tokenizer_dir=outputs/examples/quickstart/tokenizer \\
        --hub_repo_id=<user>/salt-tokenizer-demo --private

Useful Hub options (the names of ``huggingface_hub``): ``--revision=<branch>`` pushes to / loads from a
branch (created when missing), ``--create_pr`` opens a pull request instead; on load, ``--cache_dir``,
``--force_download`` and ``--local_files_only`` (use only what is cached) behave as for any Hub model.
"""

import argparse
import json
from pathlib import Path

import torch

from lerobot_salt.tokenizers import ActionTokenizer

# Files a training run writes beside output_dir/tokenizer/ that are worth sharing with the weights.
RUN_FILES = ("metrics.json", "training_curves.png")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tokenizer_dir", required=True, help="a directory written by save_pretrained")
    p.add_argument("--hub_repo_id", required=True, help="<user or org>/<name> of the Hub model repo")
    p.add_argument("--private", action="store_true")
    p.add_argument("--revision", default=None, help="branch to push to and load from (default: main)")
    p.add_argument("--create_pr", action="store_true", help="open a pull request instead of committing")
    p.add_argument("--commit_message", default=None)
    p.add_argument("--cache_dir", default=None, help="Hub cache for the download (default: HF_HUB_CACHE)")
    return p.parse_args(argv)


def main(argv=None) -> dict:
    args = parse_args(argv)
    local = ActionTokenizer.from_pretrained(args.tokenizer_dir)

    # The run's metrics / curves (in the tokenizer directory's parent, as the training CLI writes them).
    run_dir = Path(args.tokenizer_dir).parent
    extra = {name: run_dir / name for name in RUN_FILES if (run_dir / name).is_file()}
    metrics = None
    if "metrics.json" in extra:
        metrics = json.loads(extra["metrics.json"].read_text())
    # The card: license, tags, rate, held-out L1 / code usage from metrics.json, install + load snippet.
    card = local.model_card(metrics, repo_id=args.hub_repo_id, has_curves="training_curves.png" in extra)

    url = local.push_to_hub(
        args.hub_repo_id,
        private=args.private,
        commit_message=args.commit_message,
        revision=args.revision,
        create_pr=args.create_pr,
        extra_files=extra,
        card=card,
    )
    print(f"pushed: {url}")

    # Load it back by repo id. A pull request's files are at the ref refs/pr/<n> (n ends the PR's URL).
    revision = f"refs/pr/{url.rstrip('/').rsplit('/', 1)[-1]}" if args.create_pr else args.revision
    remote = ActionTokenizer.from_pretrained(args.hub_repo_id, revision=revision, cache_dir=args.cache_dir)
    # Same tokenizer: identical state (statistics, codebooks / BPE) and identical ids on a random chunk.
    chunk = torch.rand(4, local.config.chunk_size, local.config.action_dim) * 2 - 1
    same_ids = torch.equal(remote.encode(chunk).ids, local.encode(chunk).ids)
    same_state = all(torch.equal(v, remote.state_dict()[k]) for k, v in local.state_dict().items())
    print(f"loaded {args.hub_repo_id}: {remote.config.type}, same ids {same_ids}, same state {same_state}")
    return {"url": url, "uploaded_extra": sorted(extra), "same_ids": same_ids, "same_state": same_state}


if __name__ == "__main__":
    main()
