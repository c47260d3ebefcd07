"""The ``salt_synthetic`` closed-loop env: exact replay of the dataset, the expert and its siblings, the
success protocol, lerobot-eval end to end with a tiny salt_minivla, the report, bad input."""

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from PIL import Image

from lerobot_salt.data.synthetic import (
    ACTION_KEY,
    EVAL_SEED,
    IMAGE_KEY,
    STATE_KEY,
    VERB_CLASSES,
    SyntheticConfig,
    episode_rng,
    make_dataset,
    plan_episode,
)
from lerobot_salt.data.verbs import VerbLabels
from lerobot_salt.envs.synthetic.env import (
    ENV_VERBS,
    SaltSyntheticEnvConfig,
    SyntheticEnv,
    check_policy_features,
    load_instructions,
    resolve_verbs,
)
from lerobot_salt.envs.synthetic.episodes import HORIZON, siblings
from lerobot_salt.envs.synthetic.expert import measure
from lerobot_salt.envs.synthetic.report import (
    ClosedLoopReportConfig,
    closed_loop_report,
    read_episode_log,
    summarize_closed_loop,
)
from lerobot_salt.envs.synthetic.success import CHECKS, judge
from lerobot_salt.envs.synthetic.world import World, run_actions

ROOT = Path(__file__).resolve().parents[2]


def _rollout(env: SyntheticEnv, actions, episode_id: int):
    """Observations (frames 0..T), rewards and infos of one episode played open loop."""
    obs, _ = env.reset(options={"episode_id": episode_id})
    states, images, rewards, infos = [obs["agent_pos"]], [obs["pixels"]["image_0"]], [], []
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        assert not terminated
        states.append(obs["agent_pos"])
        images.append(obs["pixels"]["image_0"])
        rewards.append(reward)
        infos.append(info)
    return np.array(states), np.array(images), rewards, infos


# ------------------------------------------------------------------------------------------ exact replay


def test_expert_in_the_env_reproduces_the_written_dataset(tmp_path):
    """Every verb: the env playing episode i of seed s with its expert shows exactly dataset episode i."""
    cfg = SyntheticConfig(num_episodes=36, seed=3, image_size=32, num_workers=0, min_episodes_per_verb=2)
    root = make_dataset(cfg, tmp_path / "ds")
    table = pq.read_table(next((root / "data").glob("chunk-*/file-*.parquet"))).to_pydict()
    tasks = pq.read_table(root / "meta" / "tasks.parquet").to_pandas()
    task_of = {int(i): t for t, i in zip(tasks.index, tasks["task_index"], strict=True)}
    labels = VerbLabels.load(root).episodes
    assert set(labels.values()) == set(VERB_CLASSES)
    ep_col = np.array(table["episode_index"])
    for i, verb in labels.items():
        rows = np.flatnonzero(ep_col == i)
        state = np.array([table[STATE_KEY][r] for r in rows], dtype=np.float32)
        action = np.array([table[ACTION_KEY][r] for r in rows], dtype=np.float32)
        frames = np.stack([np.asarray(Image.open(io.BytesIO(table[IMAGE_KEY][r]["bytes"]))) for r in rows])
        env = SyntheticEnv(verb, eval_seed=cfg.seed, image_size=32)
        obs, _ = env.reset(options={"episode_id": i})
        assert env.task_description == task_of[table["task_index"][rows[0]]]
        expert = env.expert_actions()
        np.testing.assert_array_equal(expert[: len(rows)].astype(np.float32), action)
        states, images, _, _ = _rollout(env, expert, i)
        np.testing.assert_array_equal(states[: len(rows)], state, err_msg=f"episode {i} ({verb}) states")
        np.testing.assert_array_equal(images[: len(rows)], frames, err_msg=f"episode {i} ({verb}) frames")


