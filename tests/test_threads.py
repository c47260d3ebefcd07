"""configure_threads: explicit > OMP_NUM_THREADS > free cores (affinity, quota, load) capped by the work; the CLIs."""

import json
import logging
from pathlib import Path

import draccus
import pytest
import torch

from lerobot_salt import threads
from lerobot_salt.threads import SMALL_WORK_CAP, configure_threads, lm_size_work, lm_work


@pytest.fixture(autouse=True)
def _machine(monkeypatch, tmp_path):
    """No user thread variables, no cgroup quota, inter-op untouched; torch's thread count restored after."""
    before = torch.get_num_threads()
    for var in threads.THREAD_ENV_VARS:
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(threads, "CGROUP_CPU_MAX", tmp_path / "cpu.max")  # absent: no quota
    monkeypatch.setattr(threads, "_INTEROP_SET", True)
    yield
    torch.set_num_threads(before)


def _cores(monkeypatch, usable: int, load: float, total: int | None = None) -> None:
    monkeypatch.setattr(threads.os, "sched_getaffinity", lambda pid: set(range(usable)))
    monkeypatch.setattr(threads.os, "cpu_count", lambda: total or usable)
    monkeypatch.setattr(threads.os, "getloadavg", lambda: (load, load, load))


def test_explicit_value_wins_over_env_and_cap(monkeypatch, caplog):
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    _cores(monkeypatch, usable=2, load=9.0)
    with caplog.at_level(logging.INFO, logger="lerobot_salt.threads"):
        assert configure_threads(3, "small") == 3
    assert torch.get_num_threads() == 3
    assert "torch threads: 3 (--num_threads)" in caplog.text


def test_user_omp_num_threads_wins_over_auto(monkeypatch, caplog):
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    _cores(monkeypatch, usable=8, load=0.0)
    with caplog.at_level(logging.INFO, logger="lerobot_salt.threads"):
        assert configure_threads(None, "small") == 2  # above the small cap: the user's choice stands
        assert configure_threads(0, "large") == 2  # below the 8 free cores
    assert torch.get_num_threads() == 2
    assert "torch threads: 2 (auto: OMP_NUM_THREADS=2 set by the user)" in caplog.text


def test_mkl_num_threads_counts_and_a_bad_value_is_ignored(monkeypatch):
    _cores(monkeypatch, usable=4, load=0.0)
    monkeypatch.setenv("MKL_NUM_THREADS", "3")
    assert configure_threads(None, "large") == 3
    monkeypatch.setenv("OMP_NUM_THREADS", "lots")  # not an integer: falls through to MKL_NUM_THREADS
    assert configure_threads(None, "large") == 3
    monkeypatch.delenv("MKL_NUM_THREADS")
    monkeypatch.setenv("OMP_NUM_THREADS", "0")  # not positive: auto
    assert configure_threads(None, "large") == 4


@pytest.mark.parametrize(
    ("usable", "total", "load", "large"),
    [
        (4, 4, 0.0, 4),  # idle: every core
        (4, 4, 1.0, 3),  # one other busy process
        (4, 4, 1.6, 2),  # rounded: 2.4 free cores -> 2
        (4, 4, 0.4, 4),  # rounded: 3.6 free cores -> 4 (our own start-up counts in the load)
        (2, 2, 9.0, 1),  # overloaded laptop: at least 1
        (8, 16, 8.0, 4),  # affinity 8 of 16 cores: half the machine's load falls on ours
    ],
)
def test_auto_uses_the_free_cores_of_the_affinity(monkeypatch, caplog, usable, total, load, large):
    _cores(monkeypatch, usable=usable, load=load, total=total)
    with caplog.at_level(logging.INFO, logger="lerobot_salt.threads"):
        assert configure_threads(None, "large") == large
        assert configure_threads(None, "small") == min(large, SMALL_WORK_CAP)
    assert torch.get_num_threads() == min(large, SMALL_WORK_CAP)
    assert (
        f"torch threads: {large} (auto: {usable} usable cores, load {load:.2f} -> {large} free" in caplog.text
    )
    assert f"small work capped at {SMALL_WORK_CAP})" in caplog.text


def test_auto_respects_a_cgroup_quota(monkeypatch, tmp_path):
    _cores(monkeypatch, usable=8, load=0.0)
    assert configure_threads(None, "large") == 8
    threads.CGROUP_CPU_MAX.write_text("200000 100000\n")  # 2 CPUs of quota
    assert configure_threads(None, "large") == 2
    threads.CGROUP_CPU_MAX.write_text("max 100000\n")  # unlimited
    assert configure_threads(None, "large") == 8


