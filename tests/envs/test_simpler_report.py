"""The SimplerEnv report built from lerobot-eval's eval_info.json (no simulator)."""

import json

import pytest
from scipy.stats import binomtest

from lerobot_salt.envs.simpler import resolve_asset_root
from lerobot_salt.envs.simpler_report import (
    SimplerProtocol,
    format_table,
    summarize_eval_info,
    wilson_interval,
)
from lerobot_salt.scripts.simpler_report import SimplerReportConfig, simpler_report
from tests.envs.conftest import SHARED_ASSETS


def eval_info(per_task: dict[str, tuple[list[bool], list[float]]]) -> dict:
    """The shape lerobot-eval 0.6.1 writes (eval_policy_all's return value)."""
    return {
        "per_task": [
            {
                "task_group": task,
                "task_id": 0,
                "metrics": {"successes": anys, "sum_rewards": finals, "max_rewards": finals},
            }
            for task, (anys, finals) in per_task.items()
        ],
        "overall": {"eval_s": 12.5},
    }


@pytest.mark.parametrize(("k", "n"), [(0, 24), (3, 24), (12, 24), (24, 24), (17, 72), (1, 1)])
def test_wilson_interval_matches_scipy(k, n):
    expected = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert wilson_interval(k, n) == pytest.approx((expected.low, expected.high), abs=1e-12)


def test_wilson_interval_edges():
    assert wilson_interval(0, 0) == (0.0, 1.0)
    assert all(wilson_interval(0, n)[0] == 0.0 and wilson_interval(n, n)[1] == 1.0 for n in range(1, 200))
    assert wilson_interval(0, 24)[1] == pytest.approx(1.959963984540054**2 / (24 + 1.959963984540054**2))
    with pytest.raises(ValueError, match="5 of 4"):
        wilson_interval(5, 4)


def test_summary_records_both_rules_ids_and_seeds():
    anys = [True, True, False, True, False, False]  # 3 repeats x 2 episode ids
    finals = [1.0, 0.0, 0.0, 1.0, 0.0, 0.0]
    info = eval_info({"carrot": (anys, finals), "stack": ([False] * 6, [0.0] * 6)})
    report = summarize_eval_info(
        info, SimplerProtocol(["carrot", "stack"], 2, None, 1000), resolve_asset_root(SHARED_ASSETS)
    )
    carrot = report["tasks"]["carrot"]
    assert carrot["final_step"]["successes"] == 2 and carrot["any_step"]["successes"] == 3
    assert carrot["final_step"]["rate"] == pytest.approx(1 / 3)
    assert (carrot["final_step"]["ci_low"], carrot["final_step"]["ci_high"]) == pytest.approx(
        wilson_interval(2, 6)
    )
    assert report["mean"]["final_step"]["rate"] == pytest.approx((1 / 3 + 0) / 2)
    assert report["mean"]["any_step"]["successes"] == 3 and report["mean"]["any_step"]["episodes"] == 12
    records = [r for r in report["episodes"] if r["task"] == "carrot"]
    assert [(r["episode_id"], r["repeat"], r["seed"]) for r in records] == [
        (0, 0, 1000), (1, 0, 1001), (0, 1, 1002), (1, 1, 1003), (0, 2, 1004), (1, 2, 1005)
    ]  # fmt: skip
    assert [r["final_step_success"] for r in records] == [True, False, False, True, False, False]
    assert {r["steps"] for r in report["episodes"]} == {60}
    assert report["asset_source"]["kind"] == "stand-in" and "NOT comparable" in report["note"]
    assert report["mani_skill_version"] == "3.0.1" and report["warnings"] == []
    table = format_table(report)
    assert "carrot" in table and " 33.3% [" in table and "NOT comparable" in table


def test_summary_warns_on_uneven_coverage_and_rejects_foreign_json():
    report = summarize_eval_info(
        eval_info({"eggplant": ([False] * 5, [0.0] * 5)}), SimplerProtocol(["eggplant"], 2, None, None), None
    )
    assert "not a multiple" in report["warnings"][0] and report["episodes"][4]["seed"] is None
    assert report["episodes"][0]["steps"] == 120
    with pytest.raises(ValueError, match="rollout 1: sum_reward 0.7"):
        summarize_eval_info(
            eval_info({"carrot": ([True, True], [1.0, 0.7])}), SimplerProtocol(["carrot"]), None
        )
    with pytest.raises(ValueError, match="rollout 0: sum_reward 1.0 with success False"):
        summarize_eval_info(eval_info({"carrot": ([False], [1.0])}), SimplerProtocol(["carrot"]), None)
    with pytest.raises(ValueError, match=r"tasks \['carrot'\] but the protocol lists \['carrot', 'spoon'\]"):
        summarize_eval_info(
            eval_info({"carrot": ([False], [0.0])}), SimplerProtocol(["spoon", "carrot"]), None
        )


@pytest.mark.parametrize("finals", [[1.0, 0.0], [0.0, 0.0], [1.0, 1.0]])  # no success / all: degenerate CIs
def test_report_cli_writes_json_and_png(tmp_path, finals):
    info = eval_info({"spoon": ([bool(f) for f in finals], finals)})
    (tmp_path / "eval_info.json").write_text(json.dumps(info))
    cfg = SimplerReportConfig(
        eval_dir=tmp_path, task="spoon", episodes_per_task=2, max_steps=5, asset_dir=str(SHARED_ASSETS)
    )
    report = simpler_report(cfg)
    assert json.loads((tmp_path / "simpler_report.json").read_text()) == json.loads(json.dumps(report))
    assert (tmp_path / "simpler_success.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert report["episodes"][1] == {
        "task": "spoon", "rollout": 1, "episode_id": 1, "repeat": 0, "seed": 1001, "steps": 5,
        "final_step_success": bool(finals[1]), "any_step_success": bool(finals[1]),
    }  # fmt: skip
    with pytest.raises(FileNotFoundError, match="--output_dir as --eval_dir"):
        simpler_report(SimplerReportConfig(eval_dir=tmp_path / "nowhere"))
