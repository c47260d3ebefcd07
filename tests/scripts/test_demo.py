"""The demo pipeline on a tiny config: every stage runs in order, writes real outputs, and is skipped on rerun."""

import dataclasses
import hashlib
import json
import math
import sys
from collections import Counter
from pathlib import Path

import pytest

from lerobot_salt.analysis.probes import ProbeConfig
from lerobot_salt.data.reading import split_episodes
from lerobot_salt.data.synthetic import EVAL_SEED
from lerobot_salt.data.verbs import VerbLabels
from lerobot_salt.envs.simpler_report import wilson_interval
from lerobot_salt.scripts import TRACEBACK_ENV, demo

TINY = ["--dataset.num_episodes=40", "--dataset.image_size=32", "--dataset.min_episodes_per_verb=4",
        "--dataset.verbs=[put,move,push,flip]", "--dataset.num_workers=0",
        "--tokenizer_dataset.num_episodes=60", "--tokenizer_dataset.min_episodes_per_verb=6",
        "--tokenizer_dataset.verbs=[put,move,push,flip]", "--tokenizer_dataset.num_workers=0",
        "--lm.steps=20", "--lm.batch_size=8", "--lm.warmup_steps=5",
        "--tokenizers.steps=5", "--tokenizers.batch_size=8", "--tokenizers.codebook_size=16",
        "--tokenizers.encoder_hidden=[32]", "--tokenizers.fast_vocab_size=128",
        "--probe.num_folds=2", "--probe.max_epochs=3", "--probe_tokenizers=[bin,fast,vqvae,salt]",
        "--policy.steps=4", "--policy.batch_size=4", "--policy.eval_max_frames=16",
        "--closed_loop.verbs=[put,push]", "--closed_loop.episodes_per_verb=2", "--closed_loop.render_size=64"]  # fmt: skip


def _baseline_l1(root, episodes, frames: int, chunk: int = 8) -> float:
    """Predict-the-mean L1 of the policy report, from the parquet files: ``frames`` evenly spaced frames of the
    held-out episodes (in episode order), each scored on its chunk's real steps f .. f+7 of its episode."""
    import numpy as np
    import pyarrow.dataset as pa_ds
    import torch

    table = pa_ds.dataset(str(root / "data"), format="parquet").to_table(columns=["action", "episode_index"])
    actions = np.stack(table.column("action").to_numpy(zero_copy_only=False)).astype(np.float64)
    ep = table.column("episode_index").to_numpy()
    mean = np.asarray(json.loads((root / "meta" / "stats.json").read_text())["action"]["mean"])
    per_frame = [(e, f) for e in sorted(episodes) for f in range(int((ep == e).sum()))]
    picked = torch.linspace(0, len(per_frame) - 1, frames).round().long().tolist()  # evaluation.py's spacing
    steps = [np.abs(actions[ep == e][f : f + chunk] - mean) for e, f in (per_frame[i] for i in picked)]
    return float(np.concatenate(steps).mean())


def _run(monkeypatch, *args: str) -> None:
    """``lerobot-salt-demo *args`` in this process; a refusal raises its own exception (scripts.run_cli would print
    it as one line and exit 1: that form is tests/scripts/test_config_errors.py's)."""
    monkeypatch.setattr(sys, "argv", ["lerobot-salt-demo", *args])
    monkeypatch.setenv(TRACEBACK_ENV, "1")
    demo.main()


