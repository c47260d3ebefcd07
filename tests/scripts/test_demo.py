"""The demo pipeline on a tiny config: every stage runs in order, writes real outputs, and is skipped on rerun."""

import dataclasses
import json
import math
import sys
from collections import Counter

import pytest

from lerobot_salt.data.reading import split_episodes
from lerobot_salt.data.verbs import VerbLabels
from lerobot_salt.scripts import demo

TINY = ["--dataset.num_episodes=40", "--dataset.image_size=32", "--dataset.min_episodes_per_verb=4",
        "--dataset.verbs=[put,move,push,flip]", "--dataset.num_workers=0",
        "--lm.steps=20", "--lm.batch_size=8", "--lm.warmup_steps=5",
        "--tokenizers.steps=5", "--tokenizers.batch_size=8", "--tokenizers.codebook_size=16",
        "--tokenizers.encoder_hidden=[32]", "--tokenizers.fast_vocab_size=128",
        "--probe.num_folds=2", "--probe.max_epochs=3", "--probe_tokenizers=[bin,fast,vqvae,salt]",
        "--policy.steps=4", "--policy.batch_size=4", "--policy.eval_max_frames=16"]  # fmt: skip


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
    monkeypatch.setattr(sys, "argv", ["lerobot-salt-demo", *args])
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

    lm_info = json.loads((out / "backbones" / "lm" / "lm_build.json").read_text())
    assert lm_info["n_instructions"] == 40 and math.isfinite(lm_info["final_loss"])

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
    assert cmp["probe"]["episodes"] == 40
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

    timings = json.loads((out / "timings.json").read_text())
    assert list(timings) == [*demo.STAGES, "total"] and all(v > 0 for v in timings.values())
    assert timings["total"] == pytest.approx(sum(timings[s] for s in demo.STAGES), abs=0.05)

    outputs = [
        out / "dataset" / "meta" / "info.json",
        out / "dataset_summary" / "summary.json",
        out / "backbones" / "lm" / "lm_build.json",
        *(out / "tokenizers" / n / "metrics.json" for n in rows),
        out / "compare" / "compare.json",
        out / "policy" / "report.json",
    ]
    stamps = {p: p.stat().st_mtime_ns for p in outputs}
    capsys.readouterr()
    _run(monkeypatch, f"--output_dir={out}", *TINY)  # resumes: nothing is redone
    assert {p: p.stat().st_mtime_ns for p in outputs} == stamps
    assert capsys.readouterr().err.count("skipped") == 2 + 1 + 4 + 1 + 1
    assert json.loads((out / "timings.json").read_text()) == timings  # skipped stages keep their real cost

    (out / "compare" / "compare.json").unlink()  # a missing stage output is redone alone
    _run(monkeypatch, f"--output_dir={out}", "--stages=[compare]", *TINY)
    again = json.loads((out / "compare" / "compare.json").read_text())
    assert again["tokenizers"] == cmp["tokenizers"]  # the probe is seeded: same numbers
    assert (out / "tokenizers" / "salt" / "metrics.json").stat().st_mtime_ns == stamps[outputs[6]]

    with pytest.raises(
        FileExistsError, match="seed: 0"
    ):  # another config never reuses (or deletes) the old data
        _run(monkeypatch, f"--output_dir={out}", *TINY, "--dataset.seed=3")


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
    with pytest.raises(FileNotFoundError, match="run stage `instruction_lm` first"):
        demo.run_stages(demo.DemoConfig(output_dir=tmp_path, stages=["tokenizers"]))
    with pytest.raises(FileNotFoundError, match="run stage `tokenizers` first"):
        demo.run_stages(demo.DemoConfig(output_dir=tmp_path, stages=["compare"]))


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
