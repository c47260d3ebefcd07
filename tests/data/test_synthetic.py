"""The synthetic BridgeV2-like generator: schema, determinism, verb imbalance, motion-only verb pairs (same
endpoint statistics, different motion statistics), the writer (same files as LeRobot's own), loading and
training batches through LeRobot, summary and CLI."""

import json
import os
import re
import sys
from collections import Counter
from dataclasses import replace

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from lerobot_salt.analysis.dataset_summary import motion_features
from lerobot_salt.data.synthetic import (
    ACTION_KEY,
    IMAGE_KEY,
    INSTRUCTION_TEMPLATES,
    MOTION_ONLY_GROUPS,
    PREFIXES,
    STATE_KEY,
    VERB_CLASSES,
    SyntheticConfig,
    episode_verbs,
    generate_episode,
    instruction_corpus,
    make_dataset,
    make_instruction,
    sample_scene,
    verb_counts,
)
from lerobot_salt.data.verbs import VerbLabels

DRAWS = 200  # generate_episode draws per verb for the statistical tests (~1 ms each without rendering)


def _read_data(root):
    return pq.read_table(root / "data").sort_by("index")


def _draws(verb: str, n: int = DRAWS, seed: int = 11) -> list[dict]:
    return [
        generate_episode(np.random.default_rng([seed, VERB_CLASSES.index(verb), k]), verb, render=False)
        for k in range(n)
    ]


@pytest.fixture(scope="module")
def draws() -> dict[str, list[dict]]:
    """Per verb of the motion-only groups: DRAWS episodes, each with its ``motion_features`` as "features"."""
    out = {}
    for verb in sorted({v for group in MOTION_ONLY_GROUPS.values() for v in group}):
        out[verb] = [{**e, "features": motion_features(e[STATE_KEY], e[ACTION_KEY])} for e in _draws(verb)]
    return out


# ----------------------------------------------------------------------------------------------------------
# Episodes


@pytest.mark.parametrize("verb", VERB_CLASSES)
def test_episode_actions_are_state_deltas(verb):
    ep = generate_episode(np.random.default_rng(3), verb, SyntheticConfig(image_size=24))
    state, action, images = ep[STATE_KEY], ep[ACTION_KEY], ep[IMAGE_KEY]
    num = len(state)
    assert 20 <= num <= 60
    assert state.dtype == action.dtype == np.float32 and state.shape == action.shape == (num, 7)
    assert images.dtype == np.uint8 and images.shape == (num, 24, 24, 3)
    # action t = state t+1 - state t on the pose; the gripper command is binary and drives the next opening.
    np.testing.assert_allclose(action[:-1, :6], np.diff(state[:, :6], axis=0), atol=2e-6)
    assert set(np.unique(action[:, 6])) <= {0.0, 1.0}
    closing = action[:-1, 6] == 0
    assert np.all(state[1:, 6][closing] <= state[:-1, 6][closing] + 0.02)
    assert np.all(state[1:, 6][~closing] >= state[:-1, 6][~closing] - 0.02)
    assert state[:, 6].min() >= 0.0 and state[:, 6].max() <= 1.0
    assert ep["verb"] == verb and isinstance(ep["task"], str) and ep["task"]


@pytest.mark.parametrize("verb", ["put", "push", "slide", "sweep", "fold", "open"])
def test_object_reaches_the_goal_and_the_frames_show_it(verb):
    ep = generate_episode(np.random.default_rng(5), verb, SyntheticConfig(image_size=64))
    sc, obj = ep["scene"], ep["object"]
    np.testing.assert_allclose(obj[0, :2], sc["o"], atol=1e-6)
    assert np.linalg.norm(obj[-1, :2] - sc["d"]) < 0.035  # pushed objects stop one radius short of the goal
    assert np.linalg.norm(obj[-1, :2] - obj[0, :2]) > 0.05
    first, last = ep[IMAGE_KEY][0].astype(int), ep[IMAGE_KEY][-1].astype(int)
    assert (np.abs(first - last).sum(-1) > 30).sum() > 20  # the scene changed visibly


