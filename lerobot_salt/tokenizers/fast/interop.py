r"""Interop with LeRobot's / openpi's FAST: import its ``AutoProcessor`` artifact, export ours in that format.

**The format** (``physical-intelligence/fast``, ``lerobot/fast-action-tokenizer`` and what
``lerobot-train-tokenizer`` saves) is a directory read by ``transformers.AutoProcessor`` with
``trust_remote_code=True``:

- ``processor_config.json``: ``scale``, ``min_token``, ``vocab_size``, ``time_horizon`` / ``action_dim``
  (``null`` for the universal FAST+), ``processor_class`` and ``auto_map`` naming the class below;
- ``tokenizer.json`` (a ``tokenizers`` BPE; openpi's ``fit`` trains it behind a *byte-level* pre-tokenizer and
  decoder) and ``tokenizer_config.json`` (``PreTrainedTokenizerFast``; ``clean_up_tokenization_spaces``);
- ``processing_action_tokenizer.py``: the ``UniversalActionProcessor`` class, whose transform is, for a
  normalized chunk x (T, D):

      C = DCT-II(x, orthonormal, along time)  (T, D);  q = round(scale * C);  s = max(q.flatten() - min_token, 0)
      ids = BPE("".join(chr(s_i)))            (flatten is row-major over (frequency, dim): frequency-major)

  and decoding runs it backwards (``ord(c) + min_token``, reshape (T, D), inverse DCT / scale; a sequence
  of the wrong length decodes to zeros, or, in LeRobot's pi0_fast, is truncated / zero-padded).

**Import** (:func:`import_lerobot_fast`, CLI below) never runs the artifact's Python file: it reads the two
JSON files and ``tokenizer.json`` and re-implements the transform in :class:`LeRobotFastTokenizer`, a member
of our FAST family. The BPE itself runs in the ``tokenizers`` library from that ``tokenizer.json`` (its
GPT-2 pre-tokenizer regex, byte-level mapping and merges, exactly as ``PreTrainedTokenizerFast`` runs them;
a normalizer, another pre-tokenizer or a post-processor that adds ids is refused), so the ids are the
artifact's. Kept from the reference on purpose: the DCT runs in the input's
dtype (LeRobot's step hands it float32 tensors), only the lower side is clipped, a coefficient outside the
artifact's alphabet is dropped by the BPE (with a warning here, silently there), and
``clean_up_tokenization_spaces`` is applied when the artifact's ``tokenizer_config.json`` sets it (as
``physical-intelligence/fast``'s does). Ours on top: ``decode`` flags malformed sequences
(``valid=False``) instead of returning zeros, and the artifact gets the normalization statistics and the
chunk shape it lacks, from a dataset (``--dataset.root``) or from the caller.

**Export** (:func:`export_lerobot_fast`) writes a fitted :class:`~lerobot_salt.tokenizers.fast.FastTokenizer`
in that format, so ``pi0_fast --policy.action_tokenizer_name=<dir>`` (and any ``AutoProcessor`` user) loads it.
Our BPE works on characters ``chr(0x100 + q - coeff_min)``, so ``min_token = coeff_min - 0x100`` makes the
reference transform produce exactly our characters, and our ``tokenizer.json`` (no pre-tokenizer, a
concatenating decoder) then gives exactly our ids. The ``processing_action_tokenizer.py`` written beside it is
lerobot-salt's own implementation of the ``UniversalActionProcessor`` interface (what LeRobot's
``ActionTokenizerProcessorStep`` and ``PI0FastPolicy.decode_actions_with_fast`` call: ``__call__``,
``decode``, ``bpe_tokenizer``, ``min_token``, ``scale``), with two choices that keep it identical to our
tokenizer: the DCT in float64 and coefficients clipped into the fitted alphabet. Loading it needs
``trust_remote_code=True``, i.e. running that file: it is ours, and short enough to read first.

CLI (``lerobot-salt-fast-interop``, or ``python -m lerobot_salt.tokenizers.fast.interop``)::

    # a LeRobot / openpi FAST directory -> a lerobot-salt tokenizer (statistics and rate from the dataset)
    lerobot-salt-fast-interop --import_from=path/to/fast-action-tokenizer \
        --dataset.repo_id=local/bridge --dataset.root=outputs/bridge --chunk_size=8 --gripper_dims='[6]' \
        --output_dir=outputs/tokenizers/fast_lerobot

    # a lerobot-salt FAST tokenizer -> the LeRobot format (then pi0_fast --policy.action_tokenizer_name=<dir>)
    lerobot-salt-fast-interop --export_from=outputs/tokenizers/fast/tokenizer \
        --output_dir=outputs/fast_for_pi0fast

Axis letters: B batch, N chunks, T chunk steps, D action dims, L token positions, V vocabulary.
"""

import itertools
import json
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from scipy.fft import dct
from tokenizers import Tokenizer

from lerobot_salt.atomic import atomic_directory
from lerobot_salt.data.reading import ActionDatasetConfig
from lerobot_salt.tokenizers.base import (
    ActionTokenizer,
    StopRule,
    TokenIds,
    TokenizerConfig,
    check_normalized_chunks,
)
from lerobot_salt.tokenizers.fast import OFFSET, FastConfig, FastTokenizer, inverse_dct
from lerobot_salt.tokenizers.normalization import ActionStats

if __name__ == "__main__":  # `python -m`: run the copy the package import above registered, not a second one
    from lerobot_salt.tokenizers.fast import interop

    interop.main()
    raise SystemExit(0)

logger = logging.getLogger(__name__)