@pytest.mark.slow
def test_demo_runs_every_stage_and_resumes(tmp_path, monkeypatch, capsys):
    out = tmp_path / "demo"
    _run(monkeypatch, f"--output_dir={out}", *TINY)

    labels = VerbLabels.load(out / "dataset")
    assert len(labels.episodes) == 40 and set(labels.classes) == {"put", "move", "push", "flip"}
    summary = json.loads((out / "dataset_summary" / "summary.json").read_text())
    counts = Counter(labels.episodes.values())
    assert summary["episodes"] == 40 and summary["verb_counts"] == {v: counts[v] for v in labels.classes}

    tok_data = out / "tokenizer_dataset"  # the tokenizers' own dataset: 60 episodes at 8 px, seed 1
    made = json.loads((tok_data / "meta" / "synthetic.json").read_text())["config"]
    assert made["num_episodes"] == 60 and made["image_size"] == 8 and made["seed"] == 1
    lm_info = json.loads((out / "backbones" / "lm" / "lm_build.json").read_text())
    assert lm_info["n_instructions"] == 60 and math.isfinite(lm_info["final_loss"])  # built on that dataset

    cmp = json.loads((out / "compare" / "compare.json").read_text())
    rows = {r["tokenizer"]: r for r in cmp["tokenizers"]}
    assert list(rows) == ["bin", "fast", "vqvae", "salt"]
    for row in rows.values():
        assert all(math.isfinite(v) for v in row.values() if isinstance(v, float)), row
        assert 0.0 <= row["probe_accuracy"] <= 1.0 and 0.0 <= row["probe_macro_f1"] <= 1.0
        assert row["heldout_l1"] > 0
    assert rows["vqvae"]["tokens_per_chunk"] == rows["salt"]["tokens_per_chunk"] == 7.0
    assert rows["bin"]["tokens_per_chunk"] == 8 * 7  # one token per step and dimension
    assert abs(rows["fast"]["tokens_per_chunk_fit"] - 7.0) < 0.5  # rate-matched to the VQ tokenizers
    assert rows["bin"]["heldout_l1"] < rows["vqvae"]["heldout_l1"]  # 256 bins per dim vs 5 VQ steps
    # The probe reads only the tokenizers' held-out episodes (80/20 by episode, seed 42), in classes with at
    # least num_folds (2) of them; the tokenizers trained on the other 48.
    tok_verbs = VerbLabels.load(tok_data)
    tok_labels = tok_verbs.episodes
    tok_train, tok_heldout = split_episodes(range(60), 0.2, 42)
    held = Counter(tok_labels[e] for e in tok_heldout)
    assert cmp["probe"]["split"] == "heldout" and cmp["dataset"] == str(tok_data)
    assert cmp["probe"]["episodes"] == sum(n for n in held.values() if n >= 2)
    assert cmp["probe"]["classes"] == [c for c in tok_verbs.classes if held[c] >= 2]
    vq_metrics = json.loads((out / "tokenizers" / "vqvae" / "metrics.json").read_text())
    assert vq_metrics["heldout_episodes"] == len(tok_heldout) == 12 and len(tok_train) == 48
    md = (out / "compare" / "compare.md").read_text()
    assert md.count("\n") == 2 + 4 and "| salt | 7.00 |" in md

    saved = {
        n: json.loads((out / "tokenizers" / n / "tokenizer" / "tokenizer_config.json").read_text())
        for n in rows
    }
    assert saved["salt"]["latent_dim"] == saved["vqvae"]["latent_dim"] == 64  # the LM's hidden size
    assert saved["salt"]["encoder_hidden"] == saved["vqvae"]["encoder_hidden"] == [32]

    report = json.loads((out / "policy" / "report.json").read_text())
    _, heldout = split_episodes(range(40), 0.1, 42)
    assert report["episodes"] == heldout and report["frames"] == 16
    assert 0.0 <= report["token_accuracy"] <= 1.0 and math.isfinite(report["action_l1"])
    assert report["baseline_l1"] == pytest.approx(_baseline_l1(out / "dataset", heldout, frames=16), rel=1e-5)
    assert report["train_episodes"] == 36
    assert (
        out / "policy" / "train" / "checkpoints" / "last" / "pretrained_model" / "model.safetensors"
    ).is_file()
    assert (out / "backbones" / "dino" / "config.json").is_file()

    # Closed loop: lerobot-eval ran that checkpoint in the env on 2 evaluation episodes of put and push, at the
    # dataset's 32 px with its distractors; its own eval_info and the env's episode log give the same count.
    closed = json.loads((out / "closed_loop" / "report.json").read_text())
    eval_dir = out / "closed_loop" / "eval"
    header = (out / "closed_loop" / "eval.log").read_text().splitlines()[0]
    assert header.startswith(demo.LOG_HEADER) and "lerobot-eval" in header
    for flag in ("--env.type=salt_synthetic", "--env.verbs=[put,push]", "--env.image_size=32",
                 "--env.distractors=true", "--eval.n_episodes=2", "--eval.batch_size=2"):  # fmt: skip
        assert f" {flag} " in f"{header} ", flag
    assert (
        f"--policy.path={out / 'policy' / 'train' / 'checkpoints' / 'last' / 'pretrained_model'} " in header
    )
    info = json.loads((eval_dir / "eval_info.json").read_text())
    successes = {e["task_group"]: e["metrics"]["successes"] for e in info["per_task"]}
    assert sorted(successes) == ["push", "put"] and all(len(v) == 2 for v in successes.values())
    log = [json.loads(line) for line in (eval_dir / "episodes.jsonl").read_text().splitlines()]
    assert sorted((r["verb"], r["episode_id"]) for r in log) == [
        ("push", 0),
        ("push", 1),
        ("put", 0),
        ("put", 1),
    ]
    assert {r["eval_seed"] for r in log} == {EVAL_SEED}  # held-out: no dataset can be made with this seed
    k = sum(sum(v) for v in successes.values())
    assert closed["episodes"] == 4 and closed["success"]["successes"] == k == sum(r["success"] for r in log)
    assert (closed["success"]["ci_low"], closed["success"]["ci_high"]) == pytest.approx(wilson_interval(k, 4))
    assert closed["per_verb"] == {v: [sum(ok), 2] for v, ok in successes.items()}
    assert (closed["image_size"], closed["distractors"], closed["verbs"]) == (32, True, ["put", "push"])
    video = Path(closed["video"])
    assert video.parent.parent == eval_dir / "videos" and closed["videos"] == 4
    head = video.read_bytes()[:12]
    assert video.stat().st_size > 1000 and head[4:8] == b"ftyp"  # an mp4 container, not an empty file
    assert closed["video_episode"]["verb"] in ("put", "push")

    timings = json.loads((out / "timings.json").read_text())
    assert list(timings) == [*demo.STAGES, "total"] and all(v > 0 for v in timings.values())
    assert timings["total"] == pytest.approx(sum(timings[s] for s in demo.STAGES), abs=0.05)

    summary = (out / "summary.md").read_text()  # the final table: the comparison, the policy, the timings
    assert md.strip() in summary and f"on {cmp['probe']['episodes']} heldout episodes" in summary
    gain = 100 * (rows["salt"]["probe_macro_f1"] - rows["vqvae"]["probe_macro_f1"])
    assert f"SALT - VQ-VAE: macro-F1 {gain:+.1f} points" in summary
    assert f"action L1 {report['action_l1']:.4f} vs predict-the-mean {report['baseline_l1']:.4f}" in summary
    assert f"total {timings['total']:.1f}" in summary
    s = closed["success"]
    assert (
        f"4 held-out evaluation episodes: 2 per verb x 2 verbs): success {k}/4 = {100 * k / 4:.1f}% "
        f"[{100 * s['ci_low']:.1f}, {100 * s['ci_high']:.1f}] (Wilson 95%)"
    ) in summary
    assert f"Rollout video: {video} (" in summary

    outputs = [
        out / "dataset" / "meta" / "info.json",
        tok_data / "meta" / "info.json",
        out / "dataset_summary" / "summary.json",
        out / "backbones" / "lm" / "lm_build.json",
        *(out / "tokenizers" / n / "metrics.json" for n in rows),
        out / "compare" / "compare.json",
        out / "policy" / "report.json",
        out / "closed_loop" / "report.json",
        video,
    ]
    stamps = {p: p.stat().st_mtime_ns for p in outputs}
    capsys.readouterr()
    _run(monkeypatch, f"--output_dir={out}", *TINY)  # resumes: nothing is redone
    assert {p: p.stat().st_mtime_ns for p in outputs} == stamps
    assert capsys.readouterr().err.count("skipped") == 3 + 1 + 4 + 1 + 1 + 1
    assert json.loads((out / "timings.json").read_text()) == timings  # skipped stages keep their real cost

    (out / "compare" / "compare.json").unlink()  # a missing stage output is redone alone
    _run(monkeypatch, f"--output_dir={out}", "--stages=[compare]", *TINY)
    again = json.loads((out / "compare" / "compare.json").read_text())
    assert again["tokenizers"] == cmp["tokenizers"]  # the probe is seeded: same numbers
    assert (out / "tokenizers" / "salt" / "metrics.json").stat().st_mtime_ns == stamps[outputs[7]]

    # Another evaluation plan never reuses (or deletes) the old one's report.
    with pytest.raises(
        FileExistsError, match=r"closed_loop was made from other data \(episodes_per_verb 2 \(now 3\)"
    ):
        _run(
            monkeypatch,
            f"--output_dir={out}",
            *TINY,
            "--closed_loop.episodes_per_verb=3",
            "--stages=[closed_loop]",
        )
    assert (out / "closed_loop" / "report.json").stat().st_mtime_ns == stamps[outputs[-2]]
    # As users run it (no traceback switch): the same refusal is one line on stderr and exit status 1.
    capsys.readouterr()
    monkeypatch.setattr(
        sys,
        "argv",
        [
            "lerobot-salt-demo",
            f"--output_dir={out}",
            *TINY,
            "--closed_loop.episodes_per_verb=3",
            "--stages=[closed_loop]",
        ],
    )
    monkeypatch.delenv(TRACEBACK_ENV)
    with pytest.raises(SystemExit) as exit_info:
        demo.main()
    assert exit_info.value.code == 1
    (line,) = capsys.readouterr().err.strip().splitlines()[-1:]
    assert (
        line.startswith("error: ")
        and "closed_loop was made from other data (episodes_per_verb 2 (now 3))" in line
    )
    assert (out / "closed_loop" / "report.json").stat().st_mtime_ns == stamps[outputs[-2]]

    with pytest.raises(
        FileExistsError, match="seed: 0"
    ):  # another config never reuses (or deletes) the old data
        _run(monkeypatch, f"--output_dir={out}", *TINY, "--dataset.seed=3")

    # Nor do the LM and tokenizers made from other data (an older demo's output_dir: they trained on `dataset`).
    quick = [*TINY, "--tokenizers.dataset=dataset"]
    with pytest.raises(
        FileExistsError, match=r"backbones/lm was made from other data \(n_instructions 60 \(now 40\)\)"
    ):
        _run(monkeypatch, f"--output_dir={out}", *quick, "--stages=[instruction_lm]")
    with pytest.raises(
        FileExistsError, match=r"tokenizers/bin was made from other data \(train_episodes 48 \(now 32\)"
    ):
        _run(monkeypatch, f"--output_dir={out}", *quick, "--stages=[tokenizers]")
    assert {p: p.stat().st_mtime_ns for p in outputs[:8]} == {p: stamps[p] for p in outputs[:8]}  # untouched