def test_generate_episode_is_deterministic():
    a = generate_episode(np.random.default_rng(7), "put", SyntheticConfig(image_size=16))
    b = generate_episode(np.random.default_rng(7), "put", SyntheticConfig(image_size=16))
    c = generate_episode(np.random.default_rng(8), "put", SyntheticConfig(image_size=16))
    for key in (STATE_KEY, ACTION_KEY, IMAGE_KEY, "object"):
        np.testing.assert_array_equal(a[key], b[key])
    assert a["task"] == b["task"]
    assert a[STATE_KEY].shape != c[STATE_KEY].shape or not np.array_equal(a[STATE_KEY], c[STATE_KEY])


def test_lengths_follow_bridge():
    cfg = SyntheticConfig(num_episodes=300)
    lengths = [
        len(generate_episode(np.random.default_rng([1, i]), v, cfg, render=False)[ACTION_KEY])
        for i, v in enumerate(episode_verbs(cfg))
    ]
    assert min(lengths) >= 20 and max(lengths) <= 60
    assert 31 <= np.mean(lengths) <= 39  # BridgeV2 averages ~35 steps
    assert np.std(lengths) > 5


def test_length_bounds_are_enforced():
    cfg = SyntheticConfig(min_length=30, max_length=32)
    for i, verb in enumerate(VERB_CLASSES):
        ep = generate_episode(np.random.default_rng(i), verb, cfg, render=False)
        assert 30 <= len(ep[ACTION_KEY]) <= 32, verb
        np.testing.assert_allclose(ep[ACTION_KEY][:-1, :6], np.diff(ep[STATE_KEY][:, :6], axis=0), atol=2e-6)


# ----------------------------------------------------------------------------------------------------------
# Verb distribution and instructions


def test_verb_distribution_is_bridge_like():
    counts = verb_counts(SyntheticConfig())
    assert sum(counts.values()) == 500 and set(counts) == set(VERB_CLASSES) and len(counts) >= 10
    ranked = sorted(counts, key=counts.get, reverse=True)
    assert ranked[:2] == ["put", "move"]
    assert counts["put"] + counts["move"] >= 0.4 * 500  # two dominant verbs
    assert counts["move"] >= 1.8 * counts[ranked[2]]
    tail = sorted(counts.values())[:8]  # a long tail: the 8 rarest classes, each <= 3%, together <= 20%
    assert max(tail) <= 0.03 * 500 and sum(tail) <= 0.2 * 500 and counts["put"] >= 20 * min(tail)
    assert min(counts.values()) == 5  # min_episodes_per_verb keeps a 5-fold stratified probe possible
    assert Counter(episode_verbs(SyntheticConfig())) == counts
    small = verb_counts(SyntheticConfig(num_episodes=40, min_episodes_per_verb=1))
    assert sum(small.values()) == 40 and min(small.values()) == 1 and max(small, key=small.get) == "put"


def test_instruction_corpus_covers_every_generated_word(synthetic_dataset):
    corpus = instruction_corpus()
    vocabulary = {w for text in corpus for w in re.findall(r"[a-z]+", text.lower())}
    rng = np.random.default_rng(0)
    tasks = [make_instruction(rng, sample_scene(rng, v), 0.5, 0.5) for v in VERB_CLASSES for _ in range(30)]
    tasks += list(pq.read_table(synthetic_dataset.root / "meta" / "tasks.parquet").to_pandas().index)
    missing = {w for text in tasks for w in re.findall(r"[a-z]+", text.lower())} - vocabulary
    assert not missing
    for templates in INSTRUCTION_TEMPLATES.values():  # every template appears, filled
        for template in templates:
            pattern = re.escape(template).replace(r"\{obj\}", ".+").replace(r"\{loc\}", ".+")
            pattern = pattern.replace(r"\{dir\}", ".+").replace(r"\{rot\}", ".+")
            assert any(re.fullmatch(pattern, text) for text in corpus), template
    assert len(corpus) == len(set(corpus))


