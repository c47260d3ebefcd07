"""salt_minivla through LeRobot's own entry points: lerobot-train (+ --resume), lerobot-eval, plugin discovery.

One session fixture runs the slow subprocesses once (train 12 steps, resume to 18, a fresh-process probe of
both checkpoints, lerobot-eval on the last one); the tests read their outputs. Tokenizer swaps run
``lerobot-train``'s ``main`` in-process with the same arguments but one flag.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
import torch
from lerobot.utils.constants import ACTION

from lerobot_salt.policies.salt_minivla import SaltMinivlaPolicy, load_salt_minivla_processors
from lerobot_salt.tokenizers.base import ActionTokenizer
from tests.policies.conftest import PROMPT, REPO_ID, fixed_batch

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
TRAIN_STEPS, RESUME_STEPS = 12, 18
pytestmark = pytest.mark.slow


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
    env.update(HF_HUB_OFFLINE="1", OMP_NUM_THREADS="1", WANDB_MODE="disabled", PYTHONPATH=str(ROOT))
    return env


def _run(cmd: list[str], log: Path, extra_env: dict | None = None) -> str:
    proc = subprocess.run(
        cmd, cwd=ROOT, env={**_env(), **(extra_env or {})}, capture_output=True, text=True, timeout=600
    )
    log.write_text(proc.stdout + proc.stderr)
    if proc.returncode != 0:
        raise AssertionError(
            f"{' '.join(cmd[:3])} failed ({proc.returncode}):\n{(proc.stdout + proc.stderr)[-4000:]}"
        )
    return proc.stdout + proc.stderr


def train_args(
    tokenizer: Path, dataset: Path, vision: list[Path], lm: Path, out: Path, steps: int
) -> list[str]:
    """The documented command line, on the tiny backbones; only --policy.action_tokenizer names the tokenizer."""
    return [
        "--policy.type=salt_minivla",
        f"--policy.action_tokenizer={tokenizer}",
        f"--policy.vision_backbones=[{vision[0]},{vision[1]}]",
        f"--policy.lm_backbone={lm}",
        f"--policy.prompt_template={PROMPT}",
        "--policy.push_to_hub=false",
        "--policy.device=cpu",
        "--policy.optimizer_lr=1e-3",
        f"--dataset.repo_id={REPO_ID}",
        f"--dataset.root={dataset}",
        f"--steps={steps}",
        "--batch_size=4",
        "--num_workers=0",
        f"--save_freq={steps // 2}",
        "--log_freq=1",
        "--seed=0",
        "--wandb.enable=false",
        f"--output_dir={out}",
    ]


def _losses(log: str) -> dict[int, float]:
    return {int(s): float(v) for s, v in re.findall(r"step:(\d+) .*? loss:([0-9.]+)", log)}


@dataclass
class Session:
    out: Path
    train_log: str
    resume_log: str
    probe: dict
    eval_actions: np.ndarray
    eval_info: dict


@pytest.fixture(scope="session")
def session(policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir, tmp_path_factory) -> Session:
    tmp = tmp_path_factory.mktemp("e2e")
    out = tmp / "train"
    args = train_args(tokenizer_dirs["vqvae"], policy_dataset, vision_dirs, tiny_lm_dir, out, TRAIN_STEPS)
    train_log = _run([str(BIN / "lerobot-train"), *args], tmp / "train.log")
    config = out / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    resume_log = _run(
        [str(BIN / "lerobot-train"), f"--config_path={config}", "--resume=true", f"--steps={RESUME_STEPS}"],
        tmp / "resume.log",
    )
    ckpts = [out / "checkpoints" / f"{s:06d}" / "pretrained_model" for s in (TRAIN_STEPS, RESUME_STEPS)]
    probe_out = tmp / "probe.json"
    _run(
        [
            sys.executable,
            str(ROOT / "tests/policies/probe_checkpoint.py"),
            str(probe_out),
            str(policy_dataset),
            *map(str, ckpts),
        ],
        tmp / "probe.log",
    )
    action_log = tmp / "eval_actions.jsonl"
    _run(
        [
            str(BIN / "lerobot-eval"),
            f"--policy.path={ckpts[-1]}",
            "--env.type=salt_minivla_test",
            "--env.discover_packages_path=tests.policies.fake_env",
            "--eval.n_episodes=2",
            "--eval.batch_size=1",
            "--policy.device=cpu",
            f"--output_dir={tmp / 'eval'}",
        ],
        tmp / "eval.log",
        extra_env={"SALT_MINIVLA_TEST_ACTION_LOG": str(action_log)},
    )
    actions = np.array([json.loads(line) for line in action_log.read_text().splitlines()], dtype=np.float32)
    return Session(
        out,
        train_log,
        resume_log,
        json.loads(probe_out.read_text()),
        actions,
        json.loads((tmp / "eval" / "eval_info.json").read_text()),
    )


def _ckpt(session: Session, step: int) -> Path:
    return session.out / "checkpoints" / f"{step:06d}" / "pretrained_model"


def test_lerobot_train_lowers_the_loss_and_writes_checkpoints(session):
    losses = _losses(session.train_log)
    assert sorted(losses) == list(range(1, TRAIN_STEPS + 1))
    first, last = np.mean([losses[s] for s in (1, 2, 3)]), np.mean([losses[s] for s in (10, 11, 12)])
    assert last < first - 0.05, losses
    for step in (TRAIN_STEPS // 2, TRAIN_STEPS):
        files = {p.name for p in _ckpt(session, step).iterdir()}
        assert {
            "model.safetensors",
            "config.json",
            "policy_preprocessor.json",
            "policy_postprocessor.json",
        } <= files


def test_resume_continues_from_the_checkpoint(session):
    losses = _losses(session.resume_log)
    assert sorted(losses) == list(range(TRAIN_STEPS + 1, RESUME_STEPS + 1))
    state = json.loads(
        (
            session.out / "checkpoints" / f"{RESUME_STEPS:06d}" / "training_state" / "training_step.json"
        ).read_text()
    )
    assert state["step"] == RESUME_STEPS
    assert (session.out / "checkpoints" / "last").resolve().name == f"{RESUME_STEPS:06d}"


def test_plugin_discovery_imports_everything_without_errors(session):
    probe = session.probe
    assert not [r for r in probe["plugin_log"] if "Could not import third-party plugin" in r], probe[
        "plugin_log"
    ]
    assert any("Imported third-party plugin: lerobot_policy_salt" in r for r in probe["plugin_log"])
    assert "salt_minivla" in probe["policies"]
    assert {"salt_action_tokenizer", "salt_minivla_prompt"} <= set(probe["steps"])
    ours = {name for name, module in probe["envs"].items() if module.startswith("lerobot_salt.")}
    assert ours, f"no env config registered by lerobot_salt: {probe['envs']}"
    assert probe["parsed_policy"].endswith("configuration_salt_minivla.SaltMinivlaConfig")


@pytest.mark.parametrize("step", [TRAIN_STEPS, RESUME_STEPS])
def test_checkpoint_reloads_identically_in_a_fresh_process(session, step, policy_dataset, tokenizer_dirs):
    """from_pretrained, lerobot-eval's loading path and a GPU-saved pipeline all give this process's actions."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ckpt = _ckpt(session, step)
    policy = SaltMinivlaPolicy.from_pretrained(ckpt)
    pre, post = load_salt_minivla_processors(ckpt, device="cpu")
    ds = LeRobotDataset(
        REPO_ID,
        root=policy_dataset,
        delta_timestamps=resolve_delta_timestamps(
            policy.config, LeRobotDataset(REPO_ID, root=policy_dataset).meta
        ),
    )
    here = post(policy.predict_action_chunk(pre(fixed_batch(ds))))
    probe = session.probe["checkpoints"][str(ckpt)]
    for way in ("from_pretrained", "eval_path", "cuda_string_eval_path", "cuda_string_helper"):
        assert torch.equal(torch.tensor(probe[way]), here), way
    # Statistics survived: the tokenizer's for the action, the dataset's for the rest.
    tok = ActionTokenizer.from_pretrained(tokenizer_dirs["vqvae"])
    for which in ("normalizer", "unnormalizer"):
        stats = probe[which]
        assert stats[ACTION]["q01"] == pytest.approx(tok.stats.q01.tolist(), abs=1e-7)
        assert stats[ACTION]["q99"] == pytest.approx(tok.stats.q99.tolist(), abs=1e-7)
    state_mean = ds.meta.stats["observation.state"]["mean"].tolist()
    assert probe["normalizer"]["observation.state"]["mean"] == pytest.approx(state_mean, rel=1e-6)


