r"""Collect scripted-expert demonstrations in SimplerEnv WidowX as a BridgeV2-schema LeRobotDataset v3.0.

The privileged expert of ``lerobot_salt.envs.simpler_expert`` plays each task through
``SimplerWidowXEnv.step()`` (BridgeV2 actions); only episodes successful on their final step (SimplerEnv's
rule) are kept, the rest are counted. 100 demonstrations per task, perturbed starts, DART noise::

    lerobot-salt-collect-simpler --env.task=all --num_episodes=100 --output_dir=outputs/simpler_demos \
        --env.asset_dir=../shared/assets/maniskill --noise_xyz=0.004 --noise_rot=0.03

The expert's success on the 24 evaluation episodes per task (no dataset; a JSON report)::

    lerobot-salt-collect-simpler --env.task=all --evaluate=true --output_dir=outputs/simpler_expert_eval \
        --env.asset_dir=../shared/assets/maniskill

**Starts.** Carrot, spoon and stack have exactly 24 start configurations in ManiSkill3, all of them
evaluation episodes, so a collected start is a configuration with its objects moved (source >= 5 mm,
uniformly within ``perturb_xy``; turned within ``perturb_yaw``); eggplant draws among its 40 configurations
that are not evaluation episodes (ids 24..63) and is perturbed the same way. Every start is recorded, so an
episode can be replayed exactly (``StartPose`` and ``start_from``).

**Output** (built beside ``output_dir`` and renamed into place when complete): the converted BridgeV2
schema of ``lerobot_salt.data.bridge`` (``observation.images.image_0``, ``observation.state`` (7),
``action`` (7), ``task`` = the SimplerEnv instruction, fps 5, robot ``widowx``). ``action`` is the clean
expert action in BridgeV2's convention, the same values a policy must send to ``SimplerWidowXEnv.step``:
``dxyz`` (m), the rotation ``R(droll, dpitch, dyaw)`` applied about the EE in base-aligned axes, gripper 1
open / 0 closed. Each kept episode ends ``hold_frames`` steps after the expert's retreat (BridgeV2 episodes
end when the task is done; the remaining still steps of the 60/120-step horizon are played, to check the
final-step success, but not stored). Also ``meta/verb_labels.json`` (the instructions' verbs, as
``lerobot-salt-label-verbs`` would find them) and ``meta/simpler_collection.json`` (the summary: per-task
attempts, expert success with 95% Wilson interval, failures by expert phase, throughput, and every episode's
start, seed and length).
"""

import dataclasses
import json
import logging
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from lerobot.configs import parser
from lerobot.utils.utils import init_logging

from lerobot_salt.atomic import atomic_write_json, staged_directory
from lerobot_salt.data.bridge import bridge_features
from lerobot_salt.data.rlds import RLDSLayout
from lerobot_salt.data.schema import ACTION_KEY, FPS, IMAGE_PREFIX, ROBOT_TYPE, STATE_KEY
from lerobot_salt.data.verbs import VerbLabels, normalize_instruction, verb_from_words
from lerobot_salt.envs.simpler import (
    SIMPLER_TASKS,
    SimplerWidowXEnv,
    asset_source,
    resolve_asset_root,
    resolve_tasks,
)
from lerobot_salt.envs.simpler_expert import (
    EVAL_EPISODES,
    ActionNoise,
    EpisodeRecord,
    ScriptedExpert,
    run_episode,
    sample_start,
)
from lerobot_salt.envs.simpler_report import success_rate
from lerobot_salt.scripts import run_cli

logger = logging.getLogger(__name__)

SUMMARY_FILE = "meta/simpler_collection.json"
EVAL_FILE = "simpler_expert_eval.json"
# Reset seeds of collected episodes start here (lerobot-eval's default seeds are 1000 + rollout).
COLLECT_SEED_OFFSET = 100_000


@dataclass
class CollectEnvConfig:
    """The SimplerEnv side: which tasks, and the ``SimplerWidowXEnv`` options."""

    # "all", or comma-separated names among spoon, carrot, stack, eggplant.
    task: str = "all"
    # ManiSkill asset root holding data/ (or that data folder itself); None: $MS_ASSET_DIR, else ~/.maniskill.
    asset_dir: str | None = None
    # Renderer: "auto" (GPU when torch sees CUDA), "cpu" or "gpu".
    render_backend: str = "auto"
    # Stored image size (BridgeV2's converted frames are 256x256) and camera key.
    observation_height: int = 256
    observation_width: int = 256
    image_key: str = "image_0"

    def __post_init__(self) -> None:
        resolve_tasks(self.task)

    @property
    def task_names(self) -> list[str]:
        """The selected tasks."""
        return resolve_tasks(self.task)