def test_paraphrase_and_distractor_rates():
    rng = np.random.default_rng(1)
    texts = [make_instruction(rng, sample_scene(rng, "put"), 0.35, 0.25) for _ in range(600)]
    canonical = re.compile(r"^(now |please |next, |robot, |can you )?put the .+ on the .+")
    paraphrased = np.mean([not canonical.match(t) for t in texts])
    # A paraphrase template (none matches the canonical pattern) is drawn with p = 0.35: 3 binomial SEs.
    assert abs(paraphrased - 0.35) < 0.06
    prefixed = np.mean([t.startswith(PREFIXES) for t in texts])
    assert abs(prefixed - 0.25) < 0.06


# ----------------------------------------------------------------------------------------------------------
# Motion-only verb groups: same start/end statistics, different motion statistics


def _endpoints(eps: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    start = np.array([e[STATE_KEY][0] for e in eps])
    end = np.array([e[STATE_KEY][-1] for e in eps])
    return start, end


@pytest.mark.parametrize("group", list(MOTION_ONLY_GROUPS))
def test_motion_only_groups_share_endpoint_statistics(group, draws):
    """Start and end EE pose and gripper: means agree within 4 standard errors (+1 mm / 0.01 rad)."""
    ref_start, ref_end = _endpoints(draws[MOTION_ONLY_GROUPS[group][0]])
    for verb in MOTION_ONLY_GROUPS[group][1:]:
        start, end = _endpoints(draws[verb])
        for name, a, b in (("start", ref_start, start), ("end", ref_end, end)):
            se = np.sqrt(a.var(0) / len(a) + b.var(0) / len(b))
            tol = 4 * se + np.array([1e-3] * 3 + [1e-2] * 4)
            gap = np.abs(a.mean(0) - b.mean(0))
            assert np.all(gap <= tol), f"{verb} vs {MOTION_ONLY_GROUPS[group][0]} {name}: {gap} > {tol}"
        assert np.all(end[:, 6] > 0.97), f"{verb} does not end with the gripper open"


def _median(eps: list[dict], feature: str) -> float:
    return float(np.median([e["features"][feature] for e in eps]))


def test_relocate_verbs_differ_in_motion(draws):
    features = (
        "closed_fraction",
        "carry_height",
        "release_height",
        "length",
        "low_speed",
        "lateral_reversals",
    )
    med = {v: {f: _median(draws[v], f) for f in features} for v in MOTION_ONLY_GROUPS["relocate"]}
    for verb in ("push", "slide", "sweep"):  # no grasp
        assert max(e["features"]["closed_fraction"] for e in draws[verb]) == 0.0
    for verb in ("move", "put", "place"):
        assert med[verb]["closed_fraction"] > 0.3
    # put lifts high and releases from a height; place lifts low and sets the object down; move in between.
    assert med["put"]["carry_height"] > med["move"]["carry_height"] + 0.04
    assert med["move"]["carry_height"] > med["place"]["carry_height"] + 0.015
    assert med["put"]["release_height"] > 0.045 > 0.025 > med["place"]["release_height"]
    assert med["place"]["length"] > med["move"]["length"] > med["put"]["length"]
    # push: slow constant speed at the table; slide: a fast stroke; sweep: lateral oscillation.
    assert med["slide"]["low_speed"] > 2 * med["push"]["low_speed"]
    assert med["sweep"]["lateral_reversals"] >= 3
    assert med["push"]["lateral_reversals"] <= 1 and med["slide"]["lateral_reversals"] <= 1


def test_reorient_and_cloth_verbs_differ_in_motion(draws):
    assert _median(draws["flip"], "roll_range") > 2.0 and _median(draws["flip"], "yaw_range") < 0.3
    assert _median(draws["turn"], "yaw_range") > 0.7 and _median(draws["turn"], "roll_range") < 0.3
    assert _median(draws["fold"], "carry_height") > _median(draws["unfold"], "carry_height") + 0.04


def test_motion_features_formulas():
    # 10 steps of +1 cm in x at z = 0.02 with a closed gripper, then 2 steps up 5 cm with it open.
    state = np.zeros((12, 7), np.float32)
    state[:, 2] = 0.02
    state[:10, 0] = np.arange(10) * 0.01
    state[10:, 0] = 0.10
    state[11, 2] = 0.07
    action = np.zeros((12, 7), np.float32)
    action[:-1, :6] = np.diff(state[:, :6], axis=0)
    action[-1, 2] = 0.05
    action[10:, 6] = 1.0
    f = motion_features(state, action)
    assert f["length"] == 12
    assert f["path_length"] == pytest.approx(0.10 + 0.10, abs=1e-6)
    assert f["closed_fraction"] == pytest.approx(10 / 12)
    assert f["carry_height"] == pytest.approx(0.02) and f["release_height"] == pytest.approx(0.02)
    assert f["low_speed"] == pytest.approx(0.01, abs=1e-6) and f["low_peak_ratio"] == pytest.approx(
        1.0, abs=1e-4
    )
    assert f["lateral_reversals"] == 0 and f["roll_range"] == 0
    wiggle = state.copy()
    wiggle[:10, 1] = 0.01 * (-1.0) ** np.arange(10)  # y alternates: 9 reversals of the lateral velocity
    action[:-1, :6] = np.diff(wiggle[:, :6], axis=0)
    assert motion_features(wiggle, action)["lateral_reversals"] == 9


# ----------------------------------------------------------------------------------------------------------
# The dataset on disk


def test_dataset_schema_and_offline_load(synthetic_dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    assert os.environ["HF_HUB_OFFLINE"] == "1"  # and the network is blocked by tests/conftest.py
    ds = LeRobotDataset(synthetic_dataset.repo_id, root=synthetic_dataset.root)
    meta = ds.meta
    assert meta.info.codebase_version == "v3.0" and meta.fps == 5 and meta.robot_type == "widowx"
    assert meta.total_episodes == 40 and meta.video_keys == [] and meta.camera_keys == [IMAGE_KEY]
    assert meta.features[IMAGE_KEY]["dtype"] == "image" and tuple(meta.features[IMAGE_KEY]["shape"]) == (
        32,
        32,
        3,
    )
    for key in (STATE_KEY, ACTION_KEY):
        assert meta.features[key]["dtype"] == "float32" and tuple(meta.features[key]["shape"]) == (7,)
    item = ds[5]
    assert (
        item[IMAGE_KEY].shape == (3, 32, 32) and 0.0 <= item[IMAGE_KEY].min() <= item[IMAGE_KEY].max() <= 1.0
    )
    assert item[STATE_KEY].dtype.is_floating_point and item[STATE_KEY].shape == (7,)
    assert isinstance(item["task"], str)
    # The stored episodes are the generator's: same arrays, instruction and verb.
    cfg, labels = synthetic_dataset.config, VerbLabels.load(synthetic_dataset.root)
    data = _read_data(synthetic_dataset.root)
    assert len(ds) == data.num_rows == meta.total_frames
    ep = generate_episode(np.random.default_rng([cfg.seed, 3]), labels.episodes[3], cfg, render=True)
    rows = data.filter(pa.array(np.asarray(data["episode_index"]) == 3))
    np.testing.assert_array_equal(np.stack(rows[STATE_KEY].to_numpy(zero_copy_only=False)), ep[STATE_KEY])
    np.testing.assert_array_equal(np.stack(rows[ACTION_KEY].to_numpy(zero_copy_only=False)), ep[ACTION_KEY])
    first = ds[int(meta.episodes[3]["dataset_from_index"])]
    np.testing.assert_array_equal(
        (first[IMAGE_KEY].numpy() * 255).round().astype(np.uint8), ep[IMAGE_KEY][0].transpose(2, 0, 1)
    )
    assert first["task"] == ep["task"]
    # Labels: ground truth, every episode, classes by count then name.
    assert labels.source == "ground_truth" and sorted(labels.episodes) == list(range(40))
    assert [labels.episodes[i] for i in range(40)] == episode_verbs(cfg)
    counts = Counter(labels.episodes.values())
    assert labels.classes == sorted(counts, key=lambda v: (-counts[v], v)) and labels.classes[0] == "put"
    synthetic = json.loads((synthetic_dataset.root / "meta" / "synthetic.json").read_text())
    assert synthetic["config"]["seed"] == 0 and synthetic["config"]["image_size"] == 32


def test_dataloader_batch_of_action_chunks(synthetic_dataset):
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    chunk = [i / 5 for i in range(8)]  # 8 steps at 5 fps
    ds = LeRobotDataset(
        synthetic_dataset.repo_id, root=synthetic_dataset.root, delta_timestamps={ACTION_KEY: chunk}
    )
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4, shuffle=False, num_workers=0)))
    assert batch[ACTION_KEY].shape == (4, 8, 7) and batch["action_is_pad"].shape == (4, 8)
    assert batch[IMAGE_KEY].shape == (4, 3, 32, 32) and batch[STATE_KEY].shape == (4, 7)
    assert len(batch["task"]) == 4 and all(isinstance(t, str) for t in batch["task"])
    actions = np.stack(_read_data(synthetic_dataset.root)[ACTION_KEY].to_numpy(zero_copy_only=False))
    np.testing.assert_array_equal(batch[ACTION_KEY][1].numpy(), actions[1:9])  # episode 0 is >= 20 frames
    assert not batch["action_is_pad"].any()
    last = int(ds.meta.episodes[0]["dataset_to_index"]) - 1
    item = ds[last]  # the chunk of an episode's last frame is padded past its end
    assert item["action_is_pad"].tolist() == [False] + [True] * 7