def test_world_is_the_generators_and_deterministic():
    plan = plan_episode(episode_rng(0, 5), "put")
    a = run_actions(plan["scene"], plan["start"], plan[ACTION_KEY], plan["gripper_noise"]).traj.arrays()
    b = run_actions(plan["scene"], plan["start"], plan[ACTION_KEY], plan["gripper_noise"]).traj.arrays()
    for key in ("ee", "grip", "obj", "held"):
        np.testing.assert_array_equal(a[key], b[key])
    # The EE integrates the actions: pose t = start + sum of deltas (z stays above the table).
    np.testing.assert_allclose(
        a["ee"][1:], plan["start"] + np.cumsum(plan[ACTION_KEY][:, :6], axis=0), atol=1e-6
    )


# ------------------------------------------------------------------------------------------- physics


def _put_scene():
    return plan_episode(episode_rng(0, 2), "put")["scene"]


def test_grasp_needs_the_fingers_at_the_object_and_closing():
    sc = _put_scene()
    above = np.array([*sc["o"], sc["grasp_z"], 0.0, 0.0, 0.0])
    w = World(sc, above)
    w.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))  # open: nothing held
    assert not w.held
    w.step(np.array([0, 0, 0, 0, 0, 0, 0.0]))  # close at the object: held, fingers stall at its width
    assert w.held
    for _ in range(3):
        w.step(np.array([0, 0, 0, 0, 0, 0, 0.0]))
    assert w.g == pytest.approx(sc["width"])
    w.step(np.array([0.05, 0, 0.05, 0, 0, 0, 0.0]))  # carried along
    np.testing.assert_allclose(w.obj[:2], sc["o"] + [0.05, 0], atol=1e-9)
    assert w.obj[2] > 0.5 * sc["height"] + 0.04
    w.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))  # released: falls onto the table
    assert not w.held and w.obj[2] == pytest.approx(0.5 * sc["height"])
    # Closing 3 cm away grasps nothing; the fingers close fully.
    w2 = World(sc, above + [0.03, 0, 0, 0, 0, 0])
    for _ in range(3):
        w2.step(np.array([0, 0, 0, 0, 0, 0, 0.0]))
    assert not w2.held and w2.g == 0.0


def test_side_push_moves_the_object_along_the_motion_and_top_contact_drags_it():
    sc = _put_scene()
    low = 0.4 * sc["height"]
    w = World(sc, np.array([sc["o"][0] - sc["radius"] - 0.02, sc["o"][1], low, 0, 0, 0]))
    for _ in range(5):
        w.step(np.array([0.01, 0, 0, 0, 0, 0, 1.0]))
    assert w.traj.contact.count("push") >= 3
    assert w.obj[0] == pytest.approx(w.ee[0] + sc["radius"] + 0.006, abs=1e-9)  # just touching, ahead of it
    assert w.obj[1] == pytest.approx(sc["o"][1], abs=1e-9)
    # Fingers resting on the top (come to rest first), then moving: friction drags it.
    top = World(sc, np.array([*sc["o"], sc["height"] + 0.005, 0, 0, 0]))
    top.step(np.zeros(6).tolist() + [1.0])
    top.step(np.array([0.0, 0.03, 0, 0, 0, 0, 1.0]))
    np.testing.assert_allclose(top.obj[:2], sc["o"] + [0, 0.03], atol=1e-9)
    # A fast pass over the top that never comes to rest does not drag it.
    fly = World(sc, np.array([sc["o"][0] - 0.03, sc["o"][1], sc["height"] + 0.005, 0, 0, 0]))
    fly.step(np.array([0.06, 0, 0, 0, 0, 0, 1.0]))
    np.testing.assert_allclose(fly.obj[:2], sc["o"], atol=1e-12)


def test_ee_stays_in_the_workspace():
    sc = _put_scene()
    w = World(sc, np.array([0.3, 0, 0.1, 0, 0, 0]))
    w.step(np.array([5.0, -5.0, -5.0, 0, 0, 0, 1.0]))
    assert w.ee[0] == 0.65 and w.ee[1] == -0.40 and w.ee[2] == 0.003


