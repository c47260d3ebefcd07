"""BridgeV2 RLDS -> LeRobotDataset: reader, relabelling, conversion, bad input, resume, the v2.1 Hub path.

Reference values come from an independent decoder: protobuf's own parser, driven by a ``tf.train.Example``
descriptor built here, reads the shared sample's records (written by TensorFlow, CRCs included).
"""

import hashlib
import json
import logging
import os
import shutil
from io import BytesIO
from pathlib import Path

import draccus
import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from PIL import Image

from lerobot_salt.data import bridge
from lerobot_salt.data.bridge import BridgeConvertConfig, binarize_gripper, convert_rlds
from lerobot_salt.data.bridge_v21 import check_bridge_keys, convert_lerobot_v21, rename_features
from lerobot_salt.data.rlds import crc32c, iter_tfrecord, load_rlds_layout, masked_crc32c, parse_example

SAMPLE = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "bridge_rlds_sample" / "1.0.0"
TRAIN_SHARD = SAMPLE / "bridge_dataset-train.tfrecord-00000-of-00001"
# What tensorflow-datasets 4.9.10 (TF 2.22) returns for the sample: sha256 of every decoded frame, train ep. 0.
TFDS_REFERENCE = SAMPLE.parent / "tfds_reference"
CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "bridge"


# ----------------------------------------------------------------------------------------------------------
# Independent reference: protobuf's parser with a hand-built tf.train.Example descriptor.
# ----------------------------------------------------------------------------------------------------------
def _example_class():
    fdp = descriptor_pb2.FileDescriptorProto(name="ref_example.proto", package="ref", syntax="proto3")
    f = descriptor_pb2.FieldDescriptorProto
    rep, opt = f.LABEL_REPEATED, f.LABEL_OPTIONAL
    for name, ftype in (
        ("BytesList", f.TYPE_BYTES),
        ("FloatList", f.TYPE_FLOAT),
        ("Int64List", f.TYPE_INT64),
    ):
        fdp.message_type.add(name=name).field.add(name="value", number=1, type=ftype, label=rep)
    feature = fdp.message_type.add(name="Feature")
    for i, name in enumerate(("bytes_list", "float_list", "int64_list"), 1):
        kind = name.title().replace("_", "")
        feature.field.add(name=name, number=i, type=f.TYPE_MESSAGE, label=opt, type_name=f".ref.{kind}")
    features = fdp.message_type.add(name="Features")
    entry = features.nested_type.add(name="FeatureEntry")
    entry.options.map_entry = True
    entry.field.add(name="key", number=1, type=f.TYPE_STRING, label=opt)
    entry.field.add(name="value", number=2, type=f.TYPE_MESSAGE, label=opt, type_name=".ref.Feature")
    features.field.add(
        name="feature", number=1, type=f.TYPE_MESSAGE, label=rep, type_name=".ref.Features.FeatureEntry"
    )
    fdp.message_type.add(name="Example").field.add(
        name="features", number=1, type=f.TYPE_MESSAGE, label=opt, type_name=".ref.Features"
    )
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("ref.Example"))


Example = _example_class()


def ref_decode(data: bytes) -> dict:
    out = {}
    for key, feat in Example.FromString(data).features.feature.items():
        if feat.HasField("bytes_list"):
            out[key] = list(feat.bytes_list.value)
        elif feat.HasField("float_list"):
            out[key] = np.array(feat.float_list.value, dtype=np.float32)
        else:
            out[key] = np.array(feat.int64_list.value, dtype=np.int64)
    return out


def sha256(image: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(image, dtype=np.uint8).tobytes()).hexdigest()


def tfds_reference() -> dict:
    return json.loads((TFDS_REFERENCE / "tfds_reference.json").read_text())["splits"]


def sample_records(split: str = "train") -> list[bytes]:
    """The sample's records of ``split``, framed bytes read without any CRC logic of ours."""
    shard = SAMPLE / f"bridge_dataset-{split}.tfrecord-00000-of-00001"
    raw, records, pos = shard.read_bytes(), [], 0
    while pos < len(raw):
        length = int.from_bytes(raw[pos : pos + 8], "little")
        records.append(raw[pos + 12 : pos + 12 + length])
        pos += 16 + length
    return records


def write_shard(path: Path, records: list[bytes]) -> None:
    with open(path, "wb") as f:
        for data in records:
            header = len(data).to_bytes(8, "little")
            f.write(header + masked_crc32c(header).to_bytes(4, "little"))
            f.write(data + masked_crc32c(data).to_bytes(4, "little"))


def make_raw_dir(root: Path, shards: list[list[bytes]], split: str = "train") -> Path:
    """An RLDS release folder with the sample's features.json and the given shards of records."""
    root.mkdir(parents=True)
    shutil.copy(SAMPLE / "features.json", root / "features.json")
    info = json.loads((SAMPLE / "dataset_info.json").read_text())
    info["splits"] = [{"name": split, "shardLengths": [str(len(s)) for s in shards]}]
    (root / "dataset_info.json").write_text(json.dumps(info))
    for i, records in enumerate(shards):
        write_shard(root / f"bridge_dataset-{split}.tfrecord-{i:05d}-of-{len(shards):05d}", records)
    return root


def edited(data: bytes, **changes) -> bytes:
    """Re-encode a record with features replaced (value None deletes the feature)."""
    example = Example.FromString(data)
    for key, value in changes.items():
        if value is None:
            del example.features.feature[key]
        else:
            feat = example.features.feature[key]
            feat.Clear()
            feat.bytes_list.value.extend(value)
    return example.SerializeToString()


def with_floats(data: bytes, key: str, values: np.ndarray) -> bytes:
    """Re-encode a record with the float feature ``key`` replaced by ``values`` (flattened)."""
    example = Example.FromString(data)
    feat = example.features.feature[key]
    feat.Clear()
    feat.float_list.value.extend(np.asarray(values, dtype=np.float32).ravel().tolist())
    return example.SerializeToString()