def test_fast_writer_writes_what_lerobot_writes(tmp_path):
    """Same data rows (PNG bytes included), info, tasks and episode metadata as LeRobot's add_frame /
    save_episode writer, across a data-file roll-over. Image mean/std agree to 1e-2 only: LeRobot sums the
    float32 pixels sequentially (~0.3 grey levels off on 128x128), the fast writer sums exact histograms."""
    cfg = SyntheticConfig(
        num_episodes=5, image_size=24, verbs=["put", "push", "flip", "sweep", "fold"],
        min_episodes_per_verb=1, num_workers=0, data_files_size_in_mb=0.01,
    )  # fmt: skip
    fast = make_dataset(replace(cfg, writer="fast"), tmp_path / "fast")
    ref = make_dataset(replace(cfg, writer="lerobot"), tmp_path / "ref")
    files = sorted(p.relative_to(ref) for p in (ref / "data").rglob("*.parquet"))
    assert len(files) >= 2 and files == sorted(
        p.relative_to(fast) for p in (fast / "data").rglob("*.parquet")
    )
    for f in files:
        assert pq.read_table(fast / f).equals(pq.read_table(ref / f))
    assert (fast / "meta/info.json").read_text() == (ref / "meta/info.json").read_text()
    assert pq.read_table(fast / "meta/tasks.parquet").equals(pq.read_table(ref / "meta/tasks.parquet"))
    a, b = pq.read_table(fast / "meta/episodes").to_pylist(), pq.read_table(ref / "meta/episodes").to_pylist()
    assert len(a) == len(b) == 5 and list(a[0]) == list(b[0])
    for row_a, row_b in zip(a, b, strict=True):
        for key, va in row_a.items():
            if not key.startswith("stats/"):
                assert va == row_b[key], key
            else:
                loose = key.startswith(f"stats/{IMAGE_KEY}/") and key.endswith(("/mean", "/std"))
                np.testing.assert_allclose(va, row_b[key], atol=1e-2 if loose else 1e-6, err_msg=key)
    sa, sb = (
        json.loads((fast / "meta/stats.json").read_text()),
        json.loads((ref / "meta/stats.json").read_text()),
    )
    assert sa.keys() == sb.keys()
    for key in sa:
        for stat in sa[key]:
            np.testing.assert_allclose(sa[key][stat], sb[key][stat], atol=1e-2 if key == IMAGE_KEY else 1e-6)


