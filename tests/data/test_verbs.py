"""Verb labels: the lookup fallback on BridgeV2-style instructions, the parser path on a tiny trained spaCy
parser, the min-count filter, split and folds, and the CLI on a converted slice of the real sample."""

import json
import random
import re
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from lerobot_salt.data.reading import split_episodes
from lerobot_salt.data.verbs import (
    PAPER_CLASSES,
    VerbExtractor,
    VerbLabels,
    episode_instructions,
    label_episodes,
    merge_verb,
    verb_from_words,
)

SAMPLE = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "bridge_rlds_sample" / "1.0.0"

# (instruction, expected class or None); BridgeV2-style, every paper class at least twice.
TABLE = [
    ("move the pot to the left burner", "move"),
    ("Move the yellow cloth to the top of the table", "move"),
    ("mvoe the spoon to the right", "move"),  # typo
    ("put the pot on the stove", "put"),
    ("Put down the cup", "put"),
    ("put the carrot in the bowl", "put"),
    ("now put the spoon into the pot", "put"),  # leading adverb
    ("put sushi on plate.", "put"),
    ("fold the cloth from left to right", "fold"),
    ("Fold the towel in half", "fold"),
    ("folding the napkin", "fold"),
    ("fodl the cloth", "fold"),  # typo
    ("place the banana on the plate", "place"),
    ("Place the red block in the bowl", "place"),
    ("plcae the knife next to the fork", "place"),  # typo
    ("please place the can on the tray", "place"),
    ("take the carrot out of the pot", "take"),
    ("Take the lid off the pot", "take"),
    ("tkae the corn out of the sink", "take"),  # typo
    ("unfold the cloth", "unfold"),
    ("Unfold the yellow towel", "unfold"),
    ("unfodl the napkin", "unfold"),  # typo
    ("sweep the beans into a pile", "sweep"),
    ("Sweep the crumbs to the right", "sweep"),
    ("sweeping the grains with the brush", "sweep"),
    ("open the drawer", "open"),
    ("Open the microwave door", "open"),
    ("opne the oven", "open"),  # typo
    ("can you open the cabinet", "open"),
    ("close the drawer", "close"),
    ("Close the microwave.", "close"),
    ("clsoe the box", "close"),  # typo
    ("pick up the spoon", "pick up"),
    ("Pick up the green object from the table", "pick up"),
    ("pick the banana", "pick up"),
    ("pikc up the cup", "pick up"),  # typo
    ("pickup the bowl", "pick up"),
    ("Pick-up the marker", "pick up"),
    ("then pick up the towel", "pick up"),
    ("turn the faucet to the left", "turn"),
    ("Turn lever vertical to front", "turn"),
    ("tunr the knob", "turn"),  # typo
    ("turn on the stove", "turn"),
    ("remove the lid from the pot", "remove"),
    ("Remove the spatula from the bowl", "remove"),
    ("remvoe the carrot", "remove"),  # typo
    ("reach for the cup", "reach"),
    ("Reach the red block", "reach"),
    ("push the can to the left", "push"),
    ("Push the drawer closed", "push"),
    ("gently push the bowl forward", "push"),  # leading adverb
    ("slide the pot to the back", "slide"),
    ("Slide the door open", "slide"),
    ("unzip the bag", "unzip"),
    ("Unzip the pencil case", "unzip"),
    ("unzpi the backpack", "unzip"),  # typo
    ("cover the pot with the towel", "cover"),
    ("Cover the bowl with a cloth", "cover"),
    ("flip pot upright which is in sink", "flip"),
    ("the robot picks up the spoon", "pick up"),  # non-imperative with an inflected verb later
    ("the pot on the stove", None),  # non-verb starts
    ("The spoon in the pot", None),
    ("plate on the table", None),
    ("", None),  # empty strings
    ("   ", None),
    ("...", None),
]