def bitwise_crc32c(data: bytes) -> int:
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0x82F63B78 if crc & 1 else 0)
    return crc ^ 0xFFFFFFFF


def load(root: Path):
    from lerobot.datasets import LeRobotDataset

    return LeRobotDataset("local/bridge", root=root)


def frames_of(ds) -> dict[int, dict[str, np.ndarray]]:
    """Actions, states and tasks per episode, read from the parquet columns."""
    table = ds.hf_dataset.with_format(None)
    cols = table.select_columns(["episode_index", "action", "observation.state", "task_index"])[:]
    tasks = {int(i): t for t, i in ds.meta.tasks["task_index"].items()}
    out = {}
    for e in sorted(set(cols["episode_index"])):
        rows = [i for i, x in enumerate(cols["episode_index"]) if x == e]
        out[e] = {
            "action": np.array([cols["action"][i] for i in rows], dtype=np.float32),
            "state": np.array([cols["observation.state"][i] for i in rows], dtype=np.float32),
            "task": [tasks[cols["task_index"][i]] for i in rows],
        }
    return out


# ----------------------------------------------------------------------------------------------------------
# Reader.
# ----------------------------------------------------------------------------------------------------------
def test_crc32c_matches_check_value_and_bitwise_reference():
    assert crc32c(b"123456789") == 0xE3069283  # RFC 3720 / iSCSI check value
    assert crc32c(b"") == 0
    rng = np.random.default_rng(0)
    for n in (1, 4095, 4096, 4097, 70_001):  # both the byte loop and the blocked numpy path
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert crc32c(data) == bitwise_crc32c(data), n


def test_sample_shard_crcs_verify_and_examples_match_protobuf():
    records = list(iter_tfrecord(TRAIN_SHARD))
    assert [r.index for r in records] == list(range(25))
    assert all(r.error is None for r in records)  # CRCs written by TensorFlow agree with ours
    for ours, raw in zip(records, sample_records(), strict=True):
        assert ours.data == raw
        mine, ref = parse_example(ours.data), ref_decode(raw)
        assert sorted(mine) == sorted(ref)
        for key in ref:
            if isinstance(ref[key], list):
                assert mine[key] == ref[key], key
            else:
                np.testing.assert_array_equal(mine[key], ref[key], err_msg=key)


def test_layout_reads_splits_views_and_names_missing_features(tmp_path):
    layout = load_rlds_layout(SAMPLE.parent)  # the version folder is found below the dataset folder
    assert {k: [(p.name, n) for p, n in v] for k, v in layout.shards.items()} == {
        "train": [("bridge_dataset-train.tfrecord-00000-of-00001", 25)],
        "val": [("bridge_dataset-val.tfrecord-00000-of-00001", 25)],
    }
    assert layout.views == {f"image_{k}": (64, 64, 3) for k in range(4)}
    broken = make_raw_dir(tmp_path / "raw", [[]])
    features = json.loads((broken / "features.json").read_text())
    steps = features["featuresDict"]["features"]["steps"]["sequence"]["feature"]["featuresDict"]["features"]
    del steps["action"]
    (broken / "features.json").write_text(json.dumps(features))
    with pytest.raises(ValueError, match="'steps/action' is missing"):
        load_rlds_layout(broken)


def test_binarize_gripper_follows_octo_scan():
    g = np.array([1.0, 0.97, 0.5, 0.02, 0.3, 0.99, 0.6], dtype=np.float32)
    # reversed scan from carry = g[-1]: 0.6 stays (trailing in-between), 0.3 -> next decided (1), 0.5 -> 0
    np.testing.assert_array_equal(binarize_gripper(g), np.array([1, 1, 0, 0, 1, 1, 0.6], dtype=np.float32))


# ----------------------------------------------------------------------------------------------------------
# Conversion of the real sample (once for the module: ~10-20 s on 2 cores).
# ----------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def raw_sample(tmp_path_factory):
    out = tmp_path_factory.mktemp("bridge") / "sample_raw"
    summary = convert_rlds(
        BridgeConvertConfig(raw_dir=SAMPLE, output_dir=out, action_mode="raw", use_videos=False)
    )
    return out, summary


def test_converted_sample_equals_tfrecord_values(raw_sample):
    out, summary = raw_sample
    assert (summary.episodes, summary.frames, summary.distinct_instructions, summary.blank_instructions) == (
        25, 250, 4, 0
    )  # fmt: skip
    assert summary.skipped == {} and summary.blank_views == {"image_3": 25}  # the sample has no 4th view
    assert json.loads((out / bridge.SUMMARY_FILE).read_text())["frames"] == 250
    assert not out.with_name(out.name + ".parts").exists()
    ds = load(out)
    assert ds.fps == 5 and ds.meta.robot_type == "widowx" and ds.num_episodes == 25
    assert ds.meta.features["action"]["names"] == ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]
    refs = [ref_decode(r) for r in sample_records()]
    frames = frames_of(ds)
    episodes = ds.meta.episodes
    for e, ref in enumerate(refs):  # episodes keep the shard's record order
        np.testing.assert_array_equal(frames[e]["action"], ref["steps/action"].reshape(-1, 7))
        np.testing.assert_array_equal(frames[e]["state"], ref["steps/observation/state"].reshape(-1, 7))
        assert frames[e]["task"] == [b.decode() for b in ref["steps/language_instruction"]]
        assert episodes[e]["bridge/file_path"] == ref["episode_metadata/file_path"][0].decode()
        assert episodes[e]["bridge/episode_id"] == int(ref["episode_metadata/episode_id"][0])
        assert episodes[e]["bridge/record_index"] == e
    tfds = tfds_reference()["train"]
    for idx in (0, 37, 249):  # images read through LeRobotDataset are the pixels TFDS decodes
        item = ds[idx]
        e, t = int(item["episode_index"]), int(item["frame_index"])
        for k in range(4):
            got = (
                (item[f"observation.images.image_{k}"].permute(1, 2, 0).numpy() * 255)
                .round()
                .astype(np.uint8)
            )
            assert sha256(got) == tfds[e]["image_sha256"][f"image_{k}"][t], (e, t, k)


