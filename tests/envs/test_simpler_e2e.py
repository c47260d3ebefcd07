"""``lerobot-eval --env.type=simpler_widowx`` end to end with a LeRobot built-in policy (tiny ACT).

Any policy whose inputs are ``observation.images.image_0`` (3, 256, 256) and ``observation.state`` (7,) and
whose output is ``action`` (7,) evaluates the same way; the salt_minivla e2e is the same call with its
checkpoint.
"""

import numpy as np
import pytest
import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.act.configuration_act import ACTConfig
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.policies.factory import make_pre_post_processors

from lerobot_salt.scripts.simpler_report import SimplerReportConfig, simpler_report
from tests.envs._lerobot_eval import check_eval_output, run_lerobot_eval
from tests.envs.conftest import SHARED_ASSETS


def check_pc_success(info: dict) -> None:
    """Every ``pc_success`` of an eval_info.json (per group and overall) is 100 x the mean of the per-episode
    ``successes`` it reports, and each group holds as many successes as episodes."""
    by_group: dict[str, list[bool]] = {}
    for entry in info["per_task"]:
        by_group.setdefault(entry["task_group"], []).extend(entry["metrics"]["successes"])
    assert sorted(by_group) == sorted(info["per_group"])
    for group, successes in by_group.items():
        assert len(successes) == info["per_group"][group]["n_episodes"]
        assert info["per_group"][group]["pc_success"] == pytest.approx(100.0 * np.mean(successes)), group
    every = [s for successes in by_group.values() for s in successes]
    assert info["overall"]["pc_success"] == pytest.approx(100.0 * np.mean(every))


def save_tiny_act(path) -> None:
    """A randomly initialised 1-layer ACT (ResNet-18 from scratch) with its processors, as lerobot-train saves."""
    cfg = ACTConfig(
        input_features={
            "observation.images.image_0": PolicyFeature(FeatureType.VISUAL, (3, 256, 256)),
            "observation.state": PolicyFeature(FeatureType.STATE, (7,)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))},
        chunk_size=5,
        n_action_steps=5,
        dim_model=32,
        n_heads=2,
        dim_feedforward=64,
        n_encoder_layers=1,
        n_decoder_layers=1,
        use_vae=False,
        pretrained_backbone_weights=None,
        device="cpu",
        push_to_hub=False,
    )
    torch.manual_seed(0)
    stats = {
        "observation.state": {"mean": torch.zeros(7), "std": torch.ones(7)},
        "action": {"mean": torch.zeros(7), "std": torch.full((7,), 0.01)},
        "observation.images.image_0": {
            "mean": torch.full((3, 1, 1), 0.5),
            "std": torch.full((3, 1, 1), 0.25),
        },
    }
    preprocessor, postprocessor = make_pre_post_processors(cfg, dataset_stats=stats)
    ACTPolicy(cfg).save_pretrained(path)
    preprocessor.save_pretrained(path)
    postprocessor.save_pretrained(path)


@pytest.mark.slow
@pytest.mark.sim
def test_lerobot_eval_runs_all_four_tasks(tmp_path):
    save_tiny_act(tmp_path / "act")
    out = tmp_path / "eval"
    tasks = ["spoon", "carrot", "stack", "eggplant"]
    info = run_lerobot_eval(tmp_path / "act", out, task="all")
    check_eval_output(info, tasks, episodes=2)
    check_pc_success(info)
    report = simpler_report(
        SimplerReportConfig(
            eval_dir=out, task="all", episodes_per_task=2, max_steps=5, asset_dir=str(SHARED_ASSETS)
        )
    )
    assert list(report["tasks"]) == tasks and report["mean"]["final_step"]["episodes"] == 8
    # The report counts successes rollout by rollout: its any-step rate is LeRobot's pc_success, per task.
    for task in tasks:
        any_step = report["tasks"][task]["any_step"]
        assert any_step["episodes"] == 2
        assert 100.0 * any_step["rate"] == pytest.approx(info["per_group"][task]["pc_success"]), task
    assert [(e["episode_id"], e["seed"], e["steps"]) for e in report["episodes"][:2]] == [
        (0, 1000, 5),
        (1, 1001, 5),
    ]
    assert (out / "simpler_report.json").is_file() and (out / "simpler_success.png").is_file()