def test_dataset_is_deterministic_and_independent_of_workers(tmp_path):
    cfg = SyntheticConfig(
        num_episodes=6, image_size=16, verbs=["put", "slide", "turn"], min_episodes_per_verb=1
    )
    one = make_dataset(replace(cfg, num_workers=0), tmp_path / "a")
    two = make_dataset(replace(cfg, num_workers=2), tmp_path / "b")
    assert _read_data(one).equals(_read_data(two))
    assert VerbLabels.load(one) == VerbLabels.load(two)
    other = make_dataset(replace(cfg, num_workers=0, seed=1), tmp_path / "c")
    assert not _read_data(one).equals(_read_data(other))


def test_existing_output_is_refused_or_swapped(tmp_path):
    cfg = SyntheticConfig(
        num_episodes=3, image_size=8, verbs=["push"], min_episodes_per_verb=1, num_workers=0
    )
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "keep.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="overwrite"):
        make_dataset(cfg, tmp_path / "notes")
    with pytest.raises(FileExistsError, match="not a LeRobot dataset"):
        make_dataset(cfg, tmp_path / "notes", overwrite=True)
    assert (tmp_path / "notes" / "keep.txt").read_text() == "mine"
    root = make_dataset(cfg, tmp_path / "ds")
    with pytest.raises(FileExistsError):
        make_dataset(cfg, root)
    make_dataset(replace(cfg, seed=5), root, overwrite=True)
    assert json.loads((root / "meta" / "synthetic.json").read_text())["config"]["seed"] == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds", "notes"]  # no temp dir left behind


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="Unknown verb classes \\['jump'\\].*valid"):
        SyntheticConfig(verbs=["put", "jump"])
    with pytest.raises(ValueError, match="min_episodes_per_verb"):
        SyntheticConfig(num_episodes=20)
    with pytest.raises(ValueError, match="Unknown verb"):
        generate_episode(np.random.default_rng(0), "jump")