PROCESSOR_CONFIG_NAME = "processor_config.json"
HF_TOKENIZER_NAME = "tokenizer.json"
# The HF tokenizer's own config: the same file name as ours (base.CONFIG_NAME), told apart by our "type" key.
HF_TOKENIZER_CONFIG_NAME = "tokenizer_config.json"
PROCESSOR_MODULE = "processing_action_tokenizer"
PROCESSOR_CLASS = "UniversalActionProcessor"
# What an export records about its source (statistics, chunk shape); no loader reads it.
EXPORT_INFO_NAME = "lerobot_salt_export.json"
EXPORT_FILES = (
    PROCESSOR_CONFIG_NAME,
    HF_TOKENIZER_NAME,
    HF_TOKENIZER_CONFIG_NAME,
    f"{PROCESSOR_MODULE}.py",
    EXPORT_INFO_NAME,
    "README.md",
)
# The substitutions transformers' ``clean_up_tokenization`` makes when a tokenizer config asks for it.
CLEAN_UP_REPLACEMENTS = (
    (" .", "."),
    (" ?", "?"),
    (" !", "!"),
    (" ,", ","),
    (" ' ", "'"),
    (" n't", "n't"),
    (" 'm", "'m"),
    (" 's", "'s"),
    (" 've", "'ve"),
    (" 're", "'re"),
)


def byte_level_table() -> dict[str, int]:
    """GPT-2's printable-character stand-in for each byte (``tokenizers``' ByteLevel): character -> byte.

    Bytes 33-126, 161-172 and 174-255 stand for themselves; the other 68, in increasing order, take U+0100 on.
    """
    own = [*range(33, 127), *range(161, 173), *range(174, 256)]
    table = {chr(b): b for b in own}
    others = [b for b in range(256) if b not in table.values()]
    table.update({chr(0x100 + n): b for n, b in enumerate(others)})
    return table


BYTE_OF_CHAR = byte_level_table()
REPLACEMENT_CHAR = 0xFFFD  # what a byte-level decoder gives for bytes that are not valid UTF-8
SURROGATES = 0xD800  # first code point a str cannot encode to UTF-8


# ----------------------------------------------------------------- the foreign layout
class LeRobotFastArtifact(NamedTuple):
    """What a LeRobot / openpi FAST directory holds, read from its JSON files only."""

    scale: float
    min_token: int
    vocab_size: int | None
    time_horizon: int | None
    action_dim: int | None
    tokenizer_json: str
    clean_up_tokenization_spaces: bool


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise ValueError(f"{path}: not a readable JSON file ({type(e).__name__}: {e})") from e


def is_lerobot_fast_dir(directory: str | os.PathLike) -> bool:
    """Whether ``directory`` has the LeRobot / openpi FAST layout (and is not a lerobot-salt artifact).

    True when ``processor_config.json`` is a JSON object with ``scale`` and ``min_token``, ``tokenizer.json``
    is a file, and ``tokenizer_config.json`` (if any) has no lerobot-salt ``type``.
    """
    d = Path(directory)
    try:
        raw = json.loads((d / PROCESSOR_CONFIG_NAME).read_text(encoding="utf-8"))
        ours = (d / HF_TOKENIZER_CONFIG_NAME).is_file() and "type" in json.loads(
            (d / HF_TOKENIZER_CONFIG_NAME).read_text(encoding="utf-8")
        )
    except (OSError, UnicodeDecodeError, ValueError, TypeError):
        return False
    return (
        isinstance(raw, dict) and "scale" in raw and "min_token" in raw and (d / HF_TOKENIZER_NAME).is_file()
    ) and not ours


def foreign_fast_error(directory: str | os.PathLike) -> str:
    """The one-line error for a LeRobot / openpi FAST directory given where a lerobot-salt tokenizer is expected."""
    return (
        f"{directory} is a LeRobot / openpi FAST processor directory, not a lerobot-salt tokenizer: convert it "
        f"once with `lerobot-salt-fast-interop --import_from={directory} "
        "--dataset.repo_id=<id> --dataset.root=<dataset> --output_dir=<new dir>` (the dataset gives the "
        "normalization statistics and the rate it lacks) and pass the new directory"
    )


def _optional_int(raw: dict[str, Any], key: str, where: Path) -> int | None:
    value = raw.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{where}: {key!r} must be a positive integer or null, got {value!r}")
    return value