# --------------------------------------------------------------------------------- expert and siblings


@pytest.fixture(scope="module")
def measured():
    return measure(list(ENV_VERBS), episodes=12)


def test_every_verb_has_checks_and_the_expert_succeeds(measured):
    assert set(CHECKS) == set(VERB_CLASSES) == set(ENV_VERBS)
    for verb, r in measured.items():
        assert r["expert"]["success"] >= 11 / 12, (verb, r["expert"])


def test_motion_only_siblings_fail_each_others_checks(measured):
    pairs = [(v, s) for v in ENV_VERBS for s in siblings(v)]
    assert len(pairs) == 6 * 5 + 2 + 2
    for verb, sib in pairs:
        r = measured[verb][f"sibling:{sib}"]
        assert r["success"] <= 1 / 12, (verb, sib, r)
        assert any(name.startswith("manner:") for name in r["failed"]), (verb, sib, r)


def test_one_trajectory_passes_at_most_one_verb_of_its_group():
    """The checks of a motion-only group exclude each other: ignoring the verb cannot beat 1 / group size."""
    from lerobot_salt.data.synthetic import MOTION_ONLY_GROUPS

    total = 0
    for group in MOTION_ONLY_GROUPS.values():
        for k in range(4):
            for script in group:
                plan = plan_episode(episode_rng(EVAL_SEED, k), script)
                world = run_actions(plan["scene"], plan["start"], plan[ACTION_KEY])
                passed = [v for v in group if judge(v, world.traj, plan["scene"])["success"]]
                assert passed in ([], [script]), (k, script, passed)  # [] : the expert's rare own failure
                total += len(passed)
    assert total >= 38  # of 40 expert runs


def test_zero_and_random_policies_fail(measured):
    for verb, r in measured.items():
        assert r["zero"]["success"] == 0.0, verb
        assert r["random"]["success"] <= 1 / 12, verb


def test_noise_sweep_degrades_the_expert():
    from lerobot_salt.envs.synthetic.expert import noise_sweep

    sweep = noise_sweep(["put", "push"], episodes=6, sigmas=[0.0, 0.01])
    assert sweep["put"][0.0] == sweep["push"][0.0] == 1.0
    assert sweep["put"][0.01] <= 0.5 and sweep["push"][0.01] <= 0.5  # 1 cm per step: lost within a few steps


def test_success_is_judged_on_the_final_step_only():
    env = SyntheticEnv("flip")
    env.reset(options={"episode_id": 4})
    expert = env.expert_actions()
    assert expert.shape == (HORIZON, 7)
    _, _, rewards, infos = _rollout(env, expert, 4)
    assert [i["is_success"] for i in infos] == [False] * (HORIZON - 1) + [True]
    assert rewards == [0.0] * (HORIZON - 1) + [1.0]
    assert infos[-1]["outcome_success"] and infos[-1]["manner_success"] and infos[-1]["failed"] == []
    _, _, rewards, infos = _rollout(env, np.zeros((HORIZON, 7)), 4)
    assert sum(rewards) == 0.0 and not infos[-1]["is_success"]
    assert "outcome:upside_down" in infos[-1]["failed"] and "manner:grasped" in infos[-1]["failed"]


def test_a_sibling_expert_fails_on_manner_with_the_right_outcome():
    """``move``'s script in ``put``'s scene puts the object on the goal, but not the way ``put`` does."""
    plan = plan_episode(episode_rng(EVAL_SEED, 0), "put", script_verb="move")
    world = run_actions(plan["scene"], plan["start"], plan[ACTION_KEY])
    verdict = judge("put", world.traj, plan["scene"])
    assert verdict["outcome"] and not verdict["manner"] and not verdict["success"]
    assert "manner:high_carry" in verdict["failed"]


