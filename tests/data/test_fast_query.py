"""lerobot_salt.data.fast_query: the column-selected delta_timestamps query returns LeRobot's items exactly.

The oracle is LeRobot 0.6.1's own ``DatasetReader._query_hf_dataset`` on the same dataset object: every key of
every item (``*_is_pad`` included) must be ``torch.equal`` with the patch on and off.
"""

from __future__ import annotations

import importlib
import logging

import numpy as np
import pytest
import torch
from lerobot.datasets import io_utils
from lerobot.datasets.dataset_reader import DatasetReader
from lerobot.datasets.lerobot_dataset import LeRobotDataset

import lerobot_salt
from lerobot_salt.data import fast_query
from lerobot_salt.data.schema import ACTION_KEY, IMAGE_KEY, STATE_KEY
from lerobot_salt.data.video import video_backend

FPS = 5
CHUNK = 8
# salt_minivla's action chunk (the current and the next 7 actions) plus one past frame of the image and the
# state, so that the image column goes through the query too and both ends of an episode are padded.
DELTA_TIMESTAMPS = {
    ACTION_KEY: [i / FPS for i in range(CHUNK)],
    IMAGE_KEY: [-1 / FPS, 0.0],
    STATE_KEY: [-1 / FPS, 0.0],
}


@pytest.fixture(autouse=True)
def _stock_reader():
    """Every test starts and ends with LeRobot's own reader."""
    fast_query.disable_fast_action_query()
    yield
    fast_query.disable_fast_action_query()