def test_lerobot_eval_executes_the_policy_actions(session):
    """The actions lerobot-eval sent to the env equal an in-process replay of the same checkpoint."""
    from lerobot.envs.utils import preprocess_observation

    from tests.policies.fake_env import SquareEnv

    assert session.eval_info["overall"]["n_episodes"] == 2
    ckpt = _ckpt(session, RESUME_STEPS)
    policy = SaltMinivlaPolicy.from_pretrained(ckpt)
    pre, post = load_salt_minivla_processors(ckpt, device="cpu")
    env, replay, succeeded = SquareEnv(), [], []
    for _ in range(2):
        obs, _ = env.reset()
        policy.reset()
        success = False
        for _ in range(env._max_episode_steps):
            batched = {
                "pixels": {"image_0": obs["pixels"]["image_0"][None]},
                "agent_pos": obs["agent_pos"][None],
            }
            batch = {**preprocess_observation(batched), "task": [env.task_description]}
            with torch.inference_mode():
                action = post(policy.select_action(pre(batch)))[0].numpy()
            replay.append(action)
            obs, _, _, _, info = env.step(action)
            success = success or bool(info["is_success"])  # LeRobot's rule: success at any step
        succeeded.append(success)
    assert session.eval_actions.shape == (24, 7)
    np.testing.assert_array_equal(session.eval_actions, np.stack(replay))
    # Success, per episode and as pc_success, is what the replayed rollouts give.
    (entry,) = session.eval_info["per_task"]
    assert [bool(s) for s in entry["metrics"]["successes"]] == succeeded
    expected = 100.0 * sum(succeeded) / len(succeeded)
    assert session.eval_info["overall"]["pc_success"] == pytest.approx(expected)
    assert session.eval_info["per_group"][entry["task_group"]]["pc_success"] == pytest.approx(expected)