def _benchmark_recipe(tmp_path) -> dict:
    """``lerobot-salt-train-tokenizer`` configs of benchmarks/salt_vs_vqvae.py's VQ-VAE and SALT (its own Plan)."""
    import importlib.util

    import draccus

    from lerobot_salt.tokenizers.training import TrainTokenizerConfig

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "salt_vs_vqvae.py"
    spec = importlib.util.spec_from_file_location("salt_vs_vqvae", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    bench_cfg = bench.SaltBenchConfig(out=tmp_path / "bench")
    plan = bench.Plan(bench_cfg)
    cmds = {"vqvae": plan.vqvae(1)[0], "salt": plan.salt(0.1, 1)[0]}
    return {n: draccus.parse(TrainTokenizerConfig, args=cmd[1:]) for n, cmd in cmds.items()}, bench_cfg


def test_the_demo_trains_vqvae_and_salt_with_the_benchmarks_recipe(tmp_path):
    bench, bench_cfg = _benchmark_recipe(tmp_path)
    demo_cfgs = demo.tokenizer_configs(demo.DemoConfig(output_dir=tmp_path))
    for name in ("vqvae", "salt"):
        ours, theirs = demo_cfgs[name], bench[name]
        for key in (
            "steps",
            "batch_size",
            "lr",
            "warmup_steps",
            "lr_decay_steps",
            "min_lr_ratio",
            "weight_decay",
        ):
            assert getattr(ours, key) == getattr(theirs, key), (name, key)
        for key in ("latent_dim", "encoder_hidden", "commitment_weight", "num_quantizers", "codebook_size"):
            assert getattr(ours.tokenizer, key) == getattr(theirs.tokenizer, key), (name, key)
        assert ours.dataset.val_fraction == theirs.dataset.val_fraction == bench_cfg.val_fraction == 0.2
        assert ours.dataset.split_seed == theirs.dataset.split_seed == 42
        assert ours.dataset.root == str(tmp_path / "tokenizer_dataset")
    assert demo_cfgs["salt"].tokenizer.align.weight == bench["salt"].tokenizer.align.weight == 0.1
    cfg = demo.DemoConfig()
    assert cfg.lm.hidden_size == bench_cfg.latent_dim
    assert cfg.probe == ProbeConfig(preset=bench_cfg.probe_preset) and not bench_cfg.probe_args  # its probe
    assert (cfg.tokenizer_dataset.num_episodes, cfg.tokenizer_dataset.image_size) == (3000, 8)
    assert cfg.tokenizer_dataset.seed != cfg.dataset.seed  # no policy episode among the tokenizers' ones


def test_one_flag_of_a_nested_config_keeps_the_demos_other_defaults():
    import draccus

    cfg = draccus.parse(demo.DemoConfig, args=["--tokenizer_dataset.num_episodes=500", "--lm.steps=20"])
    assert (cfg.tokenizer_dataset.num_episodes, cfg.tokenizer_dataset.image_size, cfg.tokenizer_dataset.seed) == (
        500, 8, 1)  # fmt: skip
    assert (cfg.lm.steps, cfg.lm.batch_size, cfg.lm.warmup_steps) == (
        20,
        32,
        30,
    )  # not the builder's 64 / 100


def test_the_quick_path_trains_the_tokenizers_on_the_policy_dataset(tmp_path, caplog):
    cfg = demo.DemoConfig(output_dir=tmp_path, tokenizers=demo.DemoTokenizersConfig(dataset="dataset"))
    assert demo.tokenizer_data_dir(cfg) == tmp_path / "dataset"
    assert {c.dataset.root for c in demo.tokenizer_configs(cfg).values()} == {str(tmp_path / "dataset")}
    with caplog.at_level("INFO"):
        assert demo.stage_tokenizer_dataset(cfg) == (tmp_path / "dataset", True)
    assert "stage skipped" in caplog.text and not (tmp_path / "tokenizer_dataset").exists()
    with pytest.raises(FileNotFoundError, match="run stage `dataset` first"):
        demo.run_stages(
            demo.DemoConfig(output_dir=tmp_path, stages=["instruction_lm"], tokenizers=cfg.tokenizers)
        )
    with pytest.raises(ValueError, match="--tokenizers.dataset must be one of"):
        demo.DemoTokenizersConfig(dataset="policy")


def test_vqvae_and_salt_differ_only_by_alignment(tmp_path):
    cfgs = demo.tokenizer_configs(demo.DemoConfig(output_dir=tmp_path))
    vq, salt = cfgs["vqvae"], cfgs["salt"]
    plain = dataclasses.asdict(salt.tokenizer.vqvae_config())
    differ = {k for k, v in dataclasses.asdict(vq.tokenizer).items() if plain[k] != v}
    assert not differ  # same architecture, codebook mode and recipe: only the alignment loss differs
    assert salt.tokenizer.align.lm == str(tmp_path / "backbones" / "lm")
    for name in ("steps", "batch_size", "lr", "seed", "warmup_steps", "lr_decay_steps"):
        assert getattr(vq, name) == getattr(salt, name), name
    assert cfgs["fast"].tokenizer.target_tokens_per_chunk == 7.0


def test_unknown_stage_gets_the_valid_list():
    with pytest.raises(ValueError, match="Did you mean 'dataset_summary'"):
        demo.DemoConfig(stages=["dataset_sumary"])


def test_stages_name_their_missing_inputs(tmp_path):
    with pytest.raises(FileNotFoundError, match="run stage `dataset` first"):
        demo.run_stages(demo.DemoConfig(output_dir=tmp_path, stages=["dataset_summary"]))
    (tmp_path / "dataset" / "meta").mkdir(parents=True)
    (tmp_path / "dataset" / "meta" / "info.json").write_text("{}")
    with pytest.raises(FileNotFoundError, match="run stage `tokenizer_dataset` first"):
        demo.run_stages(demo.DemoConfig(output_dir=tmp_path, stages=["instruction_lm"]))
    (tmp_path / "tokenizer_dataset" / "meta").mkdir(parents=True)
    (tmp_path / "tokenizer_dataset" / "meta" / "info.json").write_text("{}")
    with pytest.raises(FileNotFoundError, match="run stage `instruction_lm` first"):
        demo.run_stages(demo.DemoConfig(output_dir=tmp_path, stages=["tokenizers"]))
    with pytest.raises(FileNotFoundError, match="run stage `tokenizers` first"):
        demo.run_stages(demo.DemoConfig(output_dir=tmp_path, stages=["compare"]))


def test_the_policy_stage_never_deletes_a_train_folder_it_did_not_write(tmp_path, monkeypatch):
    cfg = demo.DemoConfig(output_dir=tmp_path, stages=["policy"])
    (demo.tokenizer_run_dir(cfg, "salt") / demo.TOKENIZER_DIR).mkdir(parents=True)
    demo.lm_dir(cfg).mkdir(parents=True)
    (demo.lm_dir(cfg) / demo.BUILD_INFO_NAME).write_text("{}")
    monkeypatch.setattr(demo, "heldout_split", lambda cfg: ([0], [1]))
    monkeypatch.setattr(demo, "build_tiny_vision_towers", lambda root: [root / "dino", root / "siglip"])
    monkeypatch.setattr(demo, "_run_lerobot", lambda *args: pytest.fail("must not train"))
    foreign = tmp_path / "policy" / "train"
    foreign.mkdir(parents=True)
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="no demo run wrote it"):
        demo.run_stages(cfg)
    assert (foreign / "notes.txt").read_text() == "mine"