def read_lerobot_fast(directory: str | os.PathLike) -> LeRobotFastArtifact:
    """Read a LeRobot / openpi FAST directory's JSON files (its ``.py`` file is never imported or run).

    Raises:
        FileNotFoundError: no such directory, or a required file missing (named).
        ValueError: a file that does not parse, or a field of the wrong type (file and field named).
    """
    d = Path(directory).expanduser()
    if not d.is_dir():
        raise FileNotFoundError(f"no such directory: {directory} ({d.absolute()})")
    for name in (PROCESSOR_CONFIG_NAME, HF_TOKENIZER_NAME):
        if not (d / name).is_file():
            raise FileNotFoundError(
                f"{d}: no {name}; a LeRobot / openpi FAST directory holds {PROCESSOR_CONFIG_NAME}, "
                f"{HF_TOKENIZER_NAME} and {HF_TOKENIZER_CONFIG_NAME} (what AutoProcessor.save_pretrained writes)"
            )
    where = d / PROCESSOR_CONFIG_NAME
    raw = _read_json(where)
    if not isinstance(raw, dict):
        raise ValueError(f"{where}: expected a JSON object, got a JSON {type(raw).__name__}")
    scale, min_token = raw.get("scale"), raw.get("min_token")
    if (
        isinstance(scale, bool)
        or not isinstance(scale, (int, float))
        or not scale > 0
        or not math.isfinite(scale)
    ):
        raise ValueError(f"{where}: 'scale' must be a positive number, got {scale!r}")
    if isinstance(min_token, bool) or not isinstance(min_token, int):
        raise ValueError(f"{where}: 'min_token' must be an integer, got {min_token!r}")
    text = (d / HF_TOKENIZER_NAME).read_text(encoding="utf-8")
    try:
        Tokenizer.from_str(text)
    except Exception as e:  # the tokenizers library's parse error
        raise ValueError(f"{d / HF_TOKENIZER_NAME}: not a tokenizers JSON ({type(e).__name__}: {e})") from e
    clean_up = False  # transformers 5's default when the config does not say
    cfg_path = d / HF_TOKENIZER_CONFIG_NAME
    if cfg_path.is_file():
        cfg = _read_json(cfg_path)
        value = cfg.get("clean_up_tokenization_spaces", False) if isinstance(cfg, dict) else False
        if not isinstance(value, bool):
            raise ValueError(
                f"{cfg_path}: 'clean_up_tokenization_spaces' must be true or false, got {value!r}"
            )
        clean_up = value
    return LeRobotFastArtifact(
        scale=float(scale),
        min_token=min_token,
        vocab_size=_optional_int(raw, "vocab_size", where),
        time_horizon=_optional_int(raw, "time_horizon", where),
        action_dim=_optional_int(raw, "action_dim", where),
        tokenizer_json=text,
        clean_up_tokenization_spaces=clean_up,
    )


def bpe_unit(tokenizer_json: str) -> str:
    """``"byte"`` for a byte-level BPE (openpi's ``fit``), ``"char"`` for a plain one (our FAST's).

    Raises:
        ValueError: another layout (a normalizer, another pre-tokenizer, a non-BPE model): its ids cannot be
            related to coefficients without running code this module does not re-implement.
    """
    raw = json.loads(tokenizer_json)
    model = (raw.get("model") or {}).get("type")
    pre, dec, norm = raw.get("pre_tokenizer"), raw.get("decoder"), raw.get("normalizer")
    post = raw.get("post_processor")
    if post is not None and post.get("type") != "ByteLevel":  # a template would add ids that spell nothing
        raise ValueError(
            f"unsupported FAST tokenizer.json: post_processor {post.get('type')!r} (expected none)"
        )
    if model != "BPE":
        raise ValueError(f"unsupported FAST tokenizer.json: model {model!r} (expected 'BPE')")
    if norm is not None:
        raise ValueError(f"unsupported FAST tokenizer.json: normalizer {norm.get('type')!r} (expected none)")
    if (pre or {}).get("type") == "ByteLevel" and (dec or {}).get("type") == "ByteLevel":
        return "byte"
    if pre is None and (dec is None or dec.get("type") == "Fuse"):
        return "char"
    raise ValueError(
        f"unsupported FAST tokenizer.json: pre_tokenizer {pre!r}, decoder {dec!r}; supported: byte-level "
        "(openpi's UniversalActionProcessor.fit) or none with a Fuse decoder (lerobot-salt's FAST)"
    )


# ----------------------------------------------------------------- the imported tokenizer
@TokenizerConfig.register_subclass("fast_lerobot")
@dataclass
class LeRobotFastConfig(FastConfig):
    """FAST read from a LeRobot / openpi ``AutoProcessor`` directory (see the module docstring).

    Args:
        min_token: the artifact's ``min_token``: coefficient q is the character ``chr(max(q - min_token, 0))``.
        clean_up_tokenization_spaces: the artifact's ``tokenizer_config.json`` flag (decode drops the space
            before ``.``, ``?``, ... as transformers does).
        source: where the artifact was imported from (informational).
        gripper_dims: default none (the artifact knows no gripper; ``encode`` snaps listed dims to -1 / +1).

    ``scale`` and ``vocab_size`` are the artifact's; the BPE is never refitted here (``fit`` refuses).
    """

    display_name = "FAST (LeRobot format)"

    min_token: int = 0
    clean_up_tokenization_spaces: bool = False
    source: str = ""
    gripper_dims: list[int] = field(default_factory=list)

    @classmethod
    def foreign_artifact_error(cls, directory: Path, name: str | os.PathLike) -> str | None:
        """A LeRobot / openpi FAST directory (its ``tokenizer_config.json`` is the HF tokenizer's): how to convert."""
        return foreign_fast_error(name) if is_lerobot_fast_dir(directory) else None