@pytest.mark.parametrize("kind", ["bin", "fast", "salt"])
def test_swapping_the_tokenizer_is_one_flag(
    kind, session, policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir, tmp_path
):
    """The session's command with only --policy.action_tokenizer changed trains, saves and acts.

    ``salt``: trained with the alignment loss through the tiny LM, saved as a ``vqvae`` artifact, so the policy
    sees the same type as the session's VQ-VAE (only the weights differ).
    """
    from lerobot.scripts import lerobot_train

    tok_dir = tokenizer_dirs[kind]
    out = tmp_path / "train"
    args = train_args(tok_dir, policy_dataset, vision_dirs, tiny_lm_dir, out, steps=4)
    base = train_args(tokenizer_dirs["vqvae"], policy_dataset, vision_dirs, tiny_lm_dir, out, steps=4)
    assert [a for a in args if a not in base] == [f"--policy.action_tokenizer={tok_dir}"]
    with mock.patch.object(sys, "argv", ["lerobot-train", *args]):
        lerobot_train.main()
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    policy = SaltMinivlaPolicy.from_pretrained(ckpt)
    expected_type = ActionTokenizer.from_pretrained(tok_dir).config.type
    assert policy.action_tokenizer.config.type == expected_type == ("vqvae" if kind == "salt" else kind)
    pre, post = load_salt_minivla_processors(ckpt, device="cpu")
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    meta = LeRobotDataset(REPO_ID, root=policy_dataset).meta
    ds = LeRobotDataset(
        REPO_ID, root=policy_dataset, delta_timestamps=resolve_delta_timestamps(policy.config, meta)
    )
    chunk = policy.predict_action_chunk(pre(fixed_batch(ds)))
    assert chunk.shape == (4, 8, 7) and policy.invalid_chunks == 0
    assert torch.isfinite(post(chunk)).all()
    shutil.rmtree(out)


def test_lerobot_eval_runs_salt_minivla_on_every_simpler_task(session, tmp_path):
    """The session's salt_minivla checkpoint through the real `lerobot-eval` on all four SimplerEnv WidowX
    tasks (shared stand-in assets, 1 episode each, 3 steps): eval JSON with per-task success under both
    rules (SimplerEnv's final step in `sum_rewards`, LeRobot's any step in `successes`)."""
    from tests.envs._lerobot_eval import check_eval_output
    from tests.envs.conftest import SHARED_ASSETS
    from tests.envs.test_simpler_e2e import check_pc_success

    out = tmp_path / "eval_simpler"
    _run(
        [
            str(BIN / "lerobot-eval"),
            f"--policy.path={_ckpt(session, RESUME_STEPS)}",
            "--policy.device=cpu",
            "--env.type=simpler_widowx",
            "--env.task=all",
            "--env.episodes_per_task=1",
            "--env.max_steps=3",
            "--env.observation_height=32",
            "--env.observation_width=32",
            f"--env.asset_dir={SHARED_ASSETS}",
            "--eval.batch_size=1",
            "--eval.n_episodes=1",
            f"--output_dir={out}",
        ],
        tmp_path / "eval_simpler.log",
    )
    info = json.loads((out / "eval_info.json").read_text())
    check_eval_output(info, ["carrot", "eggplant", "spoon", "stack"], episodes=1)
    check_pc_success(info)