def test_schedule_and_eval_seed():
    env = SyntheticEnv("push", episodes=3, env_index=1, num_envs=2)
    ids = [env.reset(seed=100 + k)[1]["episode_id"] for k in range(3)]
    assert ids == [1, 0, 2]  # rollouts 1, 3, 5 of the vector env cycle through ids 0..2
    a = SyntheticEnv("push")
    a.reset(options={"episode_id": 7})
    plan = plan_episode(episode_rng(EVAL_SEED, 7), "push")
    assert a.task_description == plan["task"]
    np.testing.assert_array_equal(a.world.ee, plan["start"])


# ------------------------------------------------------------------------------------------- bad input


def test_bad_actions_name_the_step():
    env = SyntheticEnv("put")
    assert env.render().shape == (256, 256, 3)  # before any reset: a black frame, no crash
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros(7))
    env.reset(options={"episode_id": 0})
    env.step(np.zeros(7))
    with pytest.raises(ValueError, match=r"verb 'put' episode 0 step 1: action must have shape \(7,\)"):
        env.step(np.zeros(6))
    with pytest.raises(ValueError, match=r"episode 0 step 1: action has non-finite values at dims \[2\]"):
        env.step(np.array([0, 0, np.nan, 0, 0, 0, 1.0]))
    for _ in range(HORIZON - 1):
        env.step(np.zeros(7))
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(7))


def test_unknown_verbs_suggest_the_closest():
    with pytest.raises(ValueError, match="Unknown verb 'pusj' in --env.verbs.*Did you mean 'push'"):
        SaltSyntheticEnvConfig(verbs=["put", "pusj"])
    with pytest.raises(ValueError, match="names a verb twice"):
        resolve_verbs(["put", "put"])
    assert resolve_verbs(["pick_up", "flip"]) == ["pick up", "flip"]
    assert SaltSyntheticEnvConfig().verbs == list(ENV_VERBS)


def test_instruction_templates_file(tmp_path):
    path = tmp_path / "paraphrases.json"
    path.write_text(json.dumps({"push": ["shove the {obj} until it reaches the {loc}"]}))
    env = SyntheticEnv("push", instructions=load_instructions(path, ["push"]))
    env.reset(options={"episode_id": 2})
    sc = plan_episode(episode_rng(EVAL_SEED, 2), "push")["scene"]
    assert env.task_description == f"shove the {sc['obj']} until it reaches the {sc['loc']}"
    with pytest.raises(ValueError, match=r"no templates for \['put'\]"):
        load_instructions(path, ["push", "put"])
    path.write_text(json.dumps({"psh": ["x"]}))
    with pytest.raises(ValueError, match="unknown verb 'psh'.*Did you mean 'push'"):
        load_instructions(path, ["push"])
    path.write_text(json.dumps({"push": ["push the {thing}"]}))
    with pytest.raises(ValueError, match=r"uses slots \['thing'\]"):
        SaltSyntheticEnvConfig(verbs=["push"], instructions=str(path))


def test_a_policy_with_other_cameras_is_refused_at_startup():
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.envs.factory import make_env_pre_post_processors
    from lerobot.policies.act.configuration_act import ACTConfig

    def policy(*keys):
        return ACTConfig(
            input_features={**{k: PolicyFeature(FeatureType.VISUAL, (3, 64, 64)) for k in keys},
                            "observation.state": PolicyFeature(FeatureType.STATE, (7,))},
            output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))}, device="cpu",
        )  # fmt: skip

    env_cfg = SaltSyntheticEnvConfig(verbs=["put"])
    make_env_pre_post_processors(env_cfg, policy("observation.images.image_0"))  # matches: no error
    with pytest.raises(
        ValueError, match=r"expects camera inputs \['observation.images.wrist'\].*--rename_map"
    ):
        make_env_pre_post_processors(env_cfg, policy("observation.images.wrist"))
    # LeRobot's own make_policy check lets this one through (the env's cameras are a subset of its inputs).
    with pytest.raises(ValueError, match=r"missing \['observation.images.wrist'\].*has 1 camera"):
        make_env_pre_post_processors(
            env_cfg, policy("observation.images.image_0", "observation.images.wrist")
        )
    check_policy_features(
        policy("observation.images.wrist"), ["observation.images.image_0"],
        {"observation.images.image_0": "observation.images.wrist"},
    )  # fmt: skip