def stored_frames(root: Path) -> dict[tuple[int, int, str], np.ndarray]:
    """Every image the converted dataset stores, PNG-decoded: (episode, frame, view) -> uint8 (H, W, 3)."""
    import pyarrow.parquet as pq

    out = {}
    for path in sorted((root / "data").glob("*/*.parquet")):
        table = pq.read_table(path).to_pydict()
        views = [k for k in table if k.startswith("observation.images.")]
        for row, (e, t) in enumerate(zip(table["episode_index"], table["frame_index"], strict=True)):
            for key in views:
                image = Image.open(BytesIO(table[key][row]["bytes"]))
                out[(e, t, key.rsplit(".", 1)[-1])] = np.asarray(image)
    return out


def test_default_decoder_reproduces_tfds_pixels_on_every_frame(raw_sample):
    out, _ = raw_sample
    tfds = tfds_reference()["train"]
    frames = stored_frames(out)
    assert len(frames) == 25 * 10 * 4
    for (e, t, view), image in frames.items():
        assert image.shape == (64, 64, 3) and image.dtype == np.uint8
        assert sha256(image) == tfds[e]["image_sha256"][view][t], (e, t, view)
    whole = np.load(TFDS_REFERENCE / "train_ep000.npz")
    for k in range(4):
        np.testing.assert_array_equal(
            np.stack([frames[(0, t, f"image_{k}")] for t in range(10)]), whole[f"image_{k}"]
        )
    episode0 = frames_of(load(out))[0]
    np.testing.assert_array_equal(episode0["action"], whole["action"])
    np.testing.assert_array_equal(episode0["state"], whole["state"])


def test_decoders_on_the_val_split_tfds_identical_pil_not():
    tfds = tfds_reference()["val"]
    same = {"tfds": 0, "pil": 0}
    for e, data in enumerate(sample_records("val")):
        ref = ref_decode(data)
        assert ref["steps/language_instruction"][0].decode() == tfds[e]["instruction"]
        for view, hashes in tfds[e]["image_sha256"].items():
            for t, expected in enumerate(hashes):
                jpeg = ref[f"steps/observation/{view}"][t]
                for decoder in same:
                    same[decoder] += sha256(bridge.decode_jpeg(jpeg, decoder)) == expected
                np.testing.assert_array_equal(
                    bridge.decode_jpeg(jpeg, "pil"), np.asarray(Image.open(BytesIO(jpeg)))
                )
    # PIL agrees only on image_3, which is all black in the sample (25 episodes x 10 steps)
    assert same == {"tfds": 1000, "pil": 250}


def test_pil_decoder_is_an_option_and_is_recorded_for_resume(tmp_path):
    records = sample_records()[:2]
    raw = make_raw_dir(tmp_path / "raw", [records])
    cfg = BridgeConvertConfig(
        raw_dir=raw, output_dir=tmp_path / "out", cameras=["image_0"], jpeg_decoder="pil", use_videos=False
    )
    cfg.keep_parts = True
    convert_rlds(cfg)
    frames = stored_frames(tmp_path / "out")
    for e, data in enumerate(records):
        for t in range(8):  # bridge_orig: frame t shows step t + 1
            jpeg = ref_decode(data)["steps/observation/image_0"][t + 1]
            np.testing.assert_array_equal(frames[(e, t, "image_0")], np.asarray(Image.open(BytesIO(jpeg))))
    shutil.rmtree(tmp_path / "out")
    with pytest.raises(ValueError, match="other options"):  # parts decoded by PIL are not mixed with TFDS's
        convert_rlds(
            BridgeConvertConfig(
                raw_dir=raw, output_dir=tmp_path / "out", cameras=["image_0"], use_videos=False
            )
        )
    with pytest.raises(ValueError, match="did you mean 'tfds'"):
        BridgeConvertConfig(jpeg_decoder="tfsd")


def test_converted_sample_feeds_the_tokenizer_episode_loader(raw_sample):
    from lerobot_salt.tokenizers.chunking import load_episodes

    out, _ = raw_sample
    episodes = load_episodes("local/bridge", root=out, action_dim=7)
    refs = [ref_decode(r) for r in sample_records()]
    assert len(episodes) == 25
    for ep, ref in zip(episodes, refs, strict=True):
        np.testing.assert_array_equal(np.asarray(ep.actions), ref["steps/action"].reshape(-1, 7))


def test_converted_sample_feeds_the_tokenizer_cli(raw_sample, tmp_path, monkeypatch):
    import sys

    from lerobot_salt.scripts import train_tokenizer
    from lerobot_salt.tokenizers.base import ActionTokenizer

    out, _ = raw_sample
    argv = [
        "lerobot-salt-train-tokenizer", f"--config_path={CONFIGS.parent / 'tokenizer' / 'bin.json'}",
        "--dataset.repo_id=local/bridge", f"--dataset.root={out}", f"--output_dir={tmp_path / 'bin'}",
    ]  # fmt: skip
    monkeypatch.setattr(sys, "argv", argv)
    train_tokenizer.train_tokenizer()
    metrics = json.loads((tmp_path / "bin" / "metrics.json").read_text())
    assert metrics["heldout"]["valid_fraction"] == 1.0
    assert ActionTokenizer.from_pretrained(tmp_path / "bin" / "tokenizer").config.type == "bin"