def test_comparison_table_marks_tokenizers_the_probe_skipped():
    rows = [
        {"tokenizer": "bin", "tokens_per_chunk": 56.0, "bits_per_timestep": 56.0, "heldout_l1": 0.0017,
         **dict.fromkeys(demo.PROBE_FIELDS)},
        {"tokenizer": "salt", "tokens_per_chunk": 7.0, "bits_per_timestep": 7.0, "heldout_l1": 0.17,
         "probe_macro_f1": 0.5, "probe_accuracy": 0.7, "probe_mi_bits": 2.0},
    ]  # fmt: skip
    lines = demo.format_comparison(rows).splitlines()
    assert lines[2] == "| bin | 56.00 | 56.0 | 0.0017 | - | - | - |"
    assert lines[3] == "| salt | 7.00 | 7.0 | 0.1700 | 0.500 | 0.700 | 2.000 |"
    assert demo.DemoConfig().probe_tokenizers == ["fast", "vqvae", "salt"]
    with pytest.raises(ValueError, match="Unknown tokenizer 'vq'"):
        demo.DemoConfig(probe_tokenizers=["vq"])


def _fake_policy_outputs(tmp_path) -> demo.DemoConfig:
    """What stage closed_loop reads: the dataset's generator record, a checkpoint and the policy report."""
    cfg = demo.DemoConfig(output_dir=tmp_path, stages=["closed_loop"])
    (tmp_path / "dataset" / "meta").mkdir(parents=True)
    made = {"config": {"image_size": 48, "distractors": False, "verbs": ["put", "pick up"]}}
    (tmp_path / "dataset" / "meta" / "synthetic.json").write_text(json.dumps(made))
    demo.policy_checkpoint(cfg).mkdir(parents=True)
    (demo.policy_checkpoint(cfg) / "model.safetensors").write_bytes(b"weights")
    (tmp_path / "policy" / "report.json").write_text("{}")
    return cfg