def test_cli_writes_dataset_summary_and_plots(tmp_path, monkeypatch):
    """The real CLI (argv parsing included): dataset, labels, summary numbers that match the rows, PNGs."""
    from PIL import Image

    from lerobot_salt.scripts import make_dataset as cli

    out = tmp_path / "cli"
    argv = ["lerobot-salt-make-dataset", f"--output_dir={out}", "--repo_id=local/cli", "--num_episodes=8",
            "--image_size=16", "--min_episodes_per_verb=1", "--verbs=[put,push,flip]",
            "--num_workers=0"]  # fmt: skip
    monkeypatch.setattr(sys, "argv", argv)
    cli.main()
    summary = json.loads((out / "summary" / "summary.json").read_text())
    labels, data = VerbLabels.load(out), _read_data(out)
    lengths = np.bincount(np.asarray(data["episode_index"]))
    assert labels.source == "ground_truth" and summary["generation_seconds"] > 0
    assert summary["episodes"] == 8 and summary["frames"] == data.num_rows == lengths.sum()
    assert summary["length"]["min"] == lengths.min() and summary["length"]["max"] == lengths.max()
    assert summary["length"]["mean"] == pytest.approx(lengths.mean(), abs=0.01)
    counts = Counter(labels.episodes.values())
    assert list(summary["verb_counts"].items()) == [(v, counts[v]) for v in labels.classes]
    motion = summary["motion_by_verb"]
    assert set(motion) == {"put", "push", "flip"}
    assert motion["put"]["carry_height"] > 0.09 and motion["push"]["closed_fraction"] == 0
    assert motion["flip"]["roll_range"] > 2.0 > motion["put"]["roll_range"]
    for name in ("verb_distribution.png", "example_trajectories.png", "example_frames.png"):
        with Image.open(out / "summary" / name) as im:
            assert im.format == "PNG" and im.size[0] > 300


def test_ready_config_file_parses():
    import draccus

    from lerobot_salt.scripts.make_dataset import MakeDatasetConfig

    path = os.path.join(os.path.dirname(__file__), "..", "..", "configs", "dataset", "synthetic.json")
    cfg = draccus.parse(MakeDatasetConfig, config_path=path, args=["--output_dir=/tmp/unused"])
    assert cfg.num_episodes == 500 and cfg.seed == 0 and cfg.image_size == 128
    assert cfg.verbs == list(VERB_CLASSES) and cfg.repo_id == "local/synthetic_bridge"


