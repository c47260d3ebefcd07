"""Evaluate a trained ``salt_minivla`` checkpoint in SimplerEnv WidowX (ManiSkill3 port) with ``lerobot-eval``.

The plugin registers the ``simpler_widowx`` env type and the ``salt_minivla`` policy with LeRobot, so the
evaluation is LeRobot's own ``lerobot-eval``; this script only builds its arguments, runs it, and prints
the success rates it wrote to ``eval_info.json``. The equivalent command (what ``--dry_run`` prints)::

    lerobot-eval --policy.path=outputs/policy/checkpoints/last/pretrained_model \\
        --env.type=simpler_widowx --env.task=all --env.episodes_per_task=24 \\
        --eval.batch_size=1 --eval.n_episodes=24 --output_dir=outputs/eval

Needs the ``sim`` extra (``pip install "lerobot_policy_salt[sim]"``: ManiSkill3 + SAPIEN with Vulkan; on a
CPU machine, Mesa >= 25 software Vulkan) and the SimplerEnv assets (``--asset_dir``, else ManiSkill's
``MS_ASSET_DIR``). The protocol (24 episodes per task, 60 steps, 120 for eggplant, success at any step as
well as at the final step) is described in docs/simpler.md. A quick smoke run::

    python examples/5_eval_simplerenv.py --policy_path=<checkpoint> --task=carrot --n_episodes=1 \\
        --max_steps=5 --output_dir=outputs/eval_smoke
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path

TASKS = ("all", "spoon", "carrot", "block", "eggplant")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy_path", required=True, help="a pretrained_model directory or a Hub repo id")
    p.add_argument("--task", choices=TASKS, default="all")
    p.add_argument("--n_episodes", type=int, default=24, help="episodes per task (the protocol: 24)")
    p.add_argument(
        "--max_steps", type=int, default=None, help="override the task's horizon (smoke runs only)"
    )
    p.add_argument("--asset_dir", default=None, help="SimplerEnv / ManiSkill assets (default: MS_ASSET_DIR)")
    p.add_argument("--device", default=None, help="cpu / cuda (default: the checkpoint's)")
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--output_dir", required=True)
    p.add_argument("--dry_run", action="store_true", help="print the lerobot-eval command, run nothing")
    return p.parse_args(argv)


def eval_args(args: argparse.Namespace) -> list[str]:
    """The ``lerobot-eval`` flags of this evaluation (one task group per task, ``n_episodes`` each)."""
    flags = [
        f"--policy.path={args.policy_path}",
        "--env.type=simpler_widowx",
        f"--env.task={args.task}",
        f"--env.episodes_per_task={args.n_episodes}",
        "--eval.batch_size=1",  # SimplerEnv runs one ManiSkill env per process
        f"--eval.n_episodes={args.n_episodes}",
        f"--seed={args.seed}",
        f"--output_dir={args.output_dir}",
    ]
    if args.max_steps is not None:
        flags.append(f"--env.max_steps={args.max_steps}")
    if args.asset_dir is not None:
        flags.append(f"--env.asset_dir={args.asset_dir}")
    if args.device is not None:
        flags.append(f"--policy.device={args.device}")
    return flags


def main(argv=None) -> dict:
    args = parse_args(argv)
    flags = eval_args(args)
    command = ["lerobot-eval", *flags]
    print(" ".join(command))
    if args.dry_run:
        return {"command": command}
    # LeRobot's own CLI, as a subprocess (the module form of `lerobot-eval`, so the same Python runs it). In
    # Python, `lerobot.scripts.lerobot_eval.eval_main` parses the same flags from sys.argv.
    subprocess.run(
        [sys.executable, "-m", "lerobot.scripts.lerobot_eval", *flags], check=True, stdin=subprocess.DEVNULL
    )
    info = json.loads((Path(args.output_dir) / "eval_info.json").read_text())
    for group, scores in sorted(info["per_group"].items()):
        print(f"{group}: {scores['pc_success']:.1f}% success over {scores['n_episodes']} episodes")
    print(f"overall: {info['overall']['pc_success']:.1f}%")
    return {"command": command, "eval_info": info}


if __name__ == "__main__":
    main()
