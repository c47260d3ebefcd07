"""benchmarks/salt_vs_vqvae.py's plan: a fixed lambda skips the sweep, presets keep their own probe folders."""

import importlib.util
import json
from pathlib import Path

import pytest

pytest.importorskip("draccus")

PATH = Path(__file__).resolve().parents[2] / "benchmarks" / "salt_vs_vqvae.py"


def _bench():
    spec = importlib.util.spec_from_file_location("salt_vs_vqvae", PATH)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    return bench


def _fake_row(bench, name: str) -> dict:
    """A read_run row with every figure summarize() averages."""
    return {
        "name": name,
        **dict.fromkeys(bench.SUMMARY_KEYS, 0.5 if "salt" in name else 0.4),
        "align_loss": None,
    }


@pytest.mark.parametrize("preset", ["fast", "paper"])
def test_fixed_lambda_without_baselines_runs_only_the_reported_tokenizers(tmp_path, monkeypatch, preset):
    bench = _bench()
    cfg = bench.SaltBenchConfig(
        out=tmp_path / "bench", dataset_root=tmp_path / "data", lm_path=tmp_path / "lm", fixed_lambda=0.1,
        baselines=False, probe_preset=preset, seeds=[1, 2],
    )  # fmt: skip
    (tmp_path / "lm").mkdir()
    (tmp_path / "lm" / "oracle_check.json").write_text(json.dumps({"class_drop": 0.3}))
    ran: list[Path] = []

    def fake_parallel(jobs, tasks, commands):
        for cmd, log, done in tasks:
            ran.append(done)
            commands[log.stem] = cmd
            if done.name == "probe.json":
                done.parent.mkdir(parents=True, exist_ok=True)
                done.write_text(json.dumps({"macro_f1": 0.7, "accuracy": 0.8, "per_class_accuracy": 0.7,
                                            "mutual_information_bits": 3.0}))  # fmt: skip

    monkeypatch.setattr(bench, "parallel", fake_parallel)
    monkeypatch.setattr(bench, "read_run", lambda plan, name: _fake_row(bench, name))
    results = bench.main.__wrapped__(cfg)

    probes = "probes" if preset == "fast" else "probes_paper"
    runs = sorted(p.parent.name for p in ran if p.name == "metrics.json")
    probed = sorted(p.parent.name for p in ran if p.name == "probe.json")
    assert runs == [
        "salt_l0.1_s1",
        "salt_l0.1_s2",
        "vqvae_s1",
        "vqvae_s2",
    ]  # no sweep at seed 0, no FAST / Bin
    assert probed == ["continuous", "salt_l0.1_s1", "salt_l0.1_s2", "vqvae_s1", "vqvae_s2"]
    assert {p.parent.parent.name for p in ran if p.name == "probe.json"} == {probes}
    assert all(
        f"--probe.preset={preset}" in cmd for name, cmd in results["commands"].items() if "probe" in name
    )
    assert results["lambda"] == 0.1 and results["sweep"] == []
    assert set(results["table"]) == {"VQ-VAE", "SALT (lambda=0.1)", "continuous"}
    suffix = "" if preset == "fast" else "_paper"
    assert (cfg.out / f"table{suffix}.md").exists() and (cfg.out / f"results{suffix}.json").exists()
    assert not (cfg.out / "lambda_sweep.png").exists()