@dataclass
class CollectSimplerConfig:
    """Options of ``lerobot-salt-collect-simpler``."""

    env: CollectEnvConfig = field(default_factory=CollectEnvConfig)
    # Successful episodes to keep per task.
    num_episodes: int = 100
    # The dataset folder to create (it must not exist, or be empty); with --evaluate=true, the folder that
    # receives simpler_expert_eval.json.
    output_dir: Path | None = None
    repo_id: str = "local/simpler_demos"
    # Seed of the starts and the action noise (episode j of a task draws from default_rng([seed, task, j])).
    seed: int = 0
    # Start perturbation: objects moved uniformly within +-perturb_xy (m), the source turned within
    # +-perturb_yaw (rad). Carrot/spoon/stack need perturb_xy >= 0.01 (their 24 configurations are the
    # evaluation episodes).
    perturb_xy: float = 0.02
    perturb_yaw: float = 0.3
    # DART-style Gaussian noise (std per step) on the executed action; the clean expert action is recorded.
    noise_xyz: float = 0.0
    noise_rot: float = 0.0
    # Still frames kept after the expert's retreat (the rest of the horizon is played, not stored).
    hold_frames: int = 5
    # Give up on a task after this many attempts (default 2 * num_episodes + 10); stop early with an error
    # when its first `give_up_after` attempts all fail.
    max_attempts: int | None = None
    give_up_after: int = 20
    # Instead of collecting: run the expert on evaluation episodes 0..eval_episodes-1 of each task and write
    # <output_dir>/simpler_expert_eval.json.
    evaluate: bool = False
    eval_episodes: int = EVAL_EPISODES

    def __post_init__(self) -> None:
        if self.output_dir is None:
            raise ValueError("--output_dir is required (a new dataset folder, e.g. outputs/simpler_demos)")
        for name in ("num_episodes", "give_up_after", "eval_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name} must be >= 1, got {getattr(self, name)}")
        for name in ("perturb_xy", "perturb_yaw", "noise_xyz", "noise_rot", "hold_frames"):
            if getattr(self, name) < 0:
                raise ValueError(f"--{name} must be >= 0, got {getattr(self, name)}")
        if self.max_attempts is None:
            self.max_attempts = 2 * self.num_episodes + 10
        if self.max_attempts < self.num_episodes:
            raise ValueError(
                f"--max_attempts={self.max_attempts} is below --num_episodes={self.num_episodes}"
            )


class ExpertFailedError(RuntimeError):
    """The expert did not succeed once on a task."""


def _check_output_dir(path: Path) -> None:
    """Refuse a folder that holds anything (another dataset above all): nothing is ever overwritten."""
    if not path.exists():
        return
    if not path.is_dir():
        raise FileExistsError(f"--output_dir={path} is a file; choose a new folder")
    if (path / "meta" / "info.json").is_file():
        raise FileExistsError(
            f"--output_dir={path} already holds a LeRobot dataset (meta/info.json); refusing to overwrite it: "
            "choose a new folder"
        )
    if any(path.iterdir()):
        raise FileExistsError(f"--output_dir={path} is not empty; choose a new or empty folder")


def _make_env(cfg: CollectEnvConfig, task: str) -> SimplerWidowXEnv:
    return SimplerWidowXEnv(
        task,
        image_key=cfg.image_key,
        observation_height=cfg.observation_height,
        observation_width=cfg.observation_width,
        asset_dir=cfg.asset_dir,
        render_backend=cfg.render_backend,
    )


def dataset_features(cfg: CollectEnvConfig) -> dict[str, dict]:
    """The converted BridgeV2 features (``lerobot_salt.data.bridge.bridge_features``) for one 7-D camera."""
    layout = RLDSLayout(
        root=Path("."),
        name="simpler_widowx",
        shards={},
        features={"steps/observation/state": {"kind": "Tensor", "shape": (7,), "dtype": "float32"}},
        views={cfg.image_key: (cfg.observation_height, cfg.observation_width, 3)},
    )
    return bridge_features(layout, [cfg.image_key], use_videos=False)


def kept_frames(record: EpisodeRecord, hold_frames: int) -> int:
    """How many frames of a successful episode are stored: up to ``hold_frames`` after the retreat."""
    if "hold" not in record.phases:
        return len(record.phases)
    return min(len(record.phases), record.phases.index("hold") + hold_frames)