def test_an_existing_episode_log_is_refused(tmp_path):
    log = tmp_path / "episodes.jsonl"
    log.write_text('{"verb": "put"}\n')
    with pytest.raises(FileExistsError, match="already holds episodes"):
        SaltSyntheticEnvConfig(verbs=["put"], episode_log=str(log)).create_envs(1)


def test_report_checks_the_log_against_eval_info(tmp_path):
    log = tmp_path / "episodes.jsonl"
    env = SyntheticEnv("turn", episode_log=str(log))
    for k in range(3):  # the expert twice, then a zero policy
        env.reset()
        actions = env.expert_actions() if k < 2 else np.zeros((HORIZON, 7))
        for a in actions:
            env.step(a)
    records = read_episode_log(log)
    assert [r["success"] for r in records] == [True, True, False]
    info = {"per_task": [{"task_group": "turn", "metrics": {"successes": [True, True, False]}}],
            "overall": {"pc_success": 100 * 2 / 3}}  # fmt: skip
    report = summarize_closed_loop(info, records)
    turn = report["verbs"]["turn"]
    assert turn["success"]["successes"] == 2 and turn["episodes"] == 3
    assert turn["failures"] == {"outcome_only": 0, "manner_only": 0, "both": 1}
    assert report["groups"]["reorient"]["episodes"] == 3
    # lerobot-eval drops a last batch's surplus rollouts (n_episodes not a multiple of the batch): so does the report.
    short = {"per_task": [{"task_group": "turn", "metrics": {"successes": [True, True]}}]}
    assert summarize_closed_loop(short, records)["overall"]["success"]["episodes"] == 2
    info["per_task"][0]["metrics"]["successes"][1] = False
    with pytest.raises(ValueError, match="rollout 1: eval_info success False but the episode log says True"):
        summarize_closed_loop(info, records)
    with pytest.raises(ValueError, match="appears twice"):
        summarize_closed_loop(info, [*records, records[0]])


# -------------------------------------------------------------------------------- lerobot-eval end to end


def test_lerobot_eval_policy_counts_the_final_verdict(tmp_path):
    """LeRobot's own eval_policy on the env: the expert on even rollouts, zeros on odd ones."""
    import torch
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.processor import PolicyProcessorPipeline
    from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action
    from lerobot.scripts.lerobot_eval import eval_policy

    log = tmp_path / "episodes.jsonl"
    env_cfg = SaltSyntheticEnvConfig(verbs=["slide"], image_size=32, render_size=32, episode_log=str(log))
    vec = env_cfg.create_envs(n_envs=2)["slide"][0]

    class ScriptedPolicy(ACTPolicy):
        def reset(self):
            self.t, self.plans = 0, None

        def select_action(self, batch):
            if self.plans is None:  # the envs were reset after the policy
                self.plans = [e.expert_actions() if e._episode["rollout"] % 2 == 0 else np.zeros((HORIZON, 7))
                              for e in vec.envs]  # fmt: skip
            self.t += 1
            return torch.tensor(np.stack([p[self.t - 1] for p in self.plans]), dtype=torch.float32)

    features = {"observation.environment_state": PolicyFeature(FeatureType.ENV, (7,))}  # never read
    policy = ScriptedPolicy(ACTConfig(input_features=features, device="cpu", dim_model=8, n_heads=1,
        dim_feedforward=8, n_encoder_layers=1, n_decoder_layers=1, use_vae=False, chunk_size=1, n_action_steps=1,
        output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))}))  # fmt: skip
    identity = PolicyProcessorPipeline(steps=[])
    actions = PolicyProcessorPipeline(
        steps=[], to_transition=policy_action_to_transition, to_output=transition_to_policy_action
    )
    info = eval_policy(vec, policy, identity, identity, identity, actions, n_episodes=4, start_seed=1000)
    assert [e["success"] for e in info["per_episode"]] == [True, False, True, False]
    assert info["aggregated"]["pc_success"] == 50.0
    records = sorted(read_episode_log(log), key=lambda r: r["rollout"])
    assert [(r["rollout"], r["episode_id"], r["seed"], r["success"]) for r in records] == [
        (0, 0, 1000, True), (1, 1, 1001, False), (2, 2, 1002, True), (3, 3, 1003, False)
    ]  # fmt: skip
    vec.close()


