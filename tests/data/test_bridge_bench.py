"""benchmarks/bench_convert_bridge.py's release at another shape: its ``tf.train.Example`` writer, the reshaped
episodes (steps played forward and backward, views resized) and the conversion of such a release."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from lerobot_salt.data.bridge import BridgeConvertConfig, convert_rlds, decode_jpeg
from lerobot_salt.data.rlds import iter_tfrecord, load_rlds_layout, parse_example
from tests.data.test_bridge import ref_decode, sample_records

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

import bench_convert_bridge as bench  # noqa: E402


def test_encode_example_is_the_inverse_of_parse_example_and_protobuf_reads_it():
    for data in sample_records()[:3]:
        example = parse_example(data)
        again = bench.encode_example(example)
        for parsed in (parse_example(again), ref_decode(again)):  # ours, and protobuf's own parser
            assert sorted(parsed) == sorted(example)
            for key, values in example.items():
                if isinstance(values, list):
                    assert list(parsed[key]) == values, key
                else:
                    np.testing.assert_array_equal(parsed[key], values, err_msg=key)
    negative = {"x": np.array([-1, 2**40], dtype=np.int64), "f": np.array([1.5, -0.25], dtype=np.float32)}
    back = ref_decode(bench.encode_example(negative))
    np.testing.assert_array_equal(back["x"], negative["x"])
    np.testing.assert_array_equal(back["f"], negative["f"])


def test_reshaped_record_plays_steps_forward_and_backward_with_resized_views():
    data = sample_records()[0]
    example, reshaped = parse_example(data), parse_example(bench.reshaped_record(data, steps=13, size=32))
    order = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 8, 7, 6]
    np.testing.assert_array_equal(
        reshaped["steps/observation/state"].reshape(13, 7),
        example["steps/observation/state"].reshape(10, 7)[order],
    )
    np.testing.assert_array_equal(
        reshaped["steps/action"].reshape(13, 7), example["steps/action"].reshape(10, 7)[order]
    )
    assert reshaped["steps/language_instruction"] == [example["steps/language_instruction"][i] for i in order]
    assert reshaped["steps/is_first"].tolist() == [1] + [0] * 12
    assert reshaped["steps/is_last"].tolist() == [0] * 12 + [1]
    frames = [decode_jpeg(j) for j in reshaped["steps/observation/image_0"]]
    assert all(f.shape == (32, 32, 3) for f in frames)
    assert np.array_equal(frames[8], frames[10]) and not np.array_equal(frames[8], frames[9])
    assert not any(decode_jpeg(j).any() for j in reshaped["steps/observation/image_3"])  # black stays black
    assert reshaped["episode_metadata/file_path"] == example["episode_metadata/file_path"]


def test_scaled_release_links_the_sample_shard_at_its_own_shape(tmp_path):
    raw = bench.scaled_release(tmp_path / "raw", shards=2, steps=10, size=64)
    layout = load_rlds_layout(raw)
    assert [n for _, n in layout.shards["train"]] == [25, 25]
    for path, _ in layout.shards["train"]:
        assert path.read_bytes() == bench.SAMPLE.joinpath(bench.SHARD).read_bytes()


def test_scaled_release_at_another_shape_converts_to_it(tmp_path):
    raw = bench.scaled_release(tmp_path / "raw", shards=1, steps=5, size=32)
    layout = load_rlds_layout(raw)
    assert all(tuple(s) == (32, 32, 3) for s in layout.views.values())
    assert len(list(iter_tfrecord(layout.shards["train"][0][0]))) == 25
    summary = convert_rlds(
        BridgeConvertConfig(raw_dir=raw, output_dir=tmp_path / "out", cameras=["image_0"], use_videos=False)
    )
    assert (summary.episodes, summary.frames) == (25, 25 * 3)
    info = json.loads((tmp_path / "out" / "meta" / "info.json").read_text())
    assert info["features"]["observation.images.image_0"]["shape"] == [32, 32, 3]


def test_projection_divides_the_conversion_by_the_cores_and_keeps_the_merge_serial():
    cfg = bench.BenchConfig(release_episodes=1000, release_frames_per_episode=36)
    result = {"frames": 100, "frames_per_episode": 35.0, "cpu_s": {"convert": 10.0, "merge": 1.0}}
    out = bench.projection(cfg, result)
    assert (out["convert_cpu_ms_per_frame"], out["merge_cpu_ms_per_frame"]) == (100.0, 10.0)
    frames = 1000 * 36
    assert out["hours_by_cores"][1] == round(frames * 0.11 / 3600, 1) == 1.1
    assert out["hours_by_cores"][16] == round(frames * (0.1 / 16 + 0.01) / 3600, 1) == 0.2


def test_in_fresh_process_returns_the_childs_result_and_counts_its_cpu_alone():
    import os

    assert bench.in_fresh_process(lambda: {"pid": os.getpid()})["pid"] != os.getpid()
    with pytest.raises(RuntimeError, match="measurement process failed"):
        bench.in_fresh_process(lambda: 1 / 0)