def _start_json(record: EpisodeRecord) -> dict[str, Any]:
    return asdict(record.start) if record.start is not None else {"config_id": record.episode_id}


def task_verbs(tasks: list[str]) -> dict[str, str]:
    """The main verb of each task's instruction, by the labeller's lookup rule (``put``, ``stack``)."""
    return {t: verb_from_words(normalize_instruction(SIMPLER_TASKS[t].instruction).split()) for t in tasks}


def verb_labels(episode_tasks: list[str]) -> VerbLabels:
    """``meta/verb_labels.json`` of the collected episodes (classes ordered by count, then name)."""
    verbs = task_verbs(sorted(set(episode_tasks)))
    counts = Counter(verbs[t] for t in episode_tasks)
    classes = sorted(counts, key=lambda v: (-counts[v], v))
    return VerbLabels(
        source="spacy_lookup", classes=classes, episodes={i: verbs[t] for i, t in enumerate(episode_tasks)}
    )


def _failure_message(task: str, attempts: int, failures: Counter) -> str:
    where = ", ".join(f"{n} in {phase!r}" for phase, n in failures.most_common())
    return (
        f"the scripted expert never succeeded on task '{task}': {attempts} attempts, {attempts} failures "
        f"(the expert's phase when each episode ended: {where}); no dataset was written. Check the assets "
        f"and the start perturbation (smaller --perturb_xy / --perturb_yaw / --noise_*), or collect the "
        f"other tasks with --env.task"
    )


def evaluate_expert(cfg: CollectSimplerConfig) -> dict[str, Any]:
    """Run the expert on the evaluation episodes of each task; write and return the report."""
    out = Path(cfg.output_dir) / EVAL_FILE
    if (Path(cfg.output_dir) / "meta" / "info.json").is_file():
        raise FileExistsError(f"--output_dir={cfg.output_dir} holds a LeRobot dataset; choose another folder")
    if out.exists():
        raise FileExistsError(f"{out} already exists; choose another --output_dir (nothing is overwritten)")
    start_all = time.perf_counter()
    report: dict[str, Any] = {"tasks": {}, "episodes": []}
    for task in cfg.env.task_names:
        env = _make_env(cfg.env, task)
        expert = ScriptedExpert(env)
        final = anyone = 0
        failures: Counter = Counter()
        t0 = time.perf_counter()
        for episode_id in range(cfg.eval_episodes):
            t1 = time.perf_counter()
            record = run_episode(env, expert, episode_id, record_frames=False)
            final += record.final_success
            anyone += record.any_success
            if not record.final_success:
                failures[record.failure_phase] += 1
            report["episodes"].append(
                {"task": task, "episode_id": episode_id, "final_step_success": record.final_success,
                 "any_step_success": record.any_success, "failure_phase": record.failure_phase,
                 "seconds": round(time.perf_counter() - t1, 2)}
            )  # fmt: skip
            logger.info("%s episode %d: %s", task, episode_id, "success" if record.final_success else "FAIL")
        seconds = time.perf_counter() - t0
        env.close()
        report["tasks"][task] = {
            "final_step": asdict(success_rate(final, cfg.eval_episodes)),
            "any_step": asdict(success_rate(anyone, cfg.eval_episodes)),
            "failures_by_phase": dict(failures),
            "seconds": round(seconds, 1),
            "steps_per_s": round(cfg.eval_episodes * SIMPLER_TASKS[task].max_steps / seconds, 2),
        }
    report |= _provenance(cfg, time.perf_counter() - start_all)
    atomic_write_json(out, report, indent=1)
    logger.info("expert on the evaluation episodes -> %s\n%s", out, format_rates(report))
    return report


def format_rates(report: dict[str, Any]) -> str:
    """One line per task: final-step success with its 95% Wilson interval."""
    lines = []
    for task, r in report["tasks"].items():
        rate = r.get("final_step") or r["success"]
        lines.append(
            f"{task:9s} {rate['successes']:4d}/{rate['episodes']:<4d} {100 * rate['rate']:5.1f}% "
            f"[{100 * rate['ci_low']:.1f}, {100 * rate['ci_high']:.1f}]"
        )
    return "\n".join(lines)


def _provenance(cfg: CollectSimplerConfig, seconds: float) -> dict[str, Any]:
    import importlib.metadata

    return {
        "config": json.loads(json.dumps(dataclasses.asdict(cfg), default=str)),
        "assets": asset_source(resolve_asset_root(cfg.env.asset_dir)),
        "mani_skill_version": importlib.metadata.version("mani-skill"),
        "seconds": round(seconds, 1),
    }