def _tiny_salt_minivla(tmp: Path, tiny_lm_dir: Path) -> Path:
    """A tiny salt_minivla checkpoint (untrained, Bin tokenizer) on 32x32 images, as lerobot-train saves it."""
    import draccus

    from lerobot_salt.tokenizers.training import TrainTokenizerConfig, run
    from tests.policies.conftest import build_policy_dataset, build_vision_towers, make_tiny_policy

    data = build_policy_dataset(tmp / "data")
    vision = build_vision_towers(tmp / "vision")
    args = ["--dataset.repo_id=local/salt_minivla_tiny", f"--dataset.root={data}", f"--output_dir={tmp / 'bin'}",
            "--tokenizer.type=bin", "--log_freq=1000", "--eval_freq=0", "--save_freq=0"]  # fmt: skip
    run(draccus.parse(TrainTokenizerConfig, args=args))
    policy, pre, post, _ = make_tiny_policy(
        "bin", data, {"bin": tmp / "bin" / "tokenizer"}, vision, tiny_lm_dir
    )
    ckpt = tmp / "ckpt"
    for part in (policy, pre, post):
        part.save_pretrained(ckpt)
    return ckpt


@pytest.mark.slow
def test_lerobot_eval_end_to_end_with_salt_minivla(tmp_path, tiny_lm_dir):
    ckpt = _tiny_salt_minivla(tmp_path, tiny_lm_dir)
    out = tmp_path / "eval"
    cmd = [
        sys.executable, "-m", "lerobot.scripts.lerobot_eval", f"--policy.path={ckpt}", "--policy.device=cpu",
        "--env.type=salt_synthetic", "--env.verbs=[push,pick_up]", "--env.image_size=32", "--env.render_size=64",
        "--eval.n_episodes=2", "--eval.batch_size=2",
        f"--output_dir={out}",
    ]  # fmt: skip
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
    env.update(HF_HUB_OFFLINE="1", OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    run = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-4000:]
    info = json.loads((out / "eval_info.json").read_text())
    records = read_episode_log(out / "episodes.jsonl")  # the default log: <--output_dir>/episodes.jsonl
    assert sorted(info["per_group"]) == ["pick up", "push"]
    assert sorted((r["verb"], r["rollout"]) for r in records) == [("pick up", 0), ("pick up", 1), ("push", 0),
                                                                    ("push", 1)]  # fmt: skip
    assert all(r["steps"] == HORIZON for r in records)
    mean = 100 * np.mean([r["success"] for r in records])
    assert info["overall"]["pc_success"] == pytest.approx(mean)
    for group in info["per_group"].values():
        assert len(group["video_paths"]) == 2 and all(os.path.getsize(p) > 1000 for p in group["video_paths"])
    report = closed_loop_report(ClosedLoopReportConfig(eval_dir=out))
    assert report["overall"]["episodes"] == 4
    assert 100 * report["overall"]["success"]["rate"] == pytest.approx(info["overall"]["pc_success"])
    assert (out / "closed_loop_report.json").is_file() and (out / "closed_loop_success.png").is_file()
