"""Give a trained ``salt_minivla`` policy another action tokenizer (e.g. VQ-VAE -> SALT), ready to fine-tune.

Be clear about what this is. A trained policy *keeps* its tokenizer: the frozen tokenizer is inside the
checkpoint (``action_tokenizer.*`` tensors), and the LM learnt one embedding / output row per action id of
*that* tokenizer. Another tokenizer's ids mean other things (another vocabulary, another number of ids per
chunk), so the policy cannot simply be pointed at it; ``SaltMinivlaPolicy`` refuses a mismatched tokenizer
("a trained policy keeps its tokenizer"). What you *can* do, and what this example does:

  1. build a **new** policy with the same architecture and the new tokenizer;
  2. copy over every weight that does not depend on the tokenizer: the vision tower(s), the projector(s)
     and the whole LM, text-vocabulary rows of its embedding included;
  3. start the new tokenizer's action rows from the distribution of the trained text rows (their mean and
     covariance, as Hugging Face's ``mean_resizing`` does), since nothing trained exists for them;
  4. rebuild the pre/post-processors around the new tokenizer (its q01/q99 normalize the action), and save
     everything as a pretrained-model directory.

The result predicts **untrained** action rows: fine-tune it before use, with LeRobot's own trainer::

    python examples/4_swap_policy_tokenizer.py \\
        --policy_path=outputs/policy/checkpoints/last/pretrained_model \\
        --new_tokenizer=outputs/tok/salt/tokenizer \\
        --dataset_repo_id=local/synthetic_bridge --dataset_root=outputs/synthetic_bridge \\
        --output_dir=outputs/policy_salt_init
    lerobot-train --policy.path=outputs/policy_salt_init --dataset.repo_id=local/synthetic_bridge \\
        --dataset.root=outputs/synthetic_bridge --policy.push_to_hub=false --output_dir=outputs/policy_salt

To compare tokenizers fairly, training each policy from the same pretrained backbones
(``lerobot-train --policy.type=salt_minivla --policy.action_tokenizer=<each tokenizer>``) is the clean
experiment; this warm start only saves the vision-language part of the training.
"""

import argparse
import copy
from pathlib import Path

import torch
from lerobot.configs import PreTrainedConfig
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
from lerobot.policies.factory import make_pre_post_processors

import lerobot_salt  # noqa: F401  (registers salt_minivla with LeRobot's factories)
from lerobot_salt.policies.salt_minivla import SaltMinivlaPolicy
from lerobot_salt.tokenizers import ActionTokenizer


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--policy_path", required=True, help="a saved salt_minivla (pretrained_model dir or Hub id)"
    )
    p.add_argument("--new_tokenizer", required=True, help="the tokenizer to swap in (directory or Hub id)")
    p.add_argument("--dataset_repo_id", required=True, help="the dataset the policy will be fine-tuned on")
    p.add_argument("--dataset_root", default=None)
    p.add_argument("--output_dir", required=True)
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args(argv)


def main(argv=None) -> dict:
    args = parse_args(argv)
    old = SaltMinivlaPolicy.from_pretrained(args.policy_path)  # brings its own (old) tokenizer
    new_tok = ActionTokenizer.from_pretrained(args.new_tokenizer)

    # 1. Same architecture, new tokenizer. The saved config records the resolved backbones, so the new
    #    policy is built without downloading them (from_checkpoint: its weights are filled in step 2).
    config = copy.deepcopy(old.config)
    config.action_tokenizer = str(args.new_tokenizer)
    config.action_tokenizer_config = None  # filled from new_tok
    torch.manual_seed(args.seed)
    new = SaltMinivlaPolicy(config, action_tokenizer=new_tok, from_checkpoint=True)

    # 2. Copy every tokenizer-independent weight. The LM's input / output embeddings hold the text rows
    #    [0, start) then the action rows [start, end): only the text rows carry over.
    start = old.model.action_vocab.start
    old_state, new_state = old.state_dict(), new.state_dict()
    copied, action_rows = [], []
    with torch.no_grad():
        for key, value in new_state.items():
            if key.startswith("action_tokenizer.") or key not in old_state:
                continue
            src = old_state[key]
            if src.shape == value.shape and not key.startswith("action_vocab."):
                value.copy_(src)
                copied.append(key)
            elif src.ndim == 2 and src.shape[1:] == value.shape[1:] and src.shape[0] > start:
                value[:start].copy_(src[:start])  # text rows; the action rows are initialized below
                action_rows.append(key)
        # 3. New action rows ~ N(mean, 1e-9 cov) of the trained text rows (HF's mean_resizing).
        for key in action_rows:
            rows = new_state[key]
            text = rows[:start].float()
            mean = text.mean(0)
            centered = text - mean
            cov = centered.T @ centered / text.shape[0]
            dist = torch.distributions.MultivariateNormal(
                mean, covariance_matrix=1e-9 * cov + 1e-12 * torch.eye(len(mean))
            )
            rows[start:] = dist.sample((rows.shape[0] - start,)).to(rows.dtype)
    kept = [k for k in old_state if not k.startswith("action_tokenizer.")]
    print(
        f"copied {len(copied)} of {len(kept)} tokenizer-independent tensors; text rows of {action_rows}; "
        f"action rows: {old.model.action_vocab.end - start} ({old.action_tokenizer.config.type}) -> "
        f"{new.model.action_vocab.end - start} ({new_tok.config.type}), untrained"
    )

    # 4. Pipelines around the new tokenizer (its statistics normalize the action) and save it all.
    meta = LeRobotDatasetMetadata(args.dataset_repo_id, root=args.dataset_root)
    pre, post = make_pre_post_processors(new.config, dataset_stats=meta.stats)
    out = Path(args.output_dir)
    new.save_pretrained(out)
    pre.save_pretrained(out)
    post.save_pretrained(out)
    reloaded = PreTrainedConfig.from_pretrained(out)
    print(f"saved to {out}: a {reloaded.type} with a {reloaded.action_tokenizer_config['type']} tokenizer")
    return {"policy": new, "copied": copied, "text_rows": action_rows, "output_dir": out}


if __name__ == "__main__":
    main()
