import numpy as np
import pytest
import torch

from lerobot_salt.data.reading import Episode, load_episodes, split_episodes
from lerobot_salt.tokenizers.chunking import chunk_episode, collate_episodes
from lerobot_salt.tokenizers.normalization import ActionStats, normalize_actions


def _ramp(t_ep: int, d: int = 3) -> np.ndarray:
    return np.arange(t_ep * d, dtype=np.float32).reshape(t_ep, d)


# ------------------------------------------------------------------------------------------- chunk_episode
def test_partial_last_chunk_repeats_last_action_and_is_masked():
    a = _ramp(19)
    chunks, mask = chunk_episode(a, 8)
    assert chunks.shape == (3, 8, 3) and mask.shape == (3, 8) and mask.dtype == bool
    # Real steps come back in order, each exactly once.
    np.testing.assert_array_equal(chunks.reshape(-1, 3)[:19], a)
    # Steps 19..23 (chunk 2, steps 3..7) repeat the last action and are masked out.
    np.testing.assert_array_equal(chunks[2, 3:], np.repeat(a[-1:], 5, axis=0))
    np.testing.assert_array_equal(mask[:2], np.ones((2, 8), bool))
    np.testing.assert_array_equal(mask[2], [True, True, True, False, False, False, False, False])


def test_exact_multiple_has_no_padding_and_single_step_episode():
    chunks, mask = chunk_episode(_ramp(16), 8)
    assert chunks.shape == (2, 8, 3) and mask.all()
    chunks, mask = chunk_episode(_ramp(1), 8)
    assert chunks.shape == (1, 8, 3)
    np.testing.assert_array_equal(chunks[0], np.repeat(_ramp(1), 8, axis=0))
    np.testing.assert_array_equal(mask[0], [True] + [False] * 7)


@pytest.mark.parametrize("bad", [np.zeros((0, 7)), np.zeros(7), np.zeros((2, 3, 7))])
def test_chunk_episode_rejects_bad_shapes(bad):
    with pytest.raises(ValueError, match="non-empty"):
        chunk_episode(bad, 8)
    with pytest.raises(ValueError, match="chunk_size"):
        chunk_episode(np.zeros((4, 7)), 0)


# ------------------------------------------------------------------------------------------- split_episodes
def test_split_is_deterministic_disjoint_and_by_fraction():
    idx = list(range(30))
    train, val = split_episodes(idx, 0.1, 42)
    assert len(val) == 3 and len(train) == 27
    assert sorted(train + val) == idx and not set(train) & set(val)
    assert train == sorted(train) and val == sorted(val)
    # Order of the input does not matter; the seed does.
    assert split_episodes(idx[::-1], 0.1, 42) == (train, val)
    assert split_episodes(idx, 0.1, 43)[1] != val
    # Reference value: numpy's default_rng(42) permutation of 30 items starts with these three.
    assert val == sorted(np.random.default_rng(42).permutation(30)[:3].tolist())


def test_split_edge_cases():
    assert split_episodes([5], 0.1) == ([5], [])
    assert split_episodes([3, 9], 0.1)[1] != [] and len(split_episodes([3, 9], 0.1)[1]) == 1
    assert split_episodes(range(10), 0.0) == (list(range(10)), [])
    with pytest.raises(ValueError, match="unique"):
        split_episodes([1, 1, 2])
    with pytest.raises(ValueError, match="val_fraction"):
        split_episodes([1, 2], 1.0)


# ------------------------------------------------------------------------------------------- collate
def test_collate_normalizes_every_chunk_with_the_one_function():
    stats = ActionStats(
        q01=torch.tensor([0.0, -1.0, 0.0]), q99=torch.tensor([40.0, 100.0, 1.0]), gripper_dims=(2,)
    )
    eps = [Episode(7, _ramp(10), "a"), Episode(3, _ramp(17), "b")]
    for e in eps:  # dim 2 is a gripper: raw {0, 1} (a ramp there is now refused as off-convention)
        e.actions[:, 2] = np.arange(e.length) % 2
    batch = collate_episodes(eps, stats, 8)
    assert batch.chunks.shape == (2 + 3, 8, 3) and batch.chunks.dtype == torch.float32
    assert batch.episode_of_chunk.tolist() == [0, 0, 1, 1, 1]
    assert batch.chunk_pos.tolist() == [0, 1, 0, 1, 2]
    assert batch.tasks == ["a", "b"] and batch.episode_index == [7, 3]
    assert batch.num_episodes == 2 and batch.num_chunks == 5
    raw = torch.from_numpy(np.concatenate([chunk_episode(e.actions, 8)[0] for e in eps]))
    torch.testing.assert_close(batch.chunks, normalize_actions(raw, stats), rtol=0, atol=0)
    assert batch.step_mask.sum().item() == 27
    moved = batch.to("cpu")
    assert torch.equal(moved.chunks, batch.chunks) and moved.tasks == batch.tasks