# Instructions outside VERB_LEXICON and the lemma collisions ("lower" -> the adjective "low", "lay" -> "lie"):
# the lookup fallback is open-vocabulary for imperatives, yet a noun phrase stays verb-less.
UNSEEN = [
    ("shove the cup left", "shove"),
    ("ease the lid onto the pot", "ease"),
    ("let the spoon fall into the bowl", "fall"),  # causative "let": the bare verb, as the parser path picks
    ("let the red spoon fall", "fall"),
    ("lower the block", "lower"),
    ("Lower the spatula into the pan", "lower"),
    ("the robot should lower the block", "lower"),
    ("the robot lowers the cup", "lower"),
    ("lay the towel flat", "lay"),
    ("raise the lid", "raise"),
    ("scoot the bowl to the right", "scoot"),  # only a verb: no object needed to tell
    ("yank the drawer open", "yank"),
    ("tidy up the table", "tidy"),
    ("spoon out the beans", "spoon"),  # noun and verb: a verb before its object
    ("hand me the cup", "hand"),
    ("jiggle the handle", "jiggle"),
    ("let's put the cup in the sink", "put"),  # "let's" / "let us" stay fillers
    ("let us open the drawer", "open"),
    ("go to the blue cup", "go"),  # "go" is a filler only before another verb
    ("go ahead and open the drawer", "open"),
    ("plate on the table", None),  # noun and verb: a noun before a preposition
    ("pot on the stove", None),
    ("blue cup on the plate", None),
    ("towel in the sink", None),
    ("left of the pot", None),
    ("back of the table", None),
]


@pytest.fixture(scope="module")
def lookup() -> VerbExtractor:
    extractor = VerbExtractor.load(None)
    assert extractor.source == "spacy_lookup"
    return extractor


def test_table_covers_the_paper_classes():
    assert len(TABLE) >= 60
    assert set(PAPER_CLASSES) <= {v for _, v in TABLE}
    assert len(PAPER_CLASSES) == 17


@pytest.mark.parametrize(("instruction", "expected"), TABLE, ids=[t[0] or repr(t[0]) for t in TABLE])
def test_lookup_fallback_extracts_the_main_verb(lookup, instruction, expected):
    assert lookup(instruction) == expected


@pytest.mark.parametrize(("instruction", "expected"), UNSEEN, ids=[t[0] for t in UNSEEN])
def test_lookup_fallback_is_open_vocabulary_for_imperatives(lookup, instruction, expected):
    assert lookup(instruction) == expected


def test_bad_instruction_types_are_named_errors(lookup):
    with pytest.raises(TypeError, match=r"got one str 'put the cup in the sink'.*pass \[text\]"):
        lookup.extract("put the cup in the sink")  # used to return one None per character
    assert lookup.extract(t for t in ["put the cup in the sink"]) == ["put"]  # any iterable of str
    with pytest.raises(TypeError, match=r"instructions\[1\] is None \(NoneType\), not a str"):
        lookup.extract(["open the drawer", None])
    with pytest.raises(TypeError, match=r"episode 7: its instruction is None \(NoneType\), not a str"):
        label_episodes({3: "open the drawer", 7: None}, lookup, min_count=1, n_folds=2)