class LeRobotFastTokenizer(FastTokenizer):
    """The reference FAST transform over an imported ``tokenizer.json``; state as :class:`FastTokenizer`'s.

    Buffers: ``bpe_json`` (the artifact's ``tokenizer.json``), ``fitted_scale``, ``coeff_min`` /
    ``coeff_max`` (the coefficients a normalized chunk can produce: ``min_token`` .. ``ceil(scale *
    sqrt(2T))``, the largest |DCT coefficient| of a chunk in [-1, 1]), and ``fitted_mean_tokens`` /
    ``fitted_max_tokens`` measured on the chunks given to :meth:`measure_rate` (the importer's data).

    The stop rule (what ``salt_minivla`` decodes with) is exact when every id spells a whole number of
    coefficients: a plain BPE (one character per coefficient), or a byte-level one whose vocabulary holds only
    bytes below 0x80 (every coefficient a one-byte character; an id then spends its byte count). A byte-level
    vocabulary with multi-byte characters (codes >= 128: a wide coefficient range) has none: one id can hold
    half a coefficient. Ids the encoder can never produce (the raw initial alphabet openpi's ``fit`` adds to a
    byte-level vocab) are excluded by the stop rule and make a sequence invalid.
    """

    config_class = LeRobotFastConfig

    def __init__(self, config: LeRobotFastConfig, stats: ActionStats | None = None):
        super().__init__(config, stats)
        self.config: LeRobotFastConfig = config
        self.coeff_min.fill_(int(config.min_token))
        self.coeff_max.fill_(math.ceil(float(config.scale) * math.sqrt(2 * config.chunk_size)))
        self._unit = "char"
        self._live: torch.Tensor | None = None  # (V,) bool: ids the encoder can produce
        self._single_bytes = True  # every producible id spells only one-byte characters

    # ----------------------------------------------------------------- state
    def _set_bpe(self, bpe: Tokenizer | None) -> None:
        self._bpe = bpe
        self._symbol_counts = None
        self._live = None
        if bpe is None:
            return
        raw = bytes(self.bpe_json.cpu().numpy().tobytes()).decode("utf-8")
        self._unit = bpe_unit(raw)
        table = BYTE_OF_CHAR if self._unit == "byte" else None
        v = bpe.get_vocab_size()
        counts = torch.zeros(v, dtype=torch.int64)
        live = torch.zeros(v, dtype=torch.bool)
        single = True
        for token, i in bpe.get_vocab().items():
            counts[i] = len(token)  # byte-level: one character per byte; plain: one per coefficient
            live[i] = table is None or all(c in table for c in token)
            if table is not None and live[i]:
                single = single and all(table[c] < 0x80 for c in token)
        self._symbol_counts, self._live, self._single_bytes = counts, live, single
        if self.max_symbol >= SURROGATES:
            raise ValueError(
                f"FAST (LeRobot format): scale {self.scale:g} and min_token {self.config.min_token} map "
                f"coefficients to code points up to {self.max_symbol:#x}, past U+D800 (not encodable)"
            )

    def set_tokenizer_json(self, text: str) -> None:
        """Install a ``tokenizer.json`` (the artifact's BPE) as this tokenizer's state."""
        bpe = Tokenizer.from_str(text)
        self.bpe_json = torch.from_numpy(np.frombuffer(text.encode("utf-8"), dtype=np.uint8).copy())
        self._set_bpe(bpe)

    @property
    def max_symbol(self) -> int:
        """The largest character code a normalized chunk can produce (``coeff_max - min_token``)."""
        return int(self.coeff_max) - int(self.config.min_token)

    @property
    def unit(self) -> str:
        """``"byte"`` (a byte-level BPE: ids spell UTF-8 bytes) or ``"char"`` (ids spell coefficients)."""
        self._require_fitted()
        return self._unit

    @property
    def _exact_stop(self) -> bool:
        return self.unit == "char" or self._single_bytes

    # ----------------------------------------------------------------- rate figures
    @property
    def tokens_per_chunk(self) -> float:
        """Mean tokens per chunk on the chunks :meth:`measure_rate` was given (the import's data)."""
        self._require_fitted()
        if float(self.fitted_mean_tokens) <= 0:
            raise RuntimeError(
                "an imported FAST's rate is measured on data: call measure_rate(normalized chunks) (the import "
                "does, on the dataset or chunks it is given)"
            )
        return float(self.fitted_mean_tokens)

    @property
    def max_tokens_per_chunk(self) -> int:
        """A hard bound on the ids of any normalized chunk: T * D coefficients, each at most its byte width.

        (Bytes of a wider character than the vocabulary holds are dropped by the BPE, so one-byte vocabularies
        stay at T * D.)
        """
        self._require_fitted()
        one_byte = self._unit == "char" or self._single_bytes
        width = 1 if one_byte else len(chr(self.max_symbol).encode("utf-8"))
        return self.config.chunk_size * self.config.action_dim * width

    def measure_rate(self, chunks: torch.Tensor | np.ndarray) -> "LeRobotFastTokenizer":
        """Record the mean and max tokens per chunk of normalized chunks (N, T, D); returns ``self``."""
        x = check_normalized_chunks(chunks, self).float()  # float32, as LeRobot's step passes them
        enc = self.encode(x)
        lengths = enc.mask.sum(dim=1)
        self.fitted_mean_tokens.fill_(float(lengths.double().mean()))
        self.fitted_max_tokens.fill_(int(lengths.max()))
        return self

    def fit(self, chunks: torch.Tensor | np.ndarray) -> "LeRobotFastTokenizer":
        """Refused: the BPE is the imported artifact's (fit a ``fast`` tokenizer, or use measure_rate)."""
        raise TypeError(
            "a 'fast_lerobot' tokenizer holds an imported BPE and is not refitted: fit a 'fast' tokenizer "
            "(FastConfig) instead, or call measure_rate(chunks) to measure this one's rate"
        )

    # ----------------------------------------------------------------- constrained decoding
    @property
    def valid_token_ids(self) -> torch.Tensor:
        """The ids the encoder can produce (a byte-level vocab also holds raw alphabet characters it cannot)."""
        self._require_fitted()
        assert self._live is not None
        return torch.nonzero(self._live).flatten()

    @property
    def stop_rule(self) -> StopRule | None:
        """Each id spends the coefficients it spells from T * D; None when ids can split a coefficient."""
        if not self._exact_stop:
            return None
        return StopRule(
            costs=self.token_symbol_counts, budget=self.config.chunk_size * self.config.action_dim
        )

    @property
    def token_symbol_counts(self) -> torch.Tensor:
        """(V,) int64: coefficients each id spells (ids the encoder never produces: T * D + 1, never allowed).

        Raises:
            RuntimeError: for a byte-level artifact with multi-byte characters (no whole count exists).
        """
        self._require_fitted()
        if not self._exact_stop:
            raise RuntimeError(
                "this byte-level FAST's vocabulary holds characters of several UTF-8 bytes (codes >= 128): an "
                "id can hold part of a coefficient, so ids have no whole coefficient count"
            )
        assert self._symbol_counts is not None and self._live is not None
        never = self.config.chunk_size * self.config.action_dim + 1
        return torch.where(self._live, self._symbol_counts, torch.full_like(self._symbol_counts, never))

    def quantized_coefficients(self, ids: torch.Tensor | list[int]) -> np.ndarray:
        """The integers a 1-D id sequence spells (``ord(c) + min_token``), frequency-major."""
        ids = self.as_id_tensor(ids).long().reshape(-1).cpu()
        self.check_ids(ids)
        return _codes(self._decode_text(ids.tolist())) + int(self.config.min_token)

    # ----------------------------------------------------------------- encode / decode
    def _strings(self, actions: torch.Tensor) -> tuple[list[str], np.ndarray]:
        """Chunks (B, T, D) -> one string per chunk, as the reference builds it, and its codes (B, T * D)."""
        x = actions.detach().cpu().numpy()  # the input's dtype: the reference's DCT runs in it
        q = np.around(dct(x, type=2, norm="ortho", axis=1) * self.scale)  # (B, T, D) frequency x dim
        codes = np.maximum(q.reshape(q.shape[0], -1) - int(self.config.min_token), 0).astype(np.int64)
        if codes.size and int(codes.max()) >= SURROGATES:
            raise ValueError(
                f"FAST encode: a coefficient maps to code point {int(codes.max()):#x} (>= U+D800)"
            )
        k = codes.shape[1]
        text = codes.astype("<u4").tobytes().decode("utf-32-le")
        return [text[i * k : (i + 1) * k] for i in range(codes.shape[0])], codes

    def _encode(self, actions: torch.Tensor) -> TokenIds:
        """Normalized chunks (B, T, D) -> the artifact's ids (B, L), 0-padded to the longest, with a mask."""
        bpe = self._require_fitted()
        strings, codes = self._strings(actions)
        encodings = [e.ids for e in bpe.encode_batch(strings, add_special_tokens=True)]
        lengths = np.fromiter(map(len, encodings), dtype=np.int64, count=len(encodings))  # (B,)
        assert self._symbol_counts is not None
        counts = self._symbol_counts.numpy()
        if self._unit == "byte":
            expected = [len(s.encode("utf-8")) for s in strings]
        else:
            expected = [codes.shape[1]] * len(strings)
        lost = [
            i for i, (e, n) in enumerate(zip(encodings, expected, strict=True)) if int(counts[e].sum()) != n
        ]
        if lost:
            logger.warning(
                "FAST (LeRobot format) encode: %d of %d chunks hold coefficients outside the artifact's alphabet; "
                "its BPE drops them (as the reference does, silently), so those ids decode invalid",
                len(lost),
                len(strings),
            )
        width = int(lengths.max()) if len(encodings) else 0
        mask = np.arange(width)[None, :] < lengths[:, None]  # (B, L)
        ids = np.zeros(mask.shape, dtype=np.int64)
        ids[mask] = np.fromiter(
            itertools.chain.from_iterable(encodings), dtype=np.int64, count=int(lengths.sum())
        )
        return TokenIds(
            ids=torch.from_numpy(ids).to(actions.device), mask=torch.from_numpy(mask).to(actions.device)
        )

    def _decode_text(self, row: list[int]) -> str:
        text = self._require_fitted().decode(row, skip_special_tokens=False)
        if self.config.clean_up_tokenization_spaces:
            for old, new in CLEAN_UP_REPLACEMENTS:
                text = text.replace(old, new)
        return text

    def _decode(self, ids: torch.Tensor, mask: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """Ids (B, L) [+ mask] -> chunks (B, T, D), valid (B,).

        Valid: every real id in range and producible, and the text spells exactly T * D characters, none of
        them a replacement for malformed UTF-8. An invalid row holds the coefficients read, truncated or
        zero-padded to T * D (what pi0_fast's relaxed decoding does), or follows ``on_invalid``.
        """
        self._require_fitted()
        assert self._live is not None
        k = self.config.chunk_size * self.config.action_dim
        ids_np = ids.detach().cpu().numpy().astype(np.int64)  # (B, L)
        real = (
            np.ones(ids_np.shape, bool) if mask is None else torch.as_tensor(mask).cpu().numpy().astype(bool)
        )
        in_range = (ids_np >= 0) & (ids_np < self.vocab_size)
        live = self._live.numpy()
        bad_ids = (real & ~in_range).sum(axis=1) + (
            real & in_range & ~live[np.clip(ids_np, 0, len(live) - 1)]
        ).sum(axis=1)  # (B,)
        keep = real & in_range
        coeffs = np.zeros((ids_np.shape[0], k), dtype=np.float64)  # (B, T * D)
        valid = np.zeros(ids_np.shape[0], dtype=bool)
        reasons = []
        for i, (row, m) in enumerate(zip(ids_np, keep, strict=True)):
            c = _codes(self._decode_text(row[m].tolist()))
            broken = c == REPLACEMENT_CHAR
            n = min(c.size, k)
            coeffs[i, :n] = np.where(broken[:n], 0, c[:n] + int(self.config.min_token))
            valid[i] = bad_ids[i] == 0 and c.size == k and not broken.any()
            reasons.append(
                f"{bad_ids[i]} ids out of range or never produced"
                if bad_ids[i]
                else f"{c.size} coefficients instead of {k}"
                if c.size != k
                else "malformed UTF-8 bytes"
            )
        if self.config.on_invalid == "raise" and not valid.all():
            bad = np.flatnonzero(~valid).tolist()
            detail = "; ".join(f"sample {i}: {reasons[i]}" for i in bad[:5])
            raise ValueError(f"FAST (LeRobot format) decode: {len(bad)} malformed token sequences ({detail})")
        x = inverse_dct(coeffs / self.scale, self.config.chunk_size, self.config.action_dim)  # (B, T, D)
        return torch.from_numpy(x), torch.from_numpy(valid)


def _codes(text: str) -> np.ndarray:
    """A string -> (n,) int64 code points."""
    return np.frombuffer(text.encode("utf-32-le"), dtype="<u4").astype(np.int64)


def import_lerobot_fast(
    directory: str | os.PathLike,
    chunks: torch.Tensor | np.ndarray,
    *,
    stats: ActionStats | None = None,
    chunk_size: int | None = None,
    action_dim: int | None = None,
    gripper_dims: tuple[int, ...] | list[int] = (),
    on_invalid: str = "flag",
) -> LeRobotFastTokenizer:
    """A LeRobot / openpi FAST directory as a :class:`LeRobotFastTokenizer` (its ``.py`` file is never run).

    Args:
        directory: the artifact directory (``processor_config.json``, ``tokenizer.json``, ...).
        chunks: normalized chunks (N, T, D) to measure the rate on (``tokens_per_chunk``).
        stats: the normalization statistics raw actions get before encoding (the artifact has none; None:
            identity, for callers that normalize themselves).
        chunk_size: T; required when the artifact's ``time_horizon`` is null (FAST+ is universal), and
            must agree with it otherwise.
        action_dim: D; the same rule against the artifact's ``action_dim``.
        gripper_dims: dims snapped to -1 / +1 by encode and decode (default none: the reference has no gripper).
        on_invalid: the decode policy of :class:`~lerobot_salt.tokenizers.fast.FastConfig`.

    Raises:
        FileNotFoundError / ValueError: see :func:`read_lerobot_fast`; a missing or conflicting T or D.
    """
    art = read_lerobot_fast(directory)
    shape = {}
    for name, given, saved in (
        ("chunk_size", chunk_size, art.time_horizon),
        ("action_dim", action_dim, art.action_dim),
    ):
        if given is not None and saved is not None and given != saved:
            raise ValueError(
                f"{directory}: {PROCESSOR_CONFIG_NAME} has {'time_horizon' if name == 'chunk_size' else name}="
                f"{saved}, but {name}={given} was given; pass {saved} or leave it out"
            )
        value = given if given is not None else saved
        if value is None:
            raise ValueError(
                f"{directory}: {PROCESSOR_CONFIG_NAME} leaves {'time_horizon' if name == 'chunk_size' else name} "
                f"null (a universal tokenizer): pass {name}= (the chunk shape this tokenizer will see)"
            )
        shape[name] = value
    bpe_vocab = Tokenizer.from_str(art.tokenizer_json).get_vocab_size()
    config = LeRobotFastConfig(
        chunk_size=shape["chunk_size"],
        action_dim=shape["action_dim"],
        gripper_dims=list(gripper_dims),
        scale=art.scale,
        vocab_size=max(2, art.vocab_size or bpe_vocab),
        min_token=art.min_token,
        clean_up_tokenization_spaces=art.clean_up_tokenization_spaces,
        source=str(directory),
        on_invalid=on_invalid,
    )
    tok = LeRobotFastTokenizer(config, stats)
    tok.set_tokenizer_json(art.tokenizer_json)
    return tok.measure_rate(chunks).eval()


# ----------------------------------------------------------------- export
PROCESSOR_SOURCE = '''\
"""FAST action tokenizer processor written by lerobot-salt (pip install lerobot_policy_salt).

The interface of openpi's / LeRobot's UniversalActionProcessor (AutoProcessor, trust_remote_code=True):
``processor(chunks)`` -> one list of ids per chunk, ``processor.decode(ids, time_horizon=, action_dim=)``,
and the attributes LeRobot's pi0_fast reads (``bpe_tokenizer``, ``min_token``, ``scale``). Transform of a
normalized chunk x (T, D): orthonormal DCT-II along time, q = round(scale * C), flattened frequency-major,
one character chr(q - min_token) per coefficient, then the BPE in tokenizer.json. lerobot-salt's own code,
written from the FAST paper; two choices keep its ids identical to lerobot-salt's FastTokenizer: the DCT runs
in float64, and a coefficient outside the fitted alphabet is clipped into it. It has no ``fit``.
"""

import logging

import numpy as np
from scipy.fft import dct, idct
from transformers.processing_utils import ProcessorMixin

logger = logging.getLogger(__name__)


class UniversalActionProcessor(ProcessorMixin):
    """FAST: normalized action chunks (B, T, D) <-> lists of BPE ids."""

    tokenizer_class = "AutoTokenizer"

    def __init__(
        self, tokenizer, scale=10.0, vocab_size=1024, min_token=0, *, action_dim=None, time_horizon=None
    ):
        self.scale = float(scale)
        self.vocab_size = int(vocab_size)
        self.min_token = int(min_token)
        self.action_dim = action_dim
        self.time_horizon = time_horizon
        super().__init__(tokenizer)
        self.bpe_tokenizer = self.tokenizer
        # the fitted alphabet: the one-character tokens, one per coefficient value
        alphabet = [ord(t) for t in self.tokenizer.get_vocab() if len(t) == 1]
        self._lowest, self._highest = min(alphabet), max(alphabet)

    def __call__(self, action_chunk):
        """Chunks (B, T, D) or (T, D), numpy or CPU torch, in [-1, 1] -> one list of ids per chunk."""
        x = np.asarray(action_chunk, dtype=np.float64)
        if x.ndim == 2:
            x = x[None]
        if x.ndim != 3:
            raise ValueError(f"expected action chunks (B, T, D) or (T, D), got shape {x.shape}")
        self.time_horizon, self.action_dim = x.shape[1], x.shape[2]
        q = np.round(dct(x, type=2, norm="ortho", axis=1) * self.scale).reshape(x.shape[0], -1)
        codes = np.clip(q - self.min_token, self._lowest, self._highest).astype(np.int64)
        texts = ["".join(map(chr, row)) for row in codes]
        return self.tokenizer(texts, add_special_tokens=False)["input_ids"]

    def decode(self, tokens, *, time_horizon=None, action_dim=None):
        """Lists of ids -> chunks (B, T, D); a sequence that does not spell T * D coefficients gives zeros."""
        t = time_horizon or self.time_horizon
        d = action_dim or self.action_dim
        if t is None or d is None:
            raise ValueError("decode needs time_horizon and action_dim (or one call on chunks first)")
        out = []
        for row in tokens:
            text = self.tokenizer.decode([int(i) for i in row])
            c = np.array([ord(ch) + self.min_token for ch in text], dtype=np.float64)
            if c.size != t * d:
                logger.warning("FAST decode: %d coefficients instead of %d; returning zeros", c.size, t * d)
                c = np.zeros(t * d)
            out.append(idct(c.reshape(t, d) / self.scale, type=2, norm="ortho", axis=0))
        return np.stack(out) if out else np.zeros((0, t, d))
'''


def _export_readme(tok: FastTokenizer) -> str:
    return f"""---
library_name: transformers
tags:
- robotics
- action-tokenizer
- fast
- lerobot-salt
---

# FAST action tokenizer (exported by lerobot-salt)

A lerobot-salt FAST tokenizer (DCT + BPE; chunk {tok.config.chunk_size} x {tok.config.action_dim},
scale {tok.scale:g}, vocabulary {tok.vocab_size}, {tok.tokens_per_chunk:.2f} tokens per chunk on its fitting
data) in the format of LeRobot's / openpi's FAST `AutoProcessor`:

```python
from transformers import AutoProcessor
processor = AutoProcessor.from_pretrained("<this directory>", trust_remote_code=True)
ids = processor(normalized_chunks)  # (B, {tok.config.chunk_size}, {tok.config.action_dim}) in [-1, 1]
```

or `lerobot-train --policy.type=pi0_fast --policy.action_tokenizer_name=<this directory>`
(with `--policy.chunk_size={tok.config.chunk_size}` and a {tok.config.action_dim}-D action).

`trust_remote_code=True` runs `processing_action_tokenizer.py`, which lerobot-salt wrote (read it first;
it imports numpy, scipy and transformers only). Inputs must already be normalized to [-1, 1]: the statistics
this tokenizer was fitted with are in `{EXPORT_INFO_NAME}` (LeRobot's `QUANTILES` normalization with them
gives the same inputs, except that lerobot-salt thresholds gripper dims to -1 / +1).
"""


def export_lerobot_fast(tokenizer: FastTokenizer, directory: str | os.PathLike) -> Path:
    """Write a fitted lerobot-salt FAST tokenizer in the LeRobot / openpi ``AutoProcessor`` format (atomically).

    ``pi0_fast --policy.action_tokenizer_name=<directory>`` and ``AutoProcessor.from_pretrained(directory,
    trust_remote_code=True)`` load it; the ids equal ``tokenizer.encode``'s for every normalized chunk.

    Raises:
        TypeError: ``tokenizer`` is not a plain ``fast`` tokenizer (an imported one is already in this format).
        RuntimeError: it is not fitted.
        FileExistsError: ``directory`` holds files of those names that an earlier export did not write.
    """
    if type(tokenizer) is not FastTokenizer:
        raise TypeError(
            f"export_lerobot_fast takes a 'fast' tokenizer, got {tokenizer.config.type!r}"
            + (
                " (already in this format: copy its source directory)"
                if isinstance(tokenizer, LeRobotFastTokenizer)
                else ""
            )
        )
    bpe = tokenizer._require_fitted()
    processor_config = {
        "action_dim": tokenizer.config.action_dim,
        "auto_map": {"AutoProcessor": f"{PROCESSOR_MODULE}.{PROCESSOR_CLASS}"},
        "min_token": int(tokenizer.coeff_min) - OFFSET,
        "processor_class": PROCESSOR_CLASS,
        "scale": tokenizer.scale,
        "time_horizon": tokenizer.config.chunk_size,
        "vocab_size": tokenizer.vocab_size,
    }
    hf_config = {
        "added_tokens_decoder": {},
        "auto_map": {"AutoProcessor": f"{PROCESSOR_MODULE}.{PROCESSOR_CLASS}"},
        "clean_up_tokenization_spaces": False,
        "model_max_length": 1000000000000000019884624838656,
        "processor_class": PROCESSOR_CLASS,
        "tokenizer_class": "PreTrainedTokenizerFast",
    }
    info = {
        "exported_by": "lerobot-salt",
        "tokenizer_config": tokenizer.config_dict(),
        "stats": {"q01": tokenizer.stats.q01.tolist(), "q99": tokenizer.stats.q99.tolist()},
        "coeff_range": [int(tokenizer.coeff_min), int(tokenizer.coeff_max)],
    }

    def is_ours(d: Path) -> bool:
        try:
            return json.loads((d / EXPORT_INFO_NAME).read_text()).get("exported_by") == "lerobot-salt"
        except (OSError, ValueError, AttributeError):
            return False

    with atomic_directory(
        directory,
        owned=EXPORT_FILES,
        marker=EXPORT_INFO_NAME,
        is_ours=is_ours,
        kind="lerobot-salt FAST export",
    ) as tmp:
        (tmp / PROCESSOR_CONFIG_NAME).write_text(json.dumps(processor_config, indent=2) + "\n")
        (tmp / HF_TOKENIZER_NAME).write_text(bpe.to_str(pretty=True))
        (tmp / HF_TOKENIZER_CONFIG_NAME).write_text(json.dumps(hf_config, indent=2) + "\n")
        (tmp / f"{PROCESSOR_MODULE}.py").write_text(PROCESSOR_SOURCE)
        (tmp / EXPORT_INFO_NAME).write_text(json.dumps(info, indent=2) + "\n")
        (tmp / "README.md").write_text(_export_readme(tokenizer))
    return Path(directory)


# ----------------------------------------------------------------- CLI
@dataclass
class FastInteropConfig:
    """``--import_from=<LeRobot FAST dir>`` or ``--export_from=<lerobot-salt FAST dir>``, and ``--output_dir``.

    An import needs ``--dataset.root`` (the normalization statistics, at ``--stats_quantile``, and the rate
    are computed on its actions), and ``--chunk_size`` / ``--action_dim`` when the artifact leaves them null.
    """

    output_dir: str = ""
    import_from: str | None = None
    export_from: str | None = None
    # The dataset an import takes its statistics and rate from.
    dataset: ActionDatasetConfig = field(default_factory=ActionDatasetConfig)
    chunk_size: int | None = None
    action_dim: int | None = None
    gripper_dims: list[int] = field(default_factory=list)
    stats_quantile: float = 0.01


def run_interop(cfg: FastInteropConfig) -> Path:
    """What the CLI does; returns the directory written."""
    if (cfg.import_from is None) == (cfg.export_from is None):
        raise ValueError(
            "pass exactly one of --import_from=<LeRobot FAST dir> or --export_from=<lerobot-salt FAST dir>"
        )
    if not cfg.output_dir:
        raise ValueError("--output_dir is required")
    if cfg.export_from is not None:
        tok = ActionTokenizer.from_pretrained(cfg.export_from)
        if not isinstance(tok, FastTokenizer) or isinstance(tok, LeRobotFastTokenizer):
            raise ValueError(
                f"--export_from={cfg.export_from} holds a {tok.config.type!r} tokenizer; export needs a 'fast' one"
            )
        out = export_lerobot_fast(tok, cfg.output_dir)
        logger.info("exported %s to %s (LeRobot FAST format)", cfg.export_from, out)
        return out
    from lerobot_salt.data.reading import check_dataset_dir, load_episodes
    from lerobot_salt.tokenizers.chunking import chunk_episode, locate_in_episodes
    from lerobot_salt.tokenizers.normalization import compute_action_stats, normalize_actions

    art = read_lerobot_fast(cfg.import_from)  # fails before the dataset is read
    if cfg.dataset.root is None:
        raise ValueError(
            "--import_from needs --dataset.root: the dataset's actions give the statistics and the rate"
        )
    check_dataset_dir(cfg.dataset.root)
    d = cfg.action_dim if cfg.action_dim is not None else art.action_dim
    episodes = load_episodes(
        cfg.dataset.repo_id, cfg.dataset.root, action_key=cfg.dataset.action_key, action_dim=d
    )
    actions = np.concatenate([ep.actions for ep in episodes])
    stats = compute_action_stats(
        actions, tuple(cfg.gripper_dims), locate=locate_in_episodes(episodes), quantile=cfg.stats_quantile
    )
    t = cfg.chunk_size if cfg.chunk_size is not None else art.time_horizon
    if t is None:
        raise ValueError(
            f"{cfg.import_from}: {PROCESSOR_CONFIG_NAME} leaves time_horizon null: pass --chunk_size"
        )
    raw = torch.from_numpy(np.concatenate([chunk_episode(ep.actions, t)[0] for ep in episodes]))
    tok = import_lerobot_fast(
        cfg.import_from,
        normalize_actions(raw, stats),
        stats=stats,
        chunk_size=cfg.chunk_size,
        action_dim=cfg.action_dim if cfg.action_dim is not None else int(actions.shape[1]),
        gripper_dims=cfg.gripper_dims,
    )
    tok.config.stats_quantile = cfg.stats_quantile
    out = tok.save_pretrained(cfg.output_dir)
    logger.info(
        "imported %s: %d ids, %.2f tokens per chunk on %d chunks of %s; saved to %s",
        cfg.import_from,
        tok.vocab_size,
        tok.tokens_per_chunk,
        raw.shape[0],
        cfg.dataset.root,
        out,
    )
    return out


def main() -> None:
    """``lerobot-salt-fast-interop`` (LeRobot's parser and logging, like every CLI here)."""
    from lerobot.configs import parser
    from lerobot.utils.utils import init_logging

    from lerobot_salt.scripts import run_cli

    init_logging()
    run_cli(parser.wrap()(run_interop))