def _boundary_indices(ds: LeRobotDataset) -> list[int]:
    """Dataset positions at and next to every episode's first and last frame, plus one middle frame."""
    ep = np.asarray(ds.hf_dataset.data.column("episode_index").to_numpy())
    starts = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1]])
    ends = np.r_[starts[1:], len(ep)] - 1
    idx = {int(i) for s, e in zip(starts, ends, strict=True) for i in (s, s + 1, (s + e) // 2, e - 1, e)}
    return sorted(i for i in idx if 0 <= i < len(ds))


def _items(ds: LeRobotDataset, indices: list[int]) -> list[dict]:
    return [ds[i] for i in indices]


def _assert_identical(stock: list[dict], fast: list[dict]) -> None:
    for i, (a, b) in enumerate(zip(stock, fast, strict=True)):
        assert a.keys() == b.keys(), i
        for key in a:
            if isinstance(a[key], torch.Tensor):
                assert a[key].dtype == b[key].dtype and torch.equal(a[key], b[key]), (i, key)
            else:
                assert a[key] == b[key], (i, key)


def _stock_then_fast(ds: LeRobotDataset, indices: list[int]) -> tuple[list[dict], list[dict]]:
    stock = _items(ds, indices)
    assert fast_query.enable_fast_action_query()
    return stock, _items(ds, indices)


def test_fast_query_returns_the_stock_items_across_episode_boundaries(synthetic_dataset):
    ds = LeRobotDataset(
        synthetic_dataset.repo_id, root=synthetic_dataset.root, delta_timestamps=DELTA_TIMESTAMPS
    )
    indices = _boundary_indices(ds)
    stock, fast = _stock_then_fast(ds, indices)
    _assert_identical(stock, fast)
    # The boundaries were exercised: padded chunk ends and padded first frames both occur.
    assert any(item[f"{ACTION_KEY}_is_pad"].any() for item in fast)
    assert any(item[f"{IMAGE_KEY}_is_pad"][0] for item in fast)
    assert fast[0][ACTION_KEY].shape == (CHUNK, 7) and fast[0][IMAGE_KEY].shape == (2, 3, 32, 32)


def test_fast_query_on_an_episode_filtered_dataset_maps_absolute_indices(synthetic_dataset):
    episodes = [3, 7, 8, 21]
    ds = LeRobotDataset(
        synthetic_dataset.repo_id,
        root=synthetic_dataset.root,
        episodes=episodes,
        delta_timestamps=DELTA_TIMESTAMPS,
    )
    assert ds.reader._absolute_to_relative_idx is not None  # the mapping branch is the one under test
    indices = _boundary_indices(ds)
    stock, fast = _stock_then_fast(ds, indices)
    _assert_identical(stock, fast)
    assert {int(item["episode_index"]) for item in fast} == set(episodes)


def test_fast_query_decodes_only_the_queried_frames(synthetic_dataset, monkeypatch):
    """The speed-up itself: stock decodes the images of all 8 action rows too; the patch only the 1 + 2 asked."""
    ds = LeRobotDataset(
        synthetic_dataset.repo_id, root=synthetic_dataset.root, delta_timestamps=DELTA_TIMESTAMPS
    )
    calls = []
    decode = io_utils.pil_to_chw_tensor
    monkeypatch.setattr(io_utils, "pil_to_chw_tensor", lambda img: calls.append(1) or decode(img))
    middle = _boundary_indices(ds)[2]
    ds[middle]
    stock_decodes = len(calls)
    calls.clear()
    fast_query.enable_fast_action_query()
    ds[middle]
    # Current frame (1) + the image query (2 rows); stock adds the 8 action rows and the 2 state rows.
    assert (stock_decodes, len(calls)) == (1 + 2 + CHUNK + 2, 1 + 2)


def _video_dataset(root) -> LeRobotDataset:
    features = {
        "observation.images.cam": {
            "dtype": "video",
            "shape": (64, 64, 3),
            "names": ["height", "width", "channels"],
        },
        ACTION_KEY: {"dtype": "float32", "shape": (2,), "names": None},
    }
    ds = LeRobotDataset.create(
        "local/fast_query_video", fps=FPS, features=features, root=root, use_videos=True
    )
    rng = np.random.default_rng(0)
    for _ in range(2):
        for f in range(6):
            frame = np.full((64, 64, 3), 40 * f, dtype=np.uint8)
            ds.add_frame(
                {
                    "observation.images.cam": frame,
                    ACTION_KEY: rng.normal(size=2).astype(np.float32),
                    "task": "t",
                }
            )
        ds.save_episode()
    ds.finalize()
    return ds


def test_fast_query_leaves_video_keys_to_the_video_decoder(tmp_path):
    _video_dataset(tmp_path / "video")
    delta = {ACTION_KEY: [i / FPS for i in range(3)], "observation.images.cam": [-1 / FPS, 0.0]}
    ds = LeRobotDataset(
        "local/fast_query_video",
        root=tmp_path / "video",
        delta_timestamps=delta,
        video_backend=video_backend(),
    )
    assert ds.meta.video_keys == ["observation.images.cam"]
    query = {"observation.images.cam": [4, 5], ACTION_KEY: [4, 5, 5]}
    stock_query = ds.reader._query_hf_dataset(query)
    stock = _items(ds, [0, 5, 6, 11])
    fast_query.enable_fast_action_query()
    fast_result = ds.reader._query_hf_dataset(query)
    assert set(fast_result) == set(stock_query) == {ACTION_KEY}  # the video key is skipped, as upstream
    assert torch.equal(fast_result[ACTION_KEY], stock_query[ACTION_KEY])
    _assert_identical(stock, _items(ds, [0, 5, 6, 11]))


def test_enabling_twice_is_harmless_and_logged_once(caplog):
    stock = DatasetReader.__dict__["_query_hf_dataset"]
    with caplog.at_level(logging.INFO, logger=fast_query.__name__):
        assert fast_query.enable_fast_action_query()
        assert fast_query.enable_fast_action_query()
    assert DatasetReader._query_hf_dataset is fast_query._query_hf_dataset
    assert fast_query._original is stock  # not the patch itself, which would recurse
    assert len([r for r in caplog.records if "reads only the queried columns" in r.message]) == 1
    fast_query.disable_fast_action_query()
    assert DatasetReader.__dict__["_query_hf_dataset"] is stock
    assert "__reduce_ex__" not in DatasetReader.__dict__


def test_a_changed_upstream_method_is_refused_with_a_warning(monkeypatch, caplog):
    def _query_hf_dataset(self, query_indices):  # a different body: a LeRobot that changed the method
        return {}

    monkeypatch.setattr(DatasetReader, "_query_hf_dataset", _query_hf_dataset)
    with caplog.at_level(logging.WARNING, logger=fast_query.__name__):
        assert not fast_query.enable_fast_action_query()
    assert DatasetReader._query_hf_dataset is _query_hf_dataset
    assert "source differs from the LeRobot 0.6.1 code" in caplog.text


@pytest.mark.parametrize(("value", "enabled"), [(None, False), ("0", False), ("yes", False), ("1", True)])
def test_importing_lerobot_salt_enables_it_only_with_the_env_var(value, enabled, monkeypatch, caplog):
    """``lerobot-train`` imports the plugin (lerobot_policy_salt -> lerobot_salt): re-run that import's hook."""
    if value is None:
        monkeypatch.delenv(fast_query.ENV_VAR, raising=False)
    else:
        monkeypatch.setenv(fast_query.ENV_VAR, value)
    with caplog.at_level(logging.WARNING, logger=fast_query.__name__):
        importlib.reload(lerobot_salt)
    assert fast_query.is_enabled() is enabled
    assert ("set it to 1" in caplog.text) is (value == "yes")


def _require_patched_worker(worker_id: int) -> None:
    if not fast_query.is_enabled():
        raise RuntimeError(f"DataLoader worker {worker_id} runs LeRobot's stock _query_hf_dataset")


def test_spawned_dataloader_workers_run_the_fast_query(synthetic_dataset, monkeypatch):
    """lerobot-train starts its workers with spawn: the patch must travel with the pickled reader."""
    monkeypatch.delenv(fast_query.ENV_VAR, raising=False)  # enabled in code: not through the inherited env
    ds = LeRobotDataset(
        synthetic_dataset.repo_id, root=synthetic_dataset.root, delta_timestamps=DELTA_TIMESTAMPS
    )
    indices = _boundary_indices(ds)[:6]
    stock = torch.utils.data.default_collate(_items(ds, indices))
    fast_query.enable_fast_action_query()
    loader = torch.utils.data.DataLoader(
        torch.utils.data.Subset(ds, indices),
        batch_size=len(indices),
        num_workers=1,
        multiprocessing_context="spawn",
        worker_init_fn=_require_patched_worker,
    )
    (batch,) = list(loader)
    _assert_identical([stock], [batch])