def test_episode_instructions_names_a_non_string_task(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = tmp_path / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    path.parent.mkdir(parents=True)
    tasks = [["  ", "put the cup in the sink"], [], ["open the drawer"]]
    pq.write_table(pa.table({"episode_index": [0, 1, 2], "tasks": tasks}), path)
    assert episode_instructions(tmp_path) == {0: "put the cup in the sink", 1: "", 2: "open the drawer"}
    pq.write_table(pa.table({"episode_index": [0, 1], "tasks": [["open the drawer"], [None]]}), path)
    with pytest.raises(
        ValueError, match=r"file-000.parquet: episode 1 has tasks \[None\], with None not a string"
    ):
        episode_instructions(tmp_path)


def test_sample_instructions_map_to_put_flip_put_turn(lookup):
    from lerobot_salt.data.bridge import iter_tfrecord, parse_example

    shard = SAMPLE / "bridge_dataset-train.tfrecord-00000-of-00001"
    texts = {parse_example(r.data)["steps/language_instruction"][0].decode() for r in iter_tfrecord(shard)}
    assert {t: lookup(t) for t in texts} == {
        "put carrot on plate": "put",
        "flip pot upright which is in sink": "flip",
        "put cup from counter or drying rack into sink": "put",
        "turn lever vertical to front": "turn",
    }


def test_merge_rules_are_shared():
    assert merge_verb("put") == "put" and merge_verb("take") == "take"  # put down / take out: the verb
    assert merge_verb("pick") == "pick up"  # a phrasal class keeps its particle
    assert (
        verb_from_words(["put", "the", "cup", "down"])
        == verb_from_words(["put", "cup", "in", "sink"])
        == "put"
    )
    assert verb_from_words(["pickup", "the", "cup"]) == "pick up"  # joined "pickup" -> pick + up


def test_missing_or_parserless_pipeline_falls_back_to_lookup(tmp_path):
    import spacy

    assert VerbExtractor.load("en_core_web_sm").source == "spacy_lookup"  # spaCy models are not on PyPI
    spacy.blank("en").to_disk(tmp_path / "blank")
    assert VerbExtractor.load(str(tmp_path / "blank")).source == "spacy_lookup"


# A tiny parser-bearing pipeline, trained here on hand-annotated parses: (text, heads, deps, pos).
PARSES = [
    ("put the pot on the stove", [0, 2, 0, 0, 5, 3], "ROOT det dobj prep det pobj", "VERB DET NOUN ADP DET NOUN"),
    ("pick up the spoon", [0, 0, 3, 0], "ROOT prt det dobj", "VERB ADP DET NOUN"),
    ("now open the drawer", [1, 1, 3, 1], "advmod ROOT det dobj", "ADV VERB DET NOUN"),
    ("the pot on the stove", [1, 1, 1, 4, 2], "det ROOT prep det pobj", "DET NOUN ADP DET NOUN"),
    ("move the cloth to the left", [0, 2, 0, 0, 5, 3], "ROOT det dobj prep det pobj", "VERB DET NOUN ADP DET NOUN"),
    ("take the carrot out of the bowl", [0, 2, 0, 0, 3, 6, 4], "ROOT det dobj prt prep det pobj",
     "VERB DET NOUN ADP ADP DET NOUN"),
    ("try to close the microwave", [0, 2, 0, 4, 2], "ROOT aux xcomp det dobj", "VERB PART VERB DET NOUN"),
    ("put down the cup", [0, 0, 3, 0], "ROOT prt det dobj", "VERB ADP DET NOUN"),
    ("fold the towel", [0, 2, 0], "ROOT det dobj", "VERB DET NOUN"),
]  # fmt: skip


@pytest.fixture(scope="module")
def tiny_parser_dir(tmp_path_factory) -> Path:
    import spacy
    from spacy.training import Example

    spacy.util.fix_random_seed(0)
    nlp = spacy.blank("en")
    nlp.add_pipe("morphologizer")
    nlp.add_pipe("parser", config={"min_action_freq": 1})
    nlp.add_pipe("lemmatizer", config={"mode": "lookup"})
    examples = [
        Example.from_dict(
            nlp.make_doc(t), {"words": t.split(), "heads": h, "deps": d.split(), "pos": p.split()}
        )
        for t, h, d, p in PARSES
    ]
    optimizer = nlp.initialize(lambda: examples)
    rng = random.Random(0)
    for _ in range(40):
        rng.shuffle(examples)
        nlp.update(examples, sgd=optimizer)
    path = tmp_path_factory.mktemp("spacy") / "tiny_en_parser"
    nlp.to_disk(path)
    return path


def test_parser_path_selects_root_verb_particle_and_skips_fillers(tiny_parser_dir):
    extractor = VerbExtractor.load(str(tiny_parser_dir))  # the same spacy.load path as en_core_web_sm
    assert extractor.source == "spacy_parser"
    for text, heads, deps, _ in PARSES:  # the selection logic below runs on these exact parses
        doc = extractor.nlp(text)
        assert ([t.head.i for t in doc], [t.dep_ for t in doc]) == (heads, deps.split()), text
    got = {t: extractor(t) for t, *_ in PARSES}
    assert got == {
        "put the pot on the stove": "put",
        "pick up the spoon": "pick up",  # prt child joined, kept as the paper's class
        "now open the drawer": "open",
        "the pot on the stove": None,  # ROOT is a noun, no verb anywhere
        "move the cloth to the left": "move",
        "take the carrot out of the bowl": "take",  # prt merged away
        "try to close the microwave": "close",  # filler ROOT skipped for its xcomp
        "put down the cup": "put",  # directional variant merged
        "fold the towel": "fold",
    }
    assert extractor("") is None


def test_label_episodes_filters_splits_and_folds(lookup):
    rng = np.random.default_rng(0)
    pool = ["put the cup in the sink"] * 90 + ["open the drawer"] * 60 + ["Fold the cloth"] * 35
    pool += ["wipe the table"] * 4 + [""] * 3 + ["the pot on the stove"] * 2
    order = rng.permutation(len(pool))
    instructions = {int(i): pool[j] for i, j in enumerate(order)}
    labels, counts = label_episodes(instructions, lookup, min_count=20)
    train, val = split_episodes(sorted(instructions))
    assert labels.split == {"train": train, "val": val} and len(val) == round(0.1 * len(pool))
    assert labels.classes == ["put", "open", "fold"]  # by training count, then name
    assert counts == Counter({"put": 90, "open": 60, "fold": 35, "wipe": 4})
    assert len(labels.episodes) == 185 and len(labels.dropped) == 9
    reasons = Counter(r.split(" ")[0] for r in labels.dropped.values())
    assert reasons == Counter({"verb": 4, "empty": 3, "no": 2})
    assert labels.drop_counts() == Counter({"below min_count": 4, "empty instruction": 3, "no verb found": 2})
    assert sorted(labels.folds) == sorted(labels.episodes)
    for cls in labels.classes:  # stratified: each class spread evenly over the 5 folds
        per_fold = Counter(f for i, f in labels.folds.items() if labels.episodes[i] == cls)
        assert sorted(per_fold) == [0, 1, 2, 3, 4] and max(per_fold.values()) - min(per_fold.values()) <= 1
    again, _ = label_episodes(instructions, lookup, min_count=20)
    assert again.to_json() == labels.to_json()


def test_cli_labels_a_converted_sample_slice(tmp_path, monkeypatch, capsys):
    from lerobot_salt.data.bridge import BridgeConvertConfig, convert_rlds
    from lerobot_salt.scripts import label_verbs
    from tests.data.test_bridge import make_raw_dir, sample_records

    root, raw = tmp_path / "bridge", make_raw_dir(tmp_path / "raw", [sample_records()[:10]])
    convert_rlds(BridgeConvertConfig(raw_dir=raw, output_dir=root, cameras=[], action_mode="raw"))
    instructions = episode_instructions(root)
    argv = [
        "lerobot-salt-label-verbs",
        f"--root={root}",
        "--min_count=1",
        "--n_folds=2",
        "--spacy_model=null",
    ]
    monkeypatch.setattr(sys, "argv", argv)
    label_verbs.main()
    labels = VerbLabels.load(root)
    expected = {"put carrot on plate": "put", "flip pot upright which is in sink": "flip",
                "put cup from counter or drying rack into sink": "put", "turn lever vertical to front": "turn"}  # fmt: skip
    assert labels.source == "spacy_lookup"
    assert labels.episodes == {i: expected[t] for i, t in instructions.items()}
    assert sorted(labels.classes) == ["flip", "put", "turn"]  # the 10 records hold all 4 instructions
    assert set(labels.folds.values()) == {0, 1}
    raw = json.loads((root / "meta" / "verb_labels.json").read_text())
    assert raw["split"]["val"] == split_episodes(sorted(instructions))[1]
    with Image.open(root / "meta" / "verb_labels.png") as png:
        assert png.format == "PNG" and png.size[0] > 300
    # The summary reaches the console (LeRobot's INFO handler), with the per-reason drop counts.
    err = capsys.readouterr().err
    assert "10 of 10 episodes labelled with 3 classes (spacy_lookup)" in err and "0 dropped {}" in err

    # An existing label file (here: ground truth, as a synthetic dataset has) is never replaced silently.
    truth = VerbLabels(source="ground_truth", classes=["put"], episodes=dict.fromkeys(instructions, "put"))
    truth.save(root)
    before = (root / "meta" / "verb_labels.json").read_bytes()
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:  # the console entry: one `error:` line, exit 1
        label_verbs.main()
    assert exit_info.value.code == 1
    assert re.search(
        r"^error: .*source 'ground_truth', 10 labelled episodes.*--overwrite=true",
        capsys.readouterr().err,
        re.M,
    )
    assert (root / "meta" / "verb_labels.json").read_bytes() == before
    # Told to overwrite, it keeps the old files as numbered backups (never over an earlier backup).
    png_before = (root / "meta" / "verb_labels.png").read_bytes()
    (root / "meta" / "verb_labels.json.bak-1").write_text("an earlier backup")
    monkeypatch.setattr(sys, "argv", [*argv, "--overwrite=true"])
    label_verbs.main()
    assert (root / "meta" / "verb_labels.json.bak-1").read_text() == "an earlier backup"
    assert (root / "meta" / "verb_labels.json.bak-2").read_bytes() == before
    assert (root / "meta" / "verb_labels.png.bak-1").read_bytes() == png_before
    assert (
        VerbLabels.load(root).source == "spacy_lookup" and "previous files kept as" in capsys.readouterr().err
    )

    # No verb reaching --min_count is an error that writes nothing (it used to exit 0 with an empty class list).
    monkeypatch.setattr(sys, "argv", [*argv, "--overwrite=true", "--min_count=100"])
    written = sorted(p.name for p in (root / "meta").iterdir())
    with pytest.raises(
        ValueError, match=r"no verb has --min_count=100 .*'put': 4, 'flip': 4, 'turn': 2\); lower --min_count"
    ):
        label_verbs.main()
    assert sorted(p.name for p in (root / "meta").iterdir()) == written