# ----------------------------------------------------------------------------------------------------------
# Generator version 2 (states from the world) kept the actions and instructions of version 1 bit for bit.

# sha256 (first 16 hex digits) of the float32 action bytes and of the instructions of
# generate_episode(episode_rng(0, i), verb, render=False) for i = 0..199, computed with GENERATOR_VERSION 1
# (commit 8d95d46) before the world refactor. Every tokenizer and probe number depends on these only.
_V1_HASHES = {
    "put": ("7a17f33c495d33e0", "56f3e6d2cf451d82"), "move": ("bda3161411225fd7", "483b30fa408a67fb"),
    "pick up": ("c3b38f98accb76d9", "4ba7213cc9d6d623"), "place": ("6c3e631451f5878b", "eddebe0fb9f384cb"),
    "push": ("00ed2f19e83f456e", "9b637a314b9ed071"), "slide": ("64a41594fb1cfa9e", "652f7ab1196e7073"),
    "flip": ("c1cc18864e1e7fd5", "0a6ac7ee17f04dc1"), "turn": ("75a8e0e2a4776417", "d96a7db368e87410"),
    "open": ("379058ed1ccbe32e", "f0ab8dbe6604270c"), "close": ("7acbb5c0218d51d5", "2788a8b942f0bf80"),
    "sweep": ("89de9289eee58a59", "8ae620f999dbf68c"), "fold": ("33ff261e5397caaa", "e9f6a3063e961d31"),
    "take": ("38cfd387c10ddec9", "8dfd467a2290d18a"), "remove": ("a087d62d23bbcbfe", "35145d68de4b8539"),
    "unfold": ("f823cd0156fe81ea", "860fc910387e8a0a"), "reach": ("e9a4bd892c2d142c", "a6da76c315c4fb9a"),
    "cover": ("f77a6db800ea434e", "d517c7222f6ca38f"), "unzip": ("662aded8ec00c232", "1a69dbe428ee6442"),
}  # fmt: skip


def test_actions_and_instructions_are_those_of_generator_version_1():
    import hashlib

    from lerobot_salt.data.synthetic import GENERATOR_VERSION, episode_rng

    assert GENERATOR_VERSION == 2
    got = {}
    for verb in VERB_CLASSES:
        actions, tasks = hashlib.sha256(), hashlib.sha256()
        for i in range(200):
            ep = generate_episode(episode_rng(0, i), verb, render=False)
            actions.update(np.ascontiguousarray(ep[ACTION_KEY]).tobytes())
            tasks.update(ep["task"].encode() + b"\n")
        got[verb] = (actions.hexdigest()[:16], tasks.hexdigest()[:16])
    assert got == _V1_HASHES


def test_dataset_seed_cannot_be_the_env_eval_seed():
    from lerobot_salt.data.synthetic import EVAL_SEED

    with pytest.raises(ValueError, match="reserved for the closed-loop env"):
        SyntheticConfig(seed=EVAL_SEED)


def test_moved_names_keep_working_from_their_old_modules():
    """The summary moved to analysis/ and the schema to data/schema.py; the old imports still resolve."""
    import lerobot_salt.analysis.dataset_summary as summary
    import lerobot_salt.data.schema as schema
    import lerobot_salt.data.synthetic as synthetic
    import lerobot_salt.data.synthetic_motion as motion

    for name in ("LOW_Z", "format_summary", "motion_features", "plot_summary", "summarize", "write_summary"):
        assert getattr(synthetic, name) is getattr(summary, name), name
    for name in ("ACTION_KEY", "FPS", "IMAGE_KEY", "STATE_KEY", "STATE_NAMES"):
        assert getattr(motion, name) is getattr(schema, name) is getattr(synthetic, name), name
    assert synthetic.ROBOT_TYPE == schema.ROBOT_TYPE == "widowx" and schema.FPS == 5