def test_the_closed_loop_stage_shows_the_env_what_the_policy_trained_on(tmp_path):
    cfg = _fake_policy_outputs(tmp_path)
    plan = demo.closed_loop_plan(cfg)
    assert (plan["verbs"], plan["image_size"], plan["distractors"]) == (["put", "pick up"], 48, False)
    assert plan["checkpoint_sha256"] == hashlib.sha256(b"weights").hexdigest()[:16]
    args = demo.closed_loop_eval_args(cfg, plan, tmp_path / "eval")
    for flag in ("--env.verbs=[put,pick_up]", "--env.image_size=48", "--env.distractors=false",
                 "--eval.n_episodes=5", "--eval.batch_size=5", "--eval.use_async_envs=false"):  # fmt: skip
        assert flag in args, flag
    one = demo.DemoConfig(output_dir=tmp_path, closed_loop=demo.DemoClosedLoopConfig(episodes_per_verb=1))
    assert "--eval.batch_size=1" in demo.closed_loop_eval_args(one, demo.closed_loop_plan(one), tmp_path)
    (demo.policy_checkpoint(cfg) / "model.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match="run stage `policy` first"):
        demo.run_stages(cfg)


def test_the_closed_loop_stage_never_deletes_an_eval_folder_it_did_not_write(tmp_path, monkeypatch):
    cfg = _fake_policy_outputs(tmp_path)
    foreign = tmp_path / "closed_loop" / "eval"
    foreign.mkdir(parents=True)
    (foreign / "notes.txt").write_text("mine")
    (tmp_path / "closed_loop" / "eval.log").write_text("someone else's log\n")
    monkeypatch.setattr(demo, "_run_lerobot", lambda *args: pytest.fail("must not evaluate"))
    with pytest.raises(FileExistsError, match="no demo run wrote it"):
        demo.run_stages(cfg)
    assert (foreign / "notes.txt").read_text() == "mine"

    # The demo's own unfinished run (its log's header) is removed and run again.
    (tmp_path / "closed_loop" / "eval.log").write_text(demo.LOG_HEADER + "lerobot-eval ...\n")
    ran = []

    def fake_eval(name, args, log):
        ran.append((name, foreign.exists()))
        raise RuntimeError("stop here")

    monkeypatch.setattr(demo, "_run_lerobot", fake_eval)
    with pytest.raises(RuntimeError, match="stop here"):
        demo.run_stages(cfg)
    assert ran == [("lerobot-eval", False)]


def test_closed_loop_flags_are_checked():
    with pytest.raises(ValueError, match=r"--closed_loop.verbs.*Did you mean 'push'"):
        demo.DemoClosedLoopConfig(verbs=["psuh"])
    with pytest.raises(ValueError, match="episodes_per_verb and --closed_loop.batch_size must be >= 1"):
        demo.DemoClosedLoopConfig(episodes_per_verb=0)
    assert demo.DemoClosedLoopConfig(verbs=["pick_up"]).verbs == ["pick up"]
    with pytest.raises(FileNotFoundError, match="run stage `dataset` first"):
        demo.run_stages(demo.DemoConfig(output_dir=Path("/nonexistent_demo"), stages=["closed_loop"]))
