"""Weights & Biases logging of lerobot-salt-train-tokenizer, checked in the offline run files (no network)."""

import json
import time
from pathlib import Path

import pytest

from lerobot_salt.tokenizers import training
from tests.scripts.conftest import cli, tiny_vq_flags


@pytest.fixture
def offline_wandb(tmp_path, monkeypatch):
    """WANDB_MODE=offline, with every W&B directory (settings, cache, data) inside tmp_path."""
    monkeypatch.setenv("WANDB_MODE", "offline")
    for var in ("WANDB_DIR", "WANDB_CONFIG_DIR", "WANDB_CACHE_DIR", "WANDB_DATA_DIR"):
        (tmp_path / var.lower()).mkdir()
        monkeypatch.setenv(var, str(tmp_path / var.lower()))
    monkeypatch.delenv("WANDB_API_KEY", raising=False)


def read_offline_run(run_file: Path, timeout_s: float = 60.0) -> dict:
    """The run, config, history rows (by step), summary and artifact records of an offline ``.wandb`` file.

    The file is written by W&B's own service process, which may still be flushing it when ``finish()`` has
    returned to the (in-process) CLI; so it is read again until it holds the run's ``exit`` record (the last one
    a finished run writes), for at most ``timeout_s`` seconds.
    """
    deadline = time.monotonic() + timeout_s
    while not (out := _scan_offline_run(run_file))["exited"] and time.monotonic() < deadline:
        time.sleep(0.2)
    assert out["exited"], f"{run_file}: no exit record after {timeout_s} s"
    return out


def _scan_offline_run(run_file: Path) -> dict:
    from wandb.proto import wandb_internal_pb2 as pb
    from wandb.sdk.internal import datastore

    store = datastore.DataStore()
    store.open_for_scan(str(run_file))
    out = {"run": None, "history": {}, "summary": {}, "artifacts": [], "exited": False}
    while (data := store.scan_data()) is not None:
        record = pb.Record()
        record.ParseFromString(data)
        kind = record.WhichOneof("record_type")
        if kind == "run":
            out["run"] = record.run
        elif kind == "history":
            row = {"/".join(i.nested_key) or i.key: json.loads(i.value_json) for i in record.history.item}
            out["history"].setdefault(row["_step"], {}).update(row)
        elif kind == "summary":
            out["summary"].update(
                {"/".join(i.nested_key) or i.key: json.loads(i.value_json) for i in record.summary.update}
            )
        elif kind == "artifact":
            out["artifacts"].append(record.artifact)
        elif kind == "exit":
            out["exited"] = True
    return out