def test_bridge_orig_relabels_with_state_deltas(tmp_path):
    records = sample_records()[:3]
    raw = make_raw_dir(tmp_path / "raw", [records])
    summary = convert_rlds(BridgeConvertConfig(raw_dir=raw, output_dir=tmp_path / "out", cameras=[]))
    assert (summary.episodes, summary.frames) == (3, 24)  # 10 steps -> 8 frames
    frames = frames_of(load(tmp_path / "out"))
    for e, data in enumerate(records):
        ref = ref_decode(data)
        s, a = ref["steps/observation/state"].reshape(-1, 7), ref["steps/action"].reshape(-1, 7)
        np.testing.assert_allclose(frames[e]["action"][:, :6], s[2:, :6] - s[1:-1, :6], rtol=0, atol=1e-7)
        np.testing.assert_array_equal(frames[e]["action"][:, 6], binarize_gripper(a[1:, 6])[:-1])
        np.testing.assert_array_equal(frames[e]["state"], s[1:-1])
        assert set(np.unique(frames[e]["action"][:, 6])) <= {0.0, 1.0}


# ----------------------------------------------------------------------------------------------------------
# Blank instructions, bad input.
# ----------------------------------------------------------------------------------------------------------
def test_blank_instructions_are_counted_and_dropped_on_request(tmp_path):
    records = sample_records()[:3]
    records[1] = edited(records[1], **{"steps/language_instruction": [b""] * 10})
    raw = make_raw_dir(tmp_path / "raw", [records])
    cfg = BridgeConvertConfig(
        raw_dir=raw, output_dir=tmp_path / "out", cameras=[], keep_blank_instructions=False
    )
    summary = convert_rlds(cfg)
    assert (summary.episodes, summary.blank_instructions, summary.skipped) == (2, 1, {"blank instruction": 1})
    assert load(tmp_path / "out").meta.episodes["bridge/record_index"] == [0, 2]


def test_corrupt_record_names_file_and_index_or_is_skipped(tmp_path):
    records = sample_records()[:3]
    raw = make_raw_dir(tmp_path / "raw", [records])
    shard = next(raw.glob("*.tfrecord-*"))
    blob = bytearray(shard.read_bytes())
    blob[16 + len(records[0]) + 12 + 500] ^= 0xFF  # a byte inside record 1's payload
    shard.write_bytes(bytes(blob))
    flagged = [r.index for r in iter_tfrecord(shard) if r.error]
    assert flagged == [1]
    cfg = BridgeConvertConfig(raw_dir=raw, output_dir=tmp_path / "out", cameras=[])
    with pytest.raises(ValueError, match=rf"{shard.name} record 1 .*data CRC mismatch"):
        convert_rlds(cfg)
    cfg.skip_corrupt_records = True
    summary = convert_rlds(cfg)
    assert (summary.episodes, summary.skipped) == (2, {"data CRC mismatch (corrupt record)": 1})