def test_cgroup_cpu_max_parsing(tmp_path):
    parse = threads._cgroup_cpus
    path = tmp_path / "other.max"
    path.write_text("150000 100000\n")
    assert parse(path) == 1.5
    path.write_text("max 100000\n")
    assert parse(path) is None
    assert parse(tmp_path / "missing") is None


def test_the_small_cap_is_at_least_one_and_bad_arguments_are_refused(monkeypatch):
    _cores(monkeypatch, usable=16, load=0.0)
    assert 1 <= configure_threads(None, "small") == SMALL_WORK_CAP < 16
    with pytest.raises(ValueError, match="work must be one of"):
        configure_threads(None, "medium")
    with pytest.raises(ValueError, match="--num_threads must be >= 0"):
        configure_threads(-1, "small")


def test_interop_threads_are_set_once(monkeypatch):
    calls = []
    monkeypatch.setattr(threads, "_INTEROP_SET", False)
    monkeypatch.setattr(threads.torch, "set_num_interop_threads", calls.append)
    configure_threads(2, "small")
    configure_threads(3, "small")
    assert calls == [2]


def test_lm_work(tmp_path):
    def lm_dir(name: str, **config) -> str:
        d = tmp_path / name
        d.mkdir()
        (d / "config.json").write_text(json.dumps(config))
        return str(d)

    demo_lm = lm_dir("demo", hidden_size=64, num_hidden_layers=2, intermediate_size=256, vocab_size=512)
    qwen = lm_dir("qwen", hidden_size=896, num_hidden_layers=24, intermediate_size=4864, vocab_size=151936)
    assert lm_work(demo_lm) == "small" and lm_work(qwen) == "large"
    assert lm_work("Qwen/Qwen2.5-0.5B") == "large"  # a hub id: assume the real size
    assert lm_work(None) == "small"
    assert lm_size_work(64, 2, 256) == "small" and lm_size_work(896, 24, 4864) == "large"


# ------------------------------------------------------------------------------------------------ the CLIs
def _parse(cls, *args: str):
    return draccus.parse(config_class=cls, args=list(args))


def test_every_training_or_probing_cli_has_num_threads():
    import lerobot_salt.tokenizers  # noqa: F401  (registers --tokenizer.type)
    from lerobot_salt.scripts.build_lm import BuildLMConfig
    from lerobot_salt.scripts.check_lm import CheckLMConfig
    from lerobot_salt.scripts.demo import DemoConfig
    from lerobot_salt.scripts.probe import ProbeCLIConfig
    from lerobot_salt.tokenizers.training import TrainTokenizerConfig

    required = {
        TrainTokenizerConfig: ["--dataset.repo_id=local/x", "--dataset.root=d", "--output_dir=o"],
        BuildLMConfig: ["--root=d", "--output_dir=o"],
        CheckLMConfig: ["--lm=m", "--root=d"],
        ProbeCLIConfig: ["--dataset.root=d", "--tokenizer=t", "--output_dir=o"],
        DemoConfig: [],
    }
    for cls, args in required.items():
        assert _parse(cls, *args).num_threads is None, cls.__name__
        assert _parse(cls, *args, "--num_threads=3").num_threads == 3, cls.__name__


def test_demo_passes_its_threads_and_one_worker_to_lerobot_train(monkeypatch, tmp_path):
    import subprocess

    from lerobot_salt.scripts import demo

    cfg = demo.DemoConfig(output_dir=tmp_path)
    args = demo.policy_train_args(cfg, [Path("dino"), Path("siglip")], [0, 1])
    assert "--num_workers=1" in args and "--num_workers=0" not in args

    seen = {}

    def fake_run(cmd, env, **kwargs):
        seen.update(env)
        return subprocess.CompletedProcess(cmd, 0)

    monkeypatch.setattr(demo, "_lerobot_cli", lambda name: name)
    monkeypatch.setattr(demo.subprocess, "run", fake_run)
    monkeypatch.setenv("OMP_NUM_THREADS", "7")  # the parent's variable is replaced by the chosen count
    torch.set_num_threads(2)
    demo._run_lerobot("lerobot-train", args, tmp_path / "train.log")
    assert seen["OMP_NUM_THREADS"] == "2" and seen["HF_HUB_OFFLINE"] == "1"