def test_wandb_offline_run_holds_the_logged_metrics(dataset_root, tmp_path, monkeypatch, offline_wandb):
    out = tmp_path / "vq"
    wandb = ("--wandb.enable=true", "--wandb.project=salt-tests")
    final = cli(monkeypatch, *tiny_vq_flags(dataset_root, out, steps=6, save_freq=6, extra=wandb))
    # lerobot-train's layout: the run lives in <output_dir>/wandb, one offline run.
    (run_file,) = (out / "wandb").glob("offline-run-*/run-*.wandb")
    logged = read_offline_run(run_file)
    run = logged["run"]
    assert run.project == "salt-tests" and run.job_type == "train_tokenizer"
    assert list(run.tags) == ["tokenizer:vqvae", "seed:1000", "dataset:local/bridge_like"]
    config = {i.key: json.loads(i.value_json) for i in run.config.update}
    assert config["steps"] == 6 and config["tokenizer"]["type"] == "vqvae"
    assert config["dataset"]["root"] == str(dataset_root)

    metrics = json.loads((out / "metrics.json").read_text())
    history = logged["history"]
    assert sorted(history) == [2, 3, 4, 6]  # train rows every 2 steps, held-out rows every 3
    for row in metrics["history"]["train"]:  # every train row of metrics.json, with the same values
        logged_row = history[row["step"]]
        assert logged_row["train/loss"] == pytest.approx(row["loss"], rel=1e-12)
        assert logged_row["train/recon_l1"] == pytest.approx(row["recon_l1"], rel=1e-12)
        assert logged_row["train/perplexity/g0"] == pytest.approx(row["perplexity/g0"], rel=1e-12)
        cfg = training.TrainTokenizerConfig(dataset=training.TokenizerDatasetConfig("x"), output_dir=out)
        assert logged_row["train/lr"] == pytest.approx(
            training.learning_rate(cfg, row["step"] - 1), rel=1e-12
        )
    assert history[2]["train/lr"] < history[4]["train/lr"]  # the warmup is visible
    for row in metrics["history"]["val"]:
        assert history[row["step"]]["eval/l1"] == pytest.approx(row["l1"], rel=1e-12)
        assert history[row["step"]]["eval/perplexity/g2"] == pytest.approx(row["perplexity/g2"], rel=1e-12)
    assert not any(k.startswith("eval/") for k in history[2])  # no held-out scoring at a train-only step
    # The final metrics in the summary; the tokenizer as a model artifact.
    summary = logged["summary"]
    assert summary["final/heldout/l1"] == pytest.approx(final["heldout"]["l1"], rel=1e-12)
    assert summary["final/tokens_per_chunk"] == 3.0 and summary["final/train_episodes"] == 18
    assert not any(k.startswith("final/history") for k in summary)
    (artifact,) = logged["artifacts"]
    assert (
        artifact.type == "model"
        and artifact.name == "tokenizer_vqvae-seed_1000-dataset_local_bridge_like-tokenizer"
    )
    assert {"tokenizer_config.json", "model.safetensors"} <= {m.path for m in artifact.manifest.contents}
    # The run's saved config names the W&B run (lerobot-train's run_id write-back, for resuming).
    saved = json.loads((out / "checkpoints" / "last" / "train_config.json").read_text())
    assert saved["wandb"]["run_id"] == run.run_id

    # --resume=true continues that W&B run (found under output_dir/wandb) in a second offline segment.
    cli(monkeypatch, *tiny_vq_flags(dataset_root, out, steps=8, save_freq=6, extra=("--resume=true", *wandb)))
    runs = sorted((out / "wandb").glob("offline-run-*/run-*.wandb"))
    assert len(runs) == 2 and {p.name for p in runs} == {run_file.name}  # the same run id
    resumed = read_offline_run(next(p for p in runs if p != run_file))
    assert sorted(resumed["history"]) == [8]
    assert resumed["history"][8]["train/loss"] == pytest.approx(
        json.loads((out / "metrics.json").read_text())["history"]["train"][-1]["loss"], rel=1e-12
    )


def test_wandb_is_off_by_default_and_checks_its_mode(dataset_root, tmp_path, monkeypatch, offline_wandb):
    out = tmp_path / "bin"
    data = ["--dataset.repo_id=local/bridge_like", f"--dataset.root={dataset_root}", "--tokenizer.type=bin"]
    cli(monkeypatch, *data, f"--output_dir={out}")
    assert (out / "metrics.json").is_file() and not (out / "wandb").exists()
    assert not any((tmp_path / "wandb_dir").iterdir())
    with pytest.raises(ValueError, match="--wandb.mode must be one of"):
        training.TrainTokenizerConfig(
            dataset=training.TokenizerDatasetConfig("x"),
            output_dir=out,
            wandb=training.WandBConfig(enable=True, mode="ofline"),
        )


def test_a_fitted_tokenizer_logs_its_final_metrics(dataset_root, tmp_path, monkeypatch, offline_wandb):
    out = tmp_path / "fast"
    final = cli(
        monkeypatch,
        "--dataset.repo_id=local/bridge_like",
        f"--dataset.root={dataset_root}",
        "--tokenizer.type=bin",
        "--wandb.enable=true",
        "--wandb.project=salt-tests",
        "--wandb.disable_artifact=true",
        "--wandb.add_tags=false",
        f"--output_dir={out}",
    )
    (run_file,) = (out / "wandb").glob("offline-run-*/run-*.wandb")
    logged = read_offline_run(run_file)
    assert logged["history"] == {} and logged["artifacts"] == [] and list(logged["run"].tags) == []
    assert logged["summary"]["final/heldout/l1"] == pytest.approx(final["heldout"]["l1"], rel=1e-12)
    assert logged["summary"]["final/tokenizer_type"] == "bin"