def test_truncated_shard_names_file_and_index(tmp_path):
    records = sample_records()[:3]
    raw = make_raw_dir(tmp_path / "raw", [records])
    shard = next(raw.glob("*.tfrecord-*"))
    shard.write_bytes(shard.read_bytes()[: -(len(records[2]) // 2)])  # cut inside record 2
    assert [(r.index, (r.error or "")[:15]) for r in iter_tfrecord(shard)] == [
        (0, ""), (1, ""), (2, "truncated shard")
    ]  # fmt: skip
    cfg = BridgeConvertConfig(raw_dir=raw, output_dir=tmp_path / "out", cameras=[])
    with pytest.raises(ValueError, match=rf"{shard.name} record 2 .*truncated shard"):
        convert_rlds(cfg)
    # cut at a record boundary: the count declared in dataset_info.json exposes it
    write_shard(shard, records[:2])
    with pytest.raises(ValueError, match=r"truncated shard: 2 records, dataset_info.json declares 3"):
        convert_rlds(cfg)


def test_nonfinite_actions_and_states_are_rejected_or_skipped(tmp_path):
    records = sample_records()[:3]
    action = ref_decode(records[1])["steps/action"].reshape(-1, 7)
    action[3, 2] = np.nan
    state = ref_decode(records[2])["steps/observation/state"].reshape(-1, 7)
    state[0, 5] = -np.inf  # step 0: dropped by bridge_orig, still a corrupt record
    records[1] = with_floats(records[1], "steps/action", action)
    records[2] = with_floats(records[2], "steps/observation/state", state)
    raw = make_raw_dir(tmp_path / "raw", [records])
    cfg = BridgeConvertConfig(raw_dir=raw, output_dir=tmp_path / "out", cameras=[])
    shard = next(raw.glob("*.tfrecord-*")).name
    with pytest.raises(
        ValueError,
        match=rf"{shard} record 1 .*non-finite steps/action at step 3: .*nan.*--skip_corrupt_records",
    ):
        convert_rlds(cfg)
    cfg.action_mode = "raw"
    cfg.skip_corrupt_records = True
    shutil.rmtree(tmp_path / "out.parts")
    summary = convert_rlds(cfg)
    assert (summary.episodes, summary.skipped) == (1, {"non-finite action or state": 2})
    stats = json.loads((tmp_path / "out" / "meta" / "stats.json").read_text())
    expected = ref_decode(records[0])["steps/action"].reshape(-1, 7)
    np.testing.assert_allclose(stats["action"]["mean"], expected.mean(axis=0), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(stats["action"]["max"], expected.max(axis=0), rtol=1e-6)
    bridge.check_finite_stats(tmp_path / "out" / "meta" / "stats.json")


def test_nonfinite_stats_are_refused_on_write(tmp_path):
    path = tmp_path / "stats.json"
    path.write_text(json.dumps({"action": {"mean": [0.0, 1.0], "q01": [0.0, float("inf")]}}))
    with pytest.raises(ValueError, match=r"non-finite statistic action/q01"):
        bridge.check_finite_stats(path)
    path.write_text(json.dumps({"action": {"mean": [0.0, float("nan")]}}))
    with pytest.raises(ValueError, match=r"non-finite statistic action/mean"):
        bridge.check_finite_stats(path)


def test_undecodable_jpeg_names_shard_record_step_camera_or_is_skipped(tmp_path):
    records = sample_records()[:3]
    frames = ref_decode(records[1])["steps/observation/image_0"]
    frames[4] = b"not a jpeg" * 10
    records[1] = edited(records[1], **{"steps/observation/image_0": frames})
    frames = ref_decode(records[2])["steps/observation/image_1"]
    frames[5] = frames[5][: len(frames[5]) // 2]  # truncated
    records[2] = edited(records[2], **{"steps/observation/image_1": frames})
    raw = make_raw_dir(tmp_path / "raw", [records])
    shard = next(raw.glob("*.tfrecord-*")).name
    cfg = BridgeConvertConfig(
        raw_dir=raw, output_dir=tmp_path / "out", cameras=["image_0", "image_1"], use_videos=False
    )
    with pytest.raises(
        ValueError,
        match=rf"{shard} record 1 .* step 4 camera image_0: undecodable JPEG .*--skip_corrupt_records",
    ):
        convert_rlds(cfg)
    cfg.skip_corrupt_records = True
    summary = convert_rlds(cfg)
    assert (summary.episodes, summary.frames, summary.skipped) == (1, 8, {"undecodable JPEG": 2})
    assert load(tmp_path / "out").meta.episodes["bridge/record_index"] == [0]


def test_missing_feature_is_named(tmp_path):
    records = sample_records()[:2]
    records[1] = edited(records[1], **{"steps/observation/state": None})
    raw = make_raw_dir(tmp_path / "raw", [records])
    cfg = BridgeConvertConfig(raw_dir=raw, output_dir=tmp_path / "out", cameras=[], skip_corrupt_records=True)
    with pytest.raises(ValueError, match=r"record 1 .*feature 'steps/observation/state' is missing"):
        convert_rlds(cfg)


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_staging_left_by_an_interrupted_merge_is_removed_and_the_conversion_proceeds(tmp_path, monkeypatch):
    raw = make_raw_dir(tmp_path / "raw", [sample_records()[:2]])
    cfg = BridgeConvertConfig(raw_dir=raw, output_dir=tmp_path / "out", cameras=[])

    real = bridge.check_finite_stats

    def interrupted(path):
        if "out.tmp" in str(path):  # the merged dataset's check, not a part's
            raise KeyboardInterrupt
        real(path)

    monkeypatch.setattr(bridge, "check_finite_stats", interrupted)  # the run dies after the merge
    with pytest.raises(KeyboardInterrupt):
        convert_rlds(cfg)
    staging = tmp_path / "out.tmp"
    assert (staging / bridge.STAGING_MARKER).is_file() and (staging / "out" / "meta" / "info.json").is_file()
    assert not (tmp_path / "out").exists()
    monkeypatch.undo()
    summary = convert_rlds(cfg)
    assert not staging.exists() and summary.episodes == 2
    assert load(tmp_path / "out").num_episodes == 2
    assert not (tmp_path / "out" / bridge.STAGING_MARKER).exists()  # the marker stays with the staging folder


def test_an_output_dir_made_during_the_conversion_is_not_replaced(tmp_path, monkeypatch):
    raw = make_raw_dir(tmp_path / "raw", [sample_records()[:2]])
    cfg = BridgeConvertConfig(raw_dir=raw, output_dir=tmp_path / "out", cameras=[])
    real = bridge.check_finite_stats

    def someone_writes_the_output(path):
        if "out.tmp" in str(path):  # the merged dataset's check: the conversion is about to commit
            (tmp_path / "out").mkdir()
            (tmp_path / "out" / "theirs.txt").write_text("theirs")
        real(path)

    monkeypatch.setattr(bridge, "check_finite_stats", someone_writes_the_output)
    with pytest.raises(FileExistsError, match=r"out appeared during the conversion.*left in .*out\.tmp$"):
        convert_rlds(cfg)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["theirs.txt"]
    assert (tmp_path / "out.tmp" / "out" / "meta" / "info.json").is_file()  # the converted dataset, kept


def test_a_parts_folder_we_did_not_write_is_refused_and_left_untouched(tmp_path):
    """``<output_dir>.parts`` without the conversion's options file is not adopted (its unfinished shards would
    be removed, and the whole folder deleted after the merge)."""
    raw = make_raw_dir(tmp_path / "raw", [sample_records()[:1]])
    foreign = tmp_path / "out.parts"
    (foreign / "train-00000").mkdir(parents=True)
    (foreign / "train-00000" / "theirs.txt").write_text("theirs")
    before = _tree(foreign)
    cfg = BridgeConvertConfig(raw_dir=raw, output_dir=tmp_path / "out", cameras=[])
    with pytest.raises(FileExistsError, match=r"out\.parts exists and is not a conversion's shard folder"):
        convert_rlds(cfg)
    assert _tree(foreign) == before and not (tmp_path / "out").exists()
    (foreign / "train-00000" / "theirs.txt").unlink()
    (foreign / "train-00000").rmdir()  # an empty folder holds nothing to lose: the conversion proceeds
    convert_rlds(cfg)
    assert (tmp_path / "out" / "meta" / "info.json").is_file() and not foreign.exists()


@pytest.mark.parametrize("marker", [None, {"staging_for": "another_output"}])
def test_a_staging_folder_we_did_not_write_is_refused_and_left_untouched(tmp_path, marker):
    raw = make_raw_dir(tmp_path / "raw", [sample_records()[:1]])
    foreign = tmp_path / "out.tmp"
    (foreign / "meta").mkdir(parents=True)
    (foreign / "meta" / "info.json").write_text('{"theirs": 1}')
    if marker is not None:  # a marker written for another output is not ours either
        (foreign / bridge.STAGING_MARKER).write_text(json.dumps(marker))
    before = _tree(foreign)
    cfg = BridgeConvertConfig(raw_dir=raw, output_dir=tmp_path / "out", cameras=[])
    with pytest.raises(
        FileExistsError, match=r"out\.tmp exists and is not a staging folder.*refusing to delete"
    ):
        convert_rlds(cfg)
    assert _tree(foreign) == before
    assert (
        not (tmp_path / "out").exists() and not (tmp_path / "out.parts").exists()
    )  # refused before any work
    src = tmp_path / "bridge_v21"
    make_v21_dataset(src, np.random.default_rng(0))
    v21 = BridgeConvertConfig(source="lerobot_v21", raw_dir=src, output_dir=tmp_path / "out")
    with pytest.raises(FileExistsError, match=r"out\.tmp exists and is not a staging folder"):
        convert_lerobot_v21(v21)
    assert _tree(foreign) == before


def test_v21_staging_of_ours_is_removed_and_the_old_layouts_siblings_are_never_touched(tmp_path):
    src = tmp_path / "bridge_v21"
    make_v21_dataset(src, np.random.default_rng(1))
    failing = BridgeConvertConfig(source="lerobot_v21", raw_dir=src, output_dir=tmp_path / "v30")
    with pytest.raises(ValueError, match="lacks a 7-D 'action' feature"):
        convert_lerobot_v21(failing)  # leaves its marked staging folder, the converter's siblings inside
    assert (tmp_path / "v30.tmp" / bridge.STAGING_MARKER).is_file()
    assert sorted(p.name for p in (tmp_path / "v30.tmp").iterdir()) == [bridge.STAGING_MARKER, "v30"]
    # What an older lerobot-salt left beside the staging folder is not provably ours: never deleted.
    for name in ("v30.tmp_old", "v30.tmp_v30"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "keep.txt").write_text(name)
    rename = {"observation.images.primary": "observation.images.image_0", "actions": "action"}
    out = convert_lerobot_v21(
        BridgeConvertConfig(source="lerobot_v21", raw_dir=src, output_dir=tmp_path / "v30", rename_map=rename)
    )
    assert load(out).num_episodes == 2 and not (tmp_path / "v30.tmp").exists()
    for name in ("v30.tmp_old", "v30.tmp_v30"):
        assert (tmp_path / name / "keep.txt").read_text() == name


def test_options_are_validated_with_suggestions(tmp_path):
    with pytest.raises(ValueError, match="did you mean 'bridge_orig'"):
        BridgeConvertConfig(action_mode="bridge_org")
    with pytest.raises(ValueError, match="did you mean 'image_1'"):
        convert_rlds(BridgeConvertConfig(raw_dir=SAMPLE, output_dir=tmp_path / "o", cameras=["image1"]))
    (tmp_path / "exists").mkdir()
    with pytest.raises(FileExistsError, match="already exists"):
        convert_rlds(BridgeConvertConfig(raw_dir=SAMPLE, output_dir=tmp_path / "exists"))


# ----------------------------------------------------------------------------------------------------------
# Resume and parallel workers.
# ----------------------------------------------------------------------------------------------------------
def test_resume_keeps_finished_shards(tmp_path, monkeypatch, caplog):
    records = sample_records()[:4]
    raw = make_raw_dir(tmp_path / "raw", [records[:2], records[2:]])
    shard1 = sorted(raw.glob("*.tfrecord-*"))[1]
    good = shard1.read_bytes()
    shard1.write_bytes(good[:100])  # the second shard is broken: the first still finishes
    cfg = BridgeConvertConfig(raw_dir=raw, output_dir=tmp_path / "out", cameras=[])
    with pytest.raises(ValueError, match="truncated shard"):
        convert_rlds(cfg)
    assert (tmp_path / "out.parts" / "train-00000" / "shard_done.json").is_file()
    with pytest.raises(ValueError, match="other options"):
        convert_rlds(
            BridgeConvertConfig(raw_dir=raw, output_dir=tmp_path / "out", action_mode="raw", cameras=[])
        )

    shard1.write_bytes(good)
    calls = []
    real = bridge.convert_shard
    monkeypatch.setattr(bridge, "convert_shard", lambda *a: calls.append(a[2].name) or real(*a))
    with caplog.at_level(logging.INFO, logger="lerobot_salt.data.bridge"):
        summary = convert_rlds(cfg)
    assert calls == [shard1.name]  # only the unfinished shard was converted again
    assert "resuming: 1 of 2 shards" in caplog.text
    assert (summary.episodes, summary.frames) == (4, 32)
    assert (
        load(tmp_path / "out").meta.episodes["bridge/shard"]
        == ["bridge_dataset-train.tfrecord-00000-of-00002"] * 2 + [shard1.name] * 2
    )


def test_resume_converts_a_finished_shard_again_when_its_file_changed(tmp_path, monkeypatch, caplog):
    records = sample_records()[:6]

    def sources(root: Path) -> list[int]:
        """Which of ``records`` each output episode was converted from (by its states)."""
        states = [ref_decode(r)["steps/observation/state"].reshape(-1, 7)[1:-1] for r in records]
        return [
            next(k for k, s in enumerate(states) if np.array_equal(s, f["state"]))
            for _, f in sorted(frames_of(load(root)).items())
        ]

    raw = make_raw_dir(tmp_path / "raw", [records[:2], records[2:4]])
    shard0, shard1 = sorted(raw.glob("*.tfrecord-*"))
    shard1.write_bytes(shard1.read_bytes()[:100])
    cfg = BridgeConvertConfig(raw_dir=raw, output_dir=tmp_path / "out", cameras=[], keep_parts=True)
    with pytest.raises(ValueError, match="truncated shard"):
        convert_rlds(cfg)
    write_shard(shard1, records[2:4])
    calls = []
    real = bridge.convert_shard
    monkeypatch.setattr(bridge, "convert_shard", lambda *a: calls.append(a[2].name) or real(*a))

    # Same size (records swapped), a later mtime: the finished part of shard 0 is stale.
    before = shard0.stat()
    write_shard(shard0, [records[1], records[0]])
    os.utime(shard0, ns=(before.st_atime_ns, before.st_mtime_ns + 10**9))
    assert shard0.stat().st_size == before.st_size
    with caplog.at_level(logging.WARNING, logger="lerobot_salt.data.bridge"):
        convert_rlds(cfg)
    assert calls == [shard0.name, shard1.name]
    assert f"{shard0} changed since its part was converted" in caplog.text
    assert sources(tmp_path / "out") == [1, 0, 2, 3]

    # Other records (another size), the mtime the part recorded: size alone exposes the change.
    shutil.rmtree(tmp_path / "out")  # the kept parts resume into a new output
    recorded = shard0.stat().st_mtime_ns
    write_shard(shard0, records[4:6])
    os.utime(shard0, ns=(recorded, recorded))
    calls.clear()
    convert_rlds(cfg)
    assert calls == [shard0.name]  # shard 1 did not change: its part is reused
    assert sources(tmp_path / "out") == [4, 5, 2, 3]


_KILLED_CONVERSION = """
import sys, time
from pathlib import Path
from lerobot.datasets import LeRobotDataset
from lerobot_salt.data.bridge import BridgeConvertConfig, convert_rlds

raw, out, signal = map(Path, sys.argv[1:4])
real = LeRobotDataset.save_episode

def save_episode(self, *args, **kwargs):
    real(self, *args, **kwargs)
    if Path(self.root).name == "train-00001":  # one episode of shard 1 is on disk, its shard is not done
        signal.write_text("saved")
        time.sleep(600)

LeRobotDataset.save_episode = save_episode
convert_rlds(BridgeConvertConfig(raw_dir=raw, output_dir=out, cameras=["image_0"], use_videos=False))
"""


def dataset_files(root: Path) -> dict[str, bytes]:
    """Every file of a converted dataset but the conversion summary (it holds the wall time)."""
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and str(p.relative_to(root)) != bridge.SUMMARY_FILE
    }


@pytest.mark.slow
def test_kill_9_mid_shard_then_resume_is_bit_exact(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    records = sample_records()[:6]
    raw = make_raw_dir(tmp_path / "raw", [records[:2], records[2:4], records[4:]])
    convert_rlds(
        BridgeConvertConfig(raw_dir=raw, output_dir=tmp_path / "ref", cameras=["image_0"], use_videos=False)
    )

    out, flag = tmp_path / "out", tmp_path / "saved"
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_CONVERSION, str(raw), str(out), str(flag)])
    try:
        deadline = time.monotonic() + 300
        while not flag.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        assert flag.exists(), f"the conversion did not reach shard 1 (exit code {proc.poll()})"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    parts = tmp_path / "out.parts"
    assert (parts / "train-00000" / "shard_done.json").is_file()
    assert (parts / "train-00001").is_dir() and not (parts / "train-00001" / "shard_done.json").exists()
    assert not out.exists()

    summary = convert_rlds(
        BridgeConvertConfig(raw_dir=raw, output_dir=out, cameras=["image_0"], use_videos=False)
    )
    assert (summary.episodes, summary.frames) == (6, 48)
    ref, got = dataset_files(tmp_path / "ref"), dataset_files(out)
    assert sorted(got) == sorted(ref)
    for name in ref:
        if name == "meta/stats.json":  # LeRobot orders its keys by set iteration (the process's hash seed)
            assert json.loads(got[name]) == json.loads(ref[name])
        else:
            assert got[name] == ref[name], name


def test_parallel_workers_write_the_same_dataset(tmp_path):
    records = sample_records()[:4]
    raw = make_raw_dir(tmp_path / "raw", [records[:2], records[2:]])
    cfg = BridgeConvertConfig(
        raw_dir=raw, output_dir=tmp_path / "out", cameras=["image_0"], num_workers=2, use_videos=False
    )
    summary = convert_rlds(cfg)
    assert (summary.episodes, summary.frames) == (4, 32)
    frames = frames_of(load(tmp_path / "out"))
    for e, data in enumerate(records):  # shards merge in order, whichever worker finished first
        s = ref_decode(data)["steps/observation/state"].reshape(-1, 7)
        np.testing.assert_array_equal(frames[e]["state"], s[1:-1])


# ----------------------------------------------------------------------------------------------------------
# The LeRobot v2.1 path (IPEC-COMMUNITY/bridge_orig_lerobot layout), built locally.
# ----------------------------------------------------------------------------------------------------------
def make_v21_dataset(root: Path, rng) -> dict:
    """A two-episode LeRobot v2.1 dataset with foreign key names (an image view and 'actions')."""
    import datasets

    feats = {
        "observation.images.primary": {
            "dtype": "image",
            "shape": [8, 8, 3],
            "names": ["height", "width", "channels"],
        },
        "observation.state": {"dtype": "float32", "shape": [8], "names": None},
        "actions": {"dtype": "float32", "shape": [7], "names": None},
    }
    for name, dtype in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                        ("index", "int64"), ("task_index", "int64")):  # fmt: skip
        feats[name] = {"dtype": dtype, "shape": [1], "names": None}
    tasks, lengths, data = ["put carrot on plate", "open the drawer"], [3, 4], {}
    (root / "meta").mkdir(parents=True)
    hf_features = datasets.Features({
        "observation.images.primary": datasets.Image(),
        "observation.state": datasets.Sequence(datasets.Value("float32"), length=8),
        "actions": datasets.Sequence(datasets.Value("float32"), length=7),
        **{k: datasets.Value(feats[k]["dtype"]) for k in ("timestamp", "frame_index", "episode_index", "index", "task_index")},
    })  # fmt: skip
    stats_lines, start = [], 0
    for e, n in enumerate(lengths):
        images = rng.integers(0, 256, (n, 8, 8, 3), dtype=np.uint8)
        cols = {
            "observation.images.primary": [Image.fromarray(im) for im in images],
            "observation.state": rng.normal(size=(n, 8)).astype(np.float32),
            "actions": rng.normal(size=(n, 7)).astype(np.float32),
            "timestamp": np.arange(n, dtype=np.float32) / 5, "frame_index": np.arange(n),
            "episode_index": np.full(n, e), "index": np.arange(start, start + n), "task_index": np.full(n, e),
        }  # fmt: skip
        data[e] = {"images": images, "state": cols["observation.state"], "action": cols["actions"]}
        path = root / "data" / "chunk-000" / f"episode_{e:06d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        datasets.Dataset.from_dict({k: list(v) for k, v in cols.items()}, features=hf_features).to_parquet(
            path
        )
        stats = {}
        for key, values in cols.items():
            x = (
                images.transpose(0, 3, 1, 2) / 255.0
                if key.startswith("observation.images")
                else np.asarray(values, float)
            )
            axes = (0, 2, 3) if x.ndim == 4 else 0
            keep = x.ndim == 4
            stats[key] = {s: np.asarray(f(x, axis=axes, keepdims=keep)).reshape(-1 if x.ndim == 2 else (3, 1, 1) if keep else 1).tolist()
                          for s, f in (("min", np.min), ("max", np.max), ("mean", np.mean), ("std", np.std))}  # fmt: skip
            stats[key]["count"] = [n]
        stats_lines.append(json.dumps({"episode_index": e, "stats": stats}))
        start += n
    info = {
        "codebase_version": "v2.1", "robot_type": "widowx", "total_episodes": 2, "total_frames": 7,
        "total_tasks": 2, "total_videos": 0, "total_chunks": 1, "chunks_size": 1000, "fps": 5,
        "splits": {"train": "0:2"}, "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": None, "features": feats,
    }  # fmt: skip
    (root / "meta" / "info.json").write_text(json.dumps(info))
    (root / "meta" / "tasks.jsonl").write_text(
        "".join(json.dumps({"task_index": i, "task": t}) + "\n" for i, t in enumerate(tasks))
    )
    (root / "meta" / "episodes.jsonl").write_text(
        "".join(
            json.dumps({"episode_index": e, "tasks": [tasks[e]], "length": n}) + "\n"
            for e, n in enumerate(lengths)
        )
    )
    (root / "meta" / "episodes_stats.jsonl").write_text("\n".join(stats_lines) + "\n")
    return {"tasks": tasks, "data": data}


def test_v21_dataset_upgrades_with_lerobots_converter_and_renames_keys(tmp_path):
    src = tmp_path / "bridge_v21"
    expected = make_v21_dataset(src, np.random.default_rng(0))
    before = sorted(p.relative_to(src) for p in src.rglob("*"))
    rename = {"observation.images.primary": "observation.images.image_0", "actions": "action"}
    out = convert_lerobot_v21(
        BridgeConvertConfig(source="lerobot_v21", raw_dir=src, output_dir=tmp_path / "v30", rename_map=rename)
    )
    assert sorted(p.relative_to(src) for p in src.rglob("*")) == before  # the download is left as it was
    assert check_bridge_keys(out) == {
        "action": ["action"], "state": ["observation.state"], "images": ["observation.images.image_0"]
    }  # fmt: skip
    ds = load(out)
    assert ds.meta.info["codebase_version"] == "v3.0" and ds.num_episodes == 2
    assert set(ds.meta.stats) >= {"action", "observation.images.image_0"}
    for idx in range(len(ds)):
        item = ds[idx]
        e, t = int(item["episode_index"]), int(item["frame_index"])
        ref = expected["data"][e]
        np.testing.assert_array_equal(item["action"].numpy(), ref["action"][t])
        np.testing.assert_array_equal(item["observation.state"].numpy(), ref["state"][t])
        got = (item["observation.images.image_0"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        np.testing.assert_array_equal(got, ref["images"][t])
        assert item["task"] == expected["tasks"][e]


def test_v21_without_rename_map_says_which_keys_to_map(tmp_path):
    src = tmp_path / "bridge_v21"
    make_v21_dataset(src, np.random.default_rng(1))
    cfg = BridgeConvertConfig(source="lerobot_v21", raw_dir=src, output_dir=tmp_path / "v30")
    with pytest.raises(ValueError, match=r"lacks a 7-D 'action' feature.*'actions'.*rename_map"):
        convert_lerobot_v21(cfg)
    with pytest.raises(ValueError, match="did you mean 'actions'"):
        rename_features(tmp_path / "v30.tmp" / "v30", {"action_": "action"})  # the converted staging copy


def test_shipped_configs_parse():
    for path in sorted(CONFIGS.glob("*.json")):
        cfg = draccus.parse(BridgeConvertConfig, config_path=path, args=[])
        assert cfg.source in bridge.SOURCES, path
    cfg = draccus.parse(
        BridgeConvertConfig, config_path=CONFIGS / "sample_raw.json", args=["--num_workers=3"]
    )
    assert (cfg.action_mode, cfg.num_workers, os.fspath(cfg.raw_dir)) == (
        "raw",
        3,
        "../shared/data/bridge_rlds_sample/1.0.0",
    )


def test_moved_names_keep_their_old_import_path():
    """The v2.1 path and crc32c moved out of bridge.py; their old imports still give the same objects."""
    from lerobot_salt.data import bridge_v21, rlds
    from lerobot_salt.data.bridge import check_bridge_keys as old_check
    from lerobot_salt.data.bridge import convert_lerobot_v21 as old_convert
    from lerobot_salt.data.bridge import crc32c as old_crc
    from lerobot_salt.data.bridge import rename_features as old_rename

    assert old_convert is bridge_v21.convert_lerobot_v21 and old_check is bridge_v21.check_bridge_keys
    assert old_rename is bridge_v21.rename_features and old_crc is rlds.crc32c
    with pytest.raises(AttributeError, match="no attribute 'masked_crc32c'"):
        bridge.masked_crc32c  # noqa: B018  (only the names someone imports from here are kept)