def collect(cfg: CollectSimplerConfig) -> dict[str, Any]:
    """Collect ``num_episodes`` successful episodes per task into ``cfg.output_dir``; return the summary."""
    from lerobot.datasets import LeRobotDataset
    from lerobot.utils.utils import SuppressProgressBars

    from lerobot_salt.data.video import video_backend

    output_dir = Path(cfg.output_dir)
    _check_output_dir(output_dir)
    noise = ActionNoise(cfg.noise_xyz, cfg.noise_rot)
    features = dataset_features(cfg.env)
    image_key = IMAGE_PREFIX + cfg.env.image_key
    summary: dict[str, Any] = {"tasks": {}, "episodes": []}
    episode_tasks: list[str] = []
    start_all = time.perf_counter()
    with staged_directory(output_dir, check=_check_output_dir) as staging, SuppressProgressBars():
        dataset = LeRobotDataset.create(
            repo_id=cfg.repo_id, fps=FPS, features=features, root=staging, robot_type=ROBOT_TYPE,
            use_videos=False, video_backend=video_backend(),
        )  # fmt: skip
        for task in cfg.env.task_names:
            task_index = list(SIMPLER_TASKS).index(task)
            env = _make_env(cfg.env, task)
            expert = ScriptedExpert(env, noise=noise)
            kept = attempts = frames = 0
            failures: Counter = Counter()
            t0 = time.perf_counter()
            while kept < cfg.num_episodes and attempts < cfg.max_attempts:
                rng = np.random.default_rng([cfg.seed, task_index, attempts])
                start = sample_start(env, rng, cfg.perturb_xy, cfg.perturb_yaw)
                seed = COLLECT_SEED_OFFSET + attempts
                record = run_episode(env, expert, start, seed=seed, noise=noise, rng=rng)
                attempts += 1
                if not record.final_success:
                    failures[record.failure_phase] += 1
                    if kept == 0 and attempts >= cfg.give_up_after:
                        raise ExpertFailedError(_failure_message(task, attempts, failures))
                    continue
                n = kept_frames(record, cfg.hold_frames)
                for i in range(n):
                    dataset.add_frame(
                        {STATE_KEY: record.states[i], ACTION_KEY: record.actions[i],
                         image_key: record.images[i], "task": env.task_description}
                    )  # fmt: skip
                dataset.save_episode()
                summary["episodes"].append(
                    {"episode_index": len(episode_tasks), "task": task, "attempt": attempts - 1, "seed": seed,
                     "start": _start_json(record), "frames": n, "played_steps": len(record.phases),
                     "first_success_step": record.success_per_step.index(True)}
                )  # fmt: skip
                episode_tasks.append(task)
                kept += 1
                frames += n
                logger.info("%s: kept %d/%d (%d attempts)", task, kept, cfg.num_episodes, attempts)
            seconds = time.perf_counter() - t0
            env.close()
            if kept == 0:
                raise ExpertFailedError(_failure_message(task, attempts, failures))
            if kept < cfg.num_episodes:
                logger.warning(
                    "%s: only %d of %d episodes after %d attempts (--max_attempts)",
                    task, kept, cfg.num_episodes, attempts,
                )  # fmt: skip
            summary["tasks"][task] = {
                "attempts": attempts,
                "kept": kept,
                "success": asdict(success_rate(kept, attempts)),
                "failures_by_phase": dict(failures),
                "frames": frames,
                "seconds": round(seconds, 1),
                "attempts_per_min": round(60 * attempts / seconds, 2),
                "kept_per_min": round(60 * kept / seconds, 2),
            }
        dataset.finalize()
        verb_labels(episode_tasks).save(staging)
        summary |= _provenance(cfg, time.perf_counter() - start_all)
        atomic_write_json(staging / SUMMARY_FILE, summary, indent=1)
    logger.info(
        "%d episodes (%d frames) in %.0f s -> %s\n%s",
        len(episode_tasks), sum(e["frames"] for e in summary["episodes"]), summary["seconds"], output_dir,
        format_rates(summary),
    )  # fmt: skip
    return summary


@parser.wrap()
def collect_simpler(cfg: CollectSimplerConfig) -> dict[str, Any]:
    """Collect demonstrations, or with ``--evaluate=true`` measure the expert on the evaluation episodes."""
    return evaluate_expert(cfg) if cfg.evaluate else collect(cfg)


def main() -> None:
    """Console entry point ``lerobot-salt-collect-simpler``."""
    init_logging()
    run_cli(collect_simpler)


if __name__ == "__main__":
    main()
