"""A config value a ``lerobot-salt-*`` CLI rejects is one ``<prog>: error: ...`` line and exit status 1.

draccus wraps the config's ``ValueError`` in ``ParsingError: Couldn't instantiate class ...`` under a traceback;
``lerobot_salt.scripts.run_cli`` (every console script's entry) turns it into the ValueError's own message.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from lerobot_salt.scripts import demo, make_dataset, probe, train_tokenizer

DART = (
    "`dart_xyz` is the std (m) of the noise on each executed step: it must be in [0, 0.05] (the largest scripted "
    "steps are ~0.07 m and ~1.2 rad). Got -1.0."
)


@pytest.mark.parametrize(
    ("module", "argv", "message"),
    [
        (demo, ["lerobot-salt-demo", "--dataset.dart_xyz=-1"], f"lerobot-salt-demo: error: {DART}"),
        (make_dataset, ["lerobot-salt-make-dataset", "--output_dir=unused", "--dart_xyz=-1"],
         f"lerobot-salt-make-dataset: error: {DART}"),
        (probe, ["lerobot-salt-probe", "--mode=x"],
         "lerobot-salt-probe: error: --mode must be one of ('tokens', 'continuous'), got 'x'"),
        (train_tokenizer, ["lerobot-salt-train-tokenizer", "--tokenizer.type=bin", "--tokenizer.stats_quantile=0.5"],
         "lerobot-salt-train-tokenizer: error: stats_quantile must be in [0, 0.5) (0.01: q01/q99, 0: min/max), got 0.5"),
    ],
)  # fmt: skip
def test_a_bad_config_value_is_one_line(module, argv, message, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit) as exit_info:
        module.main()
    assert exit_info.value.code == message  # sys.exit(message): printed on stderr, exit status 1
    assert list(tmp_path.iterdir()) == []  # refused before any work


def test_the_traceback_variable_shows_draccus_error(monkeypatch):
    import draccus

    monkeypatch.setenv("LEROBOT_SALT_TRACEBACK", "1")
    monkeypatch.setattr(sys, "argv", ["lerobot-salt-probe", "--mode=x"])
    with pytest.raises(draccus.utils.ParsingError) as err:
        probe.main()
    assert isinstance(err.value.__cause__, ValueError) and "--mode must be one of" in str(err.value.__cause__)


def test_console_script_prints_exactly_that_line(tmp_path):
    """The installed console script, as a user runs it: stderr is the one line, exit status 1."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    env.pop("LEROBOT_SALT_TRACEBACK", None)
    script = Path(sys.executable).parent / "lerobot-salt-demo"
    done = subprocess.run(
        [str(script), "--dataset.dart_xyz=-1"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 1
    assert done.stderr.strip().splitlines()[-1] == f"lerobot-salt-demo: error: {DART}"
    assert "Traceback" not in done.stderr and "ParsingError" not in done.stderr