def test_collate_rejects_wrong_dim_and_empty():
    stats = ActionStats(q01=-torch.ones(7), q99=torch.ones(7))
    with pytest.raises(ValueError, match=r"episode 4: .*action_dim=7"):
        collate_episodes([Episode(4, _ramp(9, 3), "x")], stats, 8)
    with pytest.raises(ValueError, match="at least one"):
        collate_episodes([], stats, 8)


# ------------------------------------------------------------------------------------------- load_episodes
def test_load_episodes_reads_exact_actions_and_tasks(action_dataset):
    root, raw = action_dataset
    eps = load_episodes("local/bridge_like", root, action_dim=7)
    assert [e.index for e in eps] == list(range(len(raw)))
    for ep, (task, actions) in zip(eps, raw, strict=True):
        assert ep.task == task and ep.actions.dtype == np.float32
        np.testing.assert_array_equal(ep.actions, actions)
    sub = load_episodes("local/bridge_like", root, episodes=[5, 2])
    assert [e.index for e in sub] == [2, 5]
    np.testing.assert_array_equal(sub[1].actions, raw[5][1])


def test_load_episodes_errors(action_dataset, tmp_path):
    root, _ = action_dataset
    with pytest.raises(ValueError, match=r"no 'nope' feature.*'action'.*'observation.state'"):
        load_episodes("local/bridge_like", root, action_key="nope")
    with pytest.raises(ValueError, match=r"dimension 7 .* action_dim=6"):
        load_episodes("local/bridge_like", root, action_dim=6)
    with pytest.raises(ValueError, match=r"episodes \[99\] not found"):
        load_episodes("local/bridge_like", root, episodes=[1, 99])
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "file.txt").write_text("x")
    with pytest.raises(ValueError, match="not a LeRobotDataset"):
        load_episodes("local/junk", tmp_path / "junk")


def test_load_episodes_without_data_files_is_both_error_kinds(action_dataset, tmp_path):
    import shutil

    from lerobot_salt.data.reading import MissingDataFilesError

    root, _ = action_dataset
    copy = tmp_path / "no_data"
    shutil.copytree(root / "meta", copy / "meta")
    # FileNotFoundError for the CLIs' one-line errors, ValueError as load_episodes raised before the merge.
    with pytest.raises(MissingDataFilesError, match="no data files under data/") as err:
        load_episodes("local/bridge_like", copy)
    assert isinstance(err.value, FileNotFoundError) and isinstance(err.value, ValueError)


def test_reading_names_moved_from_chunking_keep_working():
    import lerobot_salt.data.reading as reading
    import lerobot_salt.data.verbs as verbs
    import lerobot_salt.tokenizers.chunking as chunking

    for name in ("Episode", "INDEX_COLUMNS", "check_dataset_dir", "load_episodes", "split_episodes"):
        assert getattr(chunking, name) is getattr(reading, name), name
    assert verbs.episode_instructions is reading.episode_instructions


def _tiny_dataset(root, n_episodes, bad=None):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {"action": {"dtype": "float32", "shape": (7,), "names": None}}
    ds = LeRobotDataset.create("local/tiny", fps=5, features=features, root=root, use_videos=False)
    for e in range(n_episodes):
        for f in range(5):
            a = np.full(7, 0.1 * f, dtype=np.float32)
            if bad == (e, f):
                a[2] = np.nan
            ds.add_frame({"action": a, "task": "wipe"})
        ds.save_episode()
    ds.finalize()
    return root


def test_load_episodes_names_episode_and_frame_of_nan(tmp_path):
    root = _tiny_dataset(tmp_path / "nan", 3, bad=(1, 3))
    with pytest.raises(ValueError, match=r"non-finite 'action' in episode 1, frame 3"):
        load_episodes("local/tiny", root)


def test_load_episodes_empty_dataset(tmp_path):
    root = _tiny_dataset(tmp_path / "empty", 0)
    with pytest.raises(ValueError, match="no episodes"):
        load_episodes("local/tiny", root)


def test_evenly_spaced_keeps_all_or_cap_positions_first_and_last_included():
    from lerobot_salt.tokenizers.chunking import evenly_spaced

    pos = evenly_spaced(torch.tensor([10, 3, 8, 1]), 4)  # (E, M) with M = min(max n, cap) = 4
    assert pos.shape == (4, 4) and pos.dtype == torch.int64
    assert pos[0].tolist() == [0, 3, 6, 9]  # 10 -> 4: k * 9 / 3
    assert pos[1, :3].tolist() == [0, 1, 2]  # 3 <= cap: all kept
    assert pos[2].tolist() == [0, 2, 5, 7]  # 8 -> 4: k * 7 / 3 = 0, 2.33, 4.67, 7 rounded
    assert pos[3, :1].tolist() == [0]
    assert evenly_spaced(torch.tensor([8]), 3)[0].tolist() == [0, 4, 7]  # 3.5 rounds half up
    assert evenly_spaced(torch.tensor([5]), 1)[0].tolist() == [0]
    big = evenly_spaced(torch.tensor([10**9 + 1]), 3)[0].tolist()
    assert big == [0, 5 * 10**8, 10**9]  # integer arithmetic: exact far beyond float32
