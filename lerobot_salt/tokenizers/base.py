"""The action-tokenizer interface shared by Bin, FAST and the residual VQ-VAE (SALT trains a VQ-VAE).

A tokenizer maps a *normalized* action chunk to a short sequence of integer ids and back:

    raw chunk (B, T, D) --normalize--> [-1, 1] --encode--> ids (B, L) in [0, vocab_size) --decode--> (B, T, D)

Normalization statistics (quantile q01/q99, binary gripper) live with the tokenizer and are applied by
:meth:`ActionTokenizer.normalize` (outside pipelines) or by LeRobot's normalizer fed with
:func:`~lerobot_salt.tokenizers.normalization.lerobot_stats` (inside pipelines) -- never both.

Every tokenizer is an ``nn.Module`` so that its state (statistics, codebooks, decoder weights, and FAST's
BPE vocabulary stored as a byte tensor) travels in one ``state_dict``: a policy that holds the tokenizer as
a frozen sub-module is self-contained. Artifacts are a directory with ``tokenizer_config.json`` (the
config, including its ``type``), ``model.safetensors`` (the state dict) and a ``README.md`` model card;
:meth:`from_pretrained` reads a local directory or a Hub repo id through the same code path.

**Integrity.** ``save_pretrained`` records the sha256 of ``model.safetensors`` in the config
(``"sha256": {"model.safetensors": "<hex>"}``); ``from_pretrained`` checks it before reading the weights and
raises :class:`ArtifactCorruptedError` (``artifact corrupted: <file> sha256 mismatch ...``) on a flipped byte.
Artifacts saved before the hash existed load as before (nothing to check); for every artifact the weights
must parse, hold only finite values and carry valid statistics (finite, ``q99 >= q01``), or the load fails
with the same error type naming the file. An argument that looks like a path (absolute, ``./``, ``../``,
``~``, several ``/``, or a parent directory that exists) is never sent to the Hub: a missing one is
``no such directory``.

**Capabilities.** What a consumer (training, a policy's action vocabulary, a processor step) may need to
know about a family is declared here, never found by testing a family's class or name:

- trained or fitted: ``config.make_objective(tokenizer, episodes)`` returns the :class:`TrainingObjective`
  of a trained family (VQ-VAE, SALT) and None for a fitted one, whose :meth:`ActionTokenizer.fit` learns
  from normalized chunks in one pass (Bin, FAST);
- the ids allowed at each position: :attr:`ActionTokenizer.codebook_per_position` (position ``j``'s ids index
  its own codebook, as residual-VQ groups do) and :attr:`ActionTokenizer.stop_rule` (None for a fixed
  number of ids per chunk; else the budget each id spends, FAST's coefficients);
- another library's artifact: :meth:`TokenizerConfig.foreign_artifact_error` names a directory a family
  recognises but ``from_pretrained`` cannot read (LeRobot's FAST processor) and how to convert it;
- the fallback for an invalid decode: :meth:`ActionTokenizer.decode` takes the previously executed action
  for every family (``prev_action``), and :meth:`ActionTokenizer.fallback_chunk` says what an invalid row
  holds instead of its best-effort reconstruction (None: keep that).

**One registry.** A family registers its config with ``@TokenizerConfig.register_subclass(name)`` (draccus'
choice registry, which the CLI parses) and its tokenizer class names that config as ``config_class``, which
links the two; :meth:`ActionTokenizer.from_config` is the one constructor from (config JSON, state).

Axis letters: B batch, T chunk steps (8), D action dims (7), L token positions per chunk.
"""

from __future__ import annotations

import abc
import builtins
import hashlib
import json
import math
import os
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple

import draccus
import numpy as np
import torch
from huggingface_hub import HfApi, ModelCard, snapshot_download
from safetensors.torch import load_file, save_file
from torch import nn

from lerobot_salt.atomic import atomic_directory
from lerobot_salt.tokenizers.normalization import (
    ActionStats,
    canonicalize,
    check_stats,
    check_stats_quantile,
    normalize_actions,
    unnormalize_actions,
)

if TYPE_CHECKING:
    from lerobot_salt.tokenizers.chunking import Episode, EpisodeBatch

CONFIG_NAME = "tokenizer_config.json"
WEIGHTS_NAME = "model.safetensors"
# Config entry that maps each weights/stats file to its sha256 (hex), written by save_pretrained.
HASH_KEY = "sha256"
# Normalized values may exceed [-1, 1] by float rounding; anything further out was not normalized.
NORMALIZED_TOLERANCE = 1e-5


class ArtifactCorruptedError(ValueError):
    """A saved tokenizer's files do not match their recorded hash, do not parse, or hold unusable values."""


def file_sha256(path: str | os.PathLike) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def looks_like_local_path(name: str) -> bool:
    """Whether ``name`` is meant as a local path rather than a Hub repo id (``name`` or ``owner/name``).

    True when it is absolute, starts with ``~``, ``./`` or ``../`` (or is ``.`` / ``..``), holds a backslash
    or more than one ``/``, or its parent directory exists locally (``outputs/tokk`` beside ``outputs/``).
    """
    if os.path.isabs(name) or name in (".", "..") or name.startswith(("~", "./", "../", ".\\", "..\\")):
        return True
    if "\\" in name or name.count("/") > 1 or (os.sep != "/" and os.sep in name):
        return True
    return "/" in name and Path(name).parent.is_dir()


def check_artifact_path(pretrained: str | os.PathLike) -> bool:
    """The local half of :func:`resolve_artifact_dir`, with no Hub call: True for an existing directory.

    False for a Hub repo id (left to the Hub); a path-like argument (:func:`looks_like_local_path`, or an
    ``os.PathLike``) that is not a directory raises. CLIs call it on their tokenizer arguments before reading
    any data, so a typo fails at once.

    Raises:
        FileNotFoundError: ``no such directory: <path> (<absolute path>); ...``.
        NotADirectoryError: ``pretrained`` is a file.
    """
    name = os.fspath(pretrained)
    path = Path(name).expanduser()
    if path.is_dir():
        return True
    if path.exists():
        raise NotADirectoryError(
            f"{name} is a file; pass the directory save_pretrained wrote ({CONFIG_NAME} inside)"
        )
    if isinstance(pretrained, os.PathLike) or looks_like_local_path(name):
        raise FileNotFoundError(
            f"no such directory: {name} ({path.absolute()}); pass the directory save_pretrained wrote (it holds "
            f"{CONFIG_NAME}) or a Hub repo id 'owner/name' (a path-like argument is never looked up on the Hub)"
        )
    return False


def resolve_artifact_dir(
    pretrained: str | os.PathLike,
    revision: str | None = None,
    *,
    cache_dir: str | os.PathLike | None = None,
    force_download: bool = False,
    local_files_only: bool = False,
    token: str | bool | None = None,
) -> Path:
    """The local directory of a saved artifact: ``pretrained`` itself, or its Hub snapshot.

    A Hub repo id goes through ``huggingface_hub.snapshot_download`` with the given ``revision`` (branch, tag
    or commit), ``cache_dir``, ``force_download``, ``local_files_only`` and ``token`` (only the ones set are
    passed; the rest keep the Hub library's defaults, ``HF_HUB_OFFLINE`` included).

    Raises:
        FileNotFoundError: ``no such directory`` for a path-like argument that does not exist (never sent to
            the Hub), or a Hub id that could not be fetched (with the Hub's reason).
        NotADirectoryError: when ``pretrained`` is a file.
    """
    name = os.fspath(pretrained)
    if check_artifact_path(pretrained):
        return Path(name).expanduser()
    options = {
        "cache_dir": cache_dir,
        "force_download": force_download or None,
        "local_files_only": local_files_only or None,
        "token": token,
    }
    try:
        return Path(
            snapshot_download(
                repo_id=name, revision=revision, **{k: v for k, v in options.items() if v is not None}
            )
        )
    except Exception as e:
        at = f" at revision {revision!r}" if revision else ""
        raise FileNotFoundError(
            f"{name!r} is not a local directory, and the Hub repo {name!r}{at} could not be fetched "
            f"({type(e).__name__}: {e})"
        ) from e


# The keyword arguments of resolve_artifact_dir that from_pretrained passes on (the rest override config fields).
HUB_OPTIONS = ("cache_dir", "force_download", "local_files_only", "token")

# Every file save_pretrained writes: what a later save may replace in that directory.
ARTIFACT_FILES = (CONFIG_NAME, WEIGHTS_NAME, "README.md")


def is_tokenizer_artifact(directory: Path) -> bool:
    """Whether ``directory`` holds a saved action tokenizer: a JSON-object config of a registered ``type``."""
    try:
        raw = json.loads((directory / CONFIG_NAME).read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return isinstance(raw, dict) and raw.get("type") in TokenizerConfig.get_known_choices()


class TokenIds(NamedTuple):
    """Encoded chunks."""

    ids: torch.Tensor  # (B, L) int64 in [0, vocab_size); padded positions hold 0
    mask: torch.Tensor  # (B, L) bool, True where the token is real (FAST pads to the batch's longest)


class Decoded(NamedTuple):
    """Decoded chunks, with an explicit validity flag: a malformed id sequence is never silently zeros."""

    actions: torch.Tensor  # (B, T, D) float32, normalized units, always finite and within [-1, 1]
    valid: torch.Tensor  # (B,) bool, False where the ids did not form a decodable chunk


class StopRule(NamedTuple):
    """How a variable-length chunk ends: each id spends part of a fixed budget; a chunk spends exactly all.

    An id ``v`` may follow a prefix while the prefix's spend plus ``costs[v]`` stays within ``budget``; the
    chunk is complete when the spend reaches ``budget`` (FAST: the T * D DCT coefficients its ids spell).
    """

    costs: torch.Tensor  # (V,) int64 >= 1: budget units id v spends
    budget: int  # units per chunk; also an upper bound on the ids per chunk (every cost is >= 1)


@dataclass
class TokenizerConfig(draccus.ChoiceRegistry):
    """Fields every tokenizer family shares; families subclass and register with a ``type`` name.

    The tokenizer class a config builds is :attr:`tokenizer_class` (set by the class that declares this
    config as its ``config_class``); a trained family also overrides :meth:`make_objective`.
    """

    # The ActionTokenizer subclass this config builds; linked by that subclass's `config_class`. (builtins:
    # inside this class `type` is the property below, and draccus evaluates these annotations.)
    tokenizer_class: ClassVar[builtins.type[ActionTokenizer]]
    # How model cards and reports name the family (None: its type name).
    display_name: ClassVar[str | None] = None

    # Chunk length T in steps (the paper: 8 steps at 5 Hz).
    chunk_size: int = 8
    # Action dimension D (BridgeV2: delta xyz, delta roll/pitch/yaw, gripper).
    action_dim: int = 7
    # Dimensions that are binary gripper signals (thresholded at raw 0.5, never binned or regressed).
    gripper_dims: list[int] = field(default_factory=lambda: [6])
    # Normalization bounds: the per-dim quantiles q and 1 - q of the training actions map to -1 / +1 and
    # anything beyond is clipped (0.01: OpenVLA / miniVLA's q01 / q99; 0: min / max, the training data is
    # never clipped). Used when the statistics are computed; artifacts saved without the field used 0.01.
    stats_quantile: float = 0.01

    def __post_init__(self) -> None:
        check_stats_quantile(self.stats_quantile, "stats_quantile")
        if self.chunk_size < 1 or self.action_dim < 1:
            raise ValueError(
                f"chunk_size and action_dim must be >= 1, got {self.chunk_size} and {self.action_dim}"
            )
        bad = [g for g in self.gripper_dims if not 0 <= g < self.action_dim]
        if bad:
            raise ValueError(f"gripper_dims {bad} out of range for action_dim={self.action_dim}")

    @property
    def type(self) -> str:
        """Registered family name (``bin``, ``fast``, ``vqvae``, ``salt``)."""
        return self.get_choice_name(self.__class__)

    def build(self, stats: ActionStats | None = None) -> ActionTokenizer:
        """A new (unfitted / untrained) tokenizer of this config, with ``stats`` (None: identity)."""
        return self.tokenizer_class(self, stats)

    def make_objective(self, tokenizer: ActionTokenizer, episodes: list[Episode]) -> TrainingObjective | None:
        """What a trained family minimises over ``episodes`` (holding ``tokenizer``); None: a fitted family."""
        return None

    @classmethod
    def is_trained(cls) -> bool:
        """Whether the family is trained by an objective (it overrides :meth:`make_objective`), else fitted."""
        return cls.make_objective is not TokenizerConfig.make_objective

    def artifact_config(self) -> TokenizerConfig:
        """The config a saved artifact records (SALT: its plain VQ-VAE config; every other family: itself)."""
        return self

    @classmethod
    def foreign_artifact_error(cls, directory: Path, name: str | os.PathLike) -> str | None:
        """Capability: the one-line error for a directory in another library's format that this family knows.

        ``directory`` (given as ``name``) holds this family's artifact in a format
        :meth:`ActionTokenizer.from_pretrained` cannot read (FAST (LeRobot format): a LeRobot / openpi
        processor directory); the error says how to convert it. None: not such a directory.
        """
        return None


def get_tokenizer_class(name: str) -> type[ActionTokenizer]:
    """The tokenizer class of config ``type`` ``name``, with the valid list and a did-you-mean on a miss."""
    known = TokenizerConfig.get_known_choices()
    if name not in known:
        import difflib

        close = difflib.get_close_matches(name, known, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise ValueError(f"Unknown tokenizer type {name!r}; valid: {sorted(known)}.{hint}")
    return known[name].tokenizer_class


def register_tokenizer(name: str):
    """Deprecated (kept for one release): a class decorator linking config ``type`` ``name`` to ``cls``.

    A family now links itself by declaring ``config_class`` on its tokenizer class.
    """

    def wrap(cls: type[ActionTokenizer]) -> type[ActionTokenizer]:
        TokenizerConfig.get_choice_class(name).tokenizer_class = cls
        return cls

    return wrap


def _known_types() -> list[str]:
    return list(TokenizerConfig.get_known_choices())


def split_config(raw: Any, where: str) -> tuple[type[ActionTokenizer], dict[str, Any]]:
    """A tokenizer config JSON value -> (its class, the remaining fields).

    Raises a one-line ValueError when it is not a JSON object with a registered string ``type``; ``where``
    names the file or field in the message.
    """
    if not isinstance(raw, dict):
        raise ValueError(
            f"{where}: expected a JSON object with a 'type' entry ({', '.join(sorted(_known_types()))}) and "
            f"the config fields, got a JSON {type(raw).__name__}"
        )
    raw = dict(raw)
    if "type" not in raw:
        raise ValueError(
            f"{where}: no 'type' entry; add one of {sorted(_known_types())} (got keys {sorted(raw)})"
        )
    type_name = raw.pop("type")
    if not isinstance(type_name, str):
        raise ValueError(
            f"{where}: 'type' must be a string, one of {sorted(_known_types())}; got {type_name!r}"
        )
    return get_tokenizer_class(type_name), raw


def _check_hashes(directory: Path, hashes: Any) -> None:
    """Compare each file's sha256 with the one the config records (None: an artifact from before hashes)."""
    if hashes is None:
        return
    if not isinstance(hashes, dict):
        raise ArtifactCorruptedError(
            f"artifact corrupted: {directory / CONFIG_NAME}: {HASH_KEY!r} must map file names to sha256 hex"
        )
    for name, recorded in hashes.items():
        if not isinstance(name, str) or Path(name).name != name or name in (".", ".."):
            raise ArtifactCorruptedError(
                f"artifact corrupted: {directory / CONFIG_NAME}: {HASH_KEY!r} names {name!r}, not a file name"
            )
        file = directory / name
        if not file.is_file():
            raise ArtifactCorruptedError(
                f"artifact corrupted: {file} is missing ({CONFIG_NAME} records its sha256)"
            )
        actual = file_sha256(file)
        if actual != recorded:
            raise ArtifactCorruptedError(
                f"artifact corrupted: {file} sha256 mismatch ({CONFIG_NAME} records {recorded}, the file has "
                f"{actual}); save the tokenizer again or download a fresh copy"
            )


def check_normalized_chunks(
    chunks: torch.Tensor | np.ndarray, tokenizer: ActionTokenizer, name: str = "chunks"
) -> torch.Tensor:
    """Validate chunks given to ``fit``: finite, shaped (N, T, D), within [-1, 1], binary gripper dims.

    Args:
        chunks: normalized chunks, shape (N, T, D) (numpy or torch).
        tokenizer: the tokenizer whose config gives T, D and the gripper dims.
        name: what to call the array in error messages.

    Returns:
        The chunks as a float64 CPU tensor (N, T, D).

    Raises:
        ValueError: naming the chunk, step and dim of the first bad value, and what to do about it.
    """
    x = torch.as_tensor(np.asarray(chunks) if not isinstance(chunks, torch.Tensor) else chunks)
    x = x.detach().to("cpu", torch.float64)
    tokenizer.check_chunks(x)
    if x.shape[0] == 0:
        raise ValueError(f"{name} is empty: fit needs at least one (T, D) chunk")
    out = x.abs() > 1.0 + NORMALIZED_TOLERANCE
    if out.any():
        n, t, d = (int(i) for i in out.nonzero()[0])
        raise ValueError(
            f"{name}[{n}] step {t} dim {d} = {x[n, t, d].item():.4g} is outside [-1, 1]: fit expects "
            "normalized chunks; call tokenizer.normalize(raw) (with fitted stats) first"
        )
    for g in tokenizer.config.gripper_dims:
        bad = x[..., g].abs() != 1.0
        if bad.any():
            n, t = (int(i) for i in bad.nonzero()[0])
            raise ValueError(
                f"{name}[{n}] step {t} gripper dim {g} = {x[n, t, g].item():.4g} is not -1 or +1: "
                "gripper dims must be binary after normalization (tokenizer.normalize thresholds them)"
            )
    return x


def compact_ids(
    ids: torch.Tensor, mask: torch.Tensor | None, length: int, fill: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Gather each row's real ids, in order, into exactly ``length`` slots.

    Args:
        ids: (B, L) integer ids.
        mask: (B, L) bool, True where a position is real; None means all are real.
        length: slots per row in the output.
        fill: value for slots beyond a row's real ids.

    Returns:
        ``(compact (B, length) int64, n_real (B,) int64)``; rows with more than ``length`` real ids are cut.
    """
    ids = torch.as_tensor(ids).long()
    if ids.ndim != 2:
        raise ValueError(f"expected integer ids of shape (B, L), got {ids.dtype} {tuple(ids.shape)}")
    if mask is None:
        mask = torch.ones_like(ids, dtype=torch.bool)
    mask = torch.as_tensor(mask, dtype=torch.bool, device=ids.device)
    if mask.shape != ids.shape:
        raise ValueError(f"mask shape {tuple(mask.shape)} does not match ids shape {tuple(ids.shape)}")
    b, seq = ids.shape
    n_real = mask.sum(dim=1)  # (B,)
    order = torch.argsort((~mask).to(torch.int8), dim=1, stable=True)  # real positions first, in order
    gathered = ids.gather(1, order)  # (B, L)
    out = torch.full((b, length), fill, dtype=torch.long, device=ids.device)
    k = min(length, seq)
    out[:, :k] = gathered[:, :k]
    slot = torch.arange(length, device=ids.device).expand(b, length)
    out = torch.where(slot < n_real[:, None], out, torch.full_like(out, fill))
    return out, n_real


class TrainingObjective(nn.Module, abc.ABC):
    """What a trained tokenizer family optimises; holds the tokenizer as ``.tokenizer``.

    ``forward`` calls :meth:`loss`, so a ``DistributedDataParallel`` wrapper synchronises gradients. Only its
    trainable parameters and its buffers are checkpointed (a frozen LM inside SALT's objective is not).
    """

    tokenizer: ActionTokenizer

    def forward(self, batch: EpisodeBatch) -> tuple[torch.Tensor, dict[str, float]]:
        """Same as :meth:`loss` (the entry point DDP wraps)."""
        return self.loss(batch)

    @abc.abstractmethod
    def loss(self, batch: EpisodeBatch) -> tuple[torch.Tensor, dict[str, float]]:
        """Scalar loss to minimise and float metrics to log."""


class ActionTokenizer(nn.Module, abc.ABC):
    """Base class: normalization, the encode/decode contract, the capabilities, rate figures and Hub I/O.

    A family implements :meth:`_encode` / :meth:`_decode` on inputs this class has already checked and
    canonicalized; :meth:`encode` and :meth:`decode` are the public entry points.
    """

    config_class: ClassVar[type[TokenizerConfig]]
    # Capability: position j's ids index position j's own codebook (residual-VQ groups), so the same id at
    # two positions means unrelated things; False: an id means the same at every position (Bin, FAST).
    codebook_per_position: ClassVar[bool] = False

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "config_class" in cls.__dict__:  # the family's class: its config builds it
            cls.config_class.tokenizer_class = cls

    def __init__(self, config: TokenizerConfig, stats: ActionStats | None = None):
        super().__init__()
        self.config = config
        d = config.action_dim
        # Statistics are buffers so they travel with state_dict(); identity (-1, 1) until fitted.
        q01 = stats.q01 if stats is not None else -torch.ones(d)
        q99 = stats.q99 if stats is not None else torch.ones(d)
        if q01.numel() != d:
            raise ValueError(f"stats have {q01.numel()} dims but config.action_dim is {d}")
        self.register_buffer("stats_q01", q01.float().clone())
        self.register_buffer("stats_q99", q99.float().clone())

    # ----------------------------------------------------------------- normalization
    @property
    def stats(self) -> ActionStats:
        """The normalization statistics (CPU tensors)."""
        return ActionStats(
            q01=self.stats_q01.detach().cpu(),
            q99=self.stats_q99.detach().cpu(),
            gripper_dims=tuple(self.config.gripper_dims),
        )

    def set_stats(self, stats: ActionStats) -> None:
        """Replace the normalization statistics (used when fitting)."""
        self.stats_q01.copy_(stats.q01)
        self.stats_q99.copy_(stats.q99)

    def normalize(self, raw: torch.Tensor) -> torch.Tensor:
        """Raw actions (..., D) -> normalized (..., D) with this tokenizer's statistics."""
        return normalize_actions(raw, self.stats)

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        """Normalized actions (..., D) -> raw units (..., D)."""
        return unnormalize_actions(x, self.stats)

    # ----------------------------------------------------------------- the contract
    @property
    @abc.abstractmethod
    def vocab_size(self) -> int:
        """Number of distinct ids V; every id is in [0, V)."""

    @property
    @abc.abstractmethod
    def tokens_per_chunk(self) -> float:
        """Tokens per chunk K (the mean over the fitting data for variable-length FAST)."""

    @property
    def max_tokens_per_chunk(self) -> int:
        """Upper bound on L, used by policies to size their decode loop."""
        return math.ceil(self.tokens_per_chunk)

    @property
    def bits_per_timestep(self) -> float:
        """The paper's rate: ``K * log2(V) / T``."""
        return self.tokens_per_chunk * math.log2(self.vocab_size) / self.config.chunk_size

    @property
    def stop_rule(self) -> StopRule | None:
        """Capability: how a variable-length chunk ends; None when every chunk has ``max_tokens_per_chunk`` ids."""
        return None

    @property
    def prefix_groups(self) -> int:
        """Capability: residual groups whose prefixes :meth:`decode_prefix` decodes (a rate ladder); 0: none."""
        return 0

    def decode_prefix(self, ids: torch.Tensor, num_groups: int, mask: torch.Tensor | None = None) -> Decoded:
        """Decode from the first ``num_groups`` residual groups only (families with ``prefix_groups > 0``)."""
        raise NotImplementedError(
            f"{type(self).__name__} has no residual-group prefixes (prefix_groups is 0)"
        )

    def fit(self, chunks: torch.Tensor | np.ndarray) -> ActionTokenizer:
        """Fit on normalized chunks (N, T, D) in one pass and return ``self`` (fitted families only)."""
        raise TypeError(
            f"a {self.config.type!r} tokenizer is trained, not fitted: train it with its config's objective "
            "(lerobot-salt-train-tokenizer)"
        )

    def encode(self, actions: torch.Tensor) -> TokenIds:
        """Normalized chunks (B, T, D) -> ids (B, L) with mask; inputs are canonicalized (clip, gripper sign)."""
        self.check_chunks(actions)
        return self._encode(canonicalize(actions, tuple(self.config.gripper_dims)))

    def decode(
        self, ids: torch.Tensor, mask: torch.Tensor | None = None, prev_action: torch.Tensor | None = None
    ) -> Decoded:
        """Ids (B, L) [with mask] -> normalized chunks (B, T, D) (canonical) and a validity flag per chunk.

        Args:
            ids: (B, L) integer ids (:meth:`as_id_tensor`'s rule); positions where ``mask`` is False are
                ignored (pass the mask: pad id 0 is a real id).
            mask: (B, L) bool, or None when every position is real.
            prev_action: (B, D) the normalized action executed last; an invalid row holds
                ``fallback_chunk(prev_action)`` where the family defines one (FAST's ``on_invalid="hold"``);
                ignored otherwise.
        """
        ids = self.as_id_tensor(ids)
        if ids.ndim != 2:
            raise ValueError(f"expected integer ids of shape (B, L), got {ids.dtype} {tuple(ids.shape)}")
        if mask is not None and tuple(mask.shape) != tuple(ids.shape):
            raise ValueError(f"mask shape {tuple(mask.shape)} does not match ids shape {tuple(ids.shape)}")
        fallback = self.fallback_chunk(prev_action)
        if fallback is not None and fallback.shape[0] != ids.shape[0]:
            raise ValueError(f"prev_action has {fallback.shape[0]} rows for {ids.shape[0]} token sequences")
        actions, valid = self._decode(ids, mask)
        actions = canonicalize(actions, tuple(self.config.gripper_dims)).float()
        if fallback is not None and not bool(valid.all()):
            actions = torch.where(
                valid[:, None, None].to(actions.device), actions, fallback.to(actions.device)
            )
        return Decoded(actions=actions.to(ids.device), valid=valid.to(ids.device))

    def fallback_chunk(self, prev_action: torch.Tensor | None) -> torch.Tensor | None:
        """Capability: the chunk (B, T, D) an invalid row holds; None keeps the best-effort reconstruction."""
        return None

    @abc.abstractmethod
    def _encode(self, actions: torch.Tensor) -> TokenIds:
        """Canonical, checked normalized chunks (B, T, D) -> ids (B, L) with mask."""

    @abc.abstractmethod
    def _decode(self, ids: torch.Tensor, mask: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """Integer ids (B, L) [mask (B, L)] -> (raw chunks (B, T, D) before canonicalization, valid (B,))."""

    def check_chunks(self, actions: torch.Tensor) -> None:
        """Raise a specific error when ``actions`` is not a finite (B, T, D) batch for this tokenizer."""
        t, d = self.config.chunk_size, self.config.action_dim
        if actions.ndim != 3:
            raise ValueError(f"expected action chunks of shape (B, {t}, {d}), got {tuple(actions.shape)}")
        if actions.shape[1] != t:
            raise ValueError(f"chunk length {actions.shape[1]} does not match the tokenizer's chunk_size={t}")
        if actions.shape[2] != d:
            raise ValueError(f"action dim {actions.shape[2]} does not match the tokenizer's action_dim={d}")
        finite = torch.isfinite(actions)
        if not finite.all():
            b, s, k = (int(i) for i in (~finite).nonzero()[0])
            raise ValueError(f"non-finite action in chunk {b}, step {s}, dim {k}: {actions[b, s, k].item()}")

    @staticmethod
    def as_id_tensor(ids: torch.Tensor | np.ndarray | list[int], name: str = "token ids") -> torch.Tensor:
        """The one rule for ids given to ``decode`` (and FAST's sequence helpers): an integer dtype.

        A tensor is returned as is; a numpy array or (nested) list is converted (an empty list gives int64).

        Raises:
            TypeError: on a float, bool or complex dtype: a float id such as 3.7 is never truncated to 3.
        """
        if not isinstance(ids, torch.Tensor):
            arr = np.asarray(ids)
            if arr.size == 0 and not isinstance(ids, np.ndarray):
                arr = arr.astype(np.int64)  # [] parses as float64
            if arr.dtype == object:
                raise TypeError(f"{name} must be an integer array, got a ragged or mixed sequence")
            ids = torch.as_tensor(arr)
        if ids.dtype == torch.bool or ids.is_floating_point() or ids.is_complex():
            raise TypeError(
                f"{name} must have an integer dtype, got {ids.dtype}: ids are indices into the vocabulary; cast "
                "with .long() only if the values are whole numbers (a float id is not rounded or truncated)"
            )
        return ids

    def check_ids(self, ids: torch.Tensor) -> None:
        """Raise when ``ids`` is not integer (TypeError) or holds values outside [0, vocab_size) (ValueError)."""
        ids = self.as_id_tensor(ids)
        if ids.numel() and (int(ids.min()) < 0 or int(ids.max()) >= self.vocab_size):
            raise ValueError(
                f"token ids out of range: min {int(ids.min())}, max {int(ids.max())}, vocab_size {self.vocab_size}"
            )

    # ----------------------------------------------------------------- Hub I/O
    def config_dict(self) -> dict[str, Any]:
        """JSON form of the config an artifact records (:meth:`TokenizerConfig.artifact_config`), ``type`` first.

        This is the one place where a SALT tokenizer's config becomes the plain ``vqvae`` one it saves as.
        """
        config = self.config.artifact_config()
        return {"type": config.type, **asdict(config)}

    @classmethod
    def from_config(
        cls, raw: Any, state: dict[str, torch.Tensor] | None = None, where: str = "tokenizer_config"
    ) -> ActionTokenizer:
        """The one constructor: a tokenizer from its config JSON (``type`` + fields) and, if given, its state.

        Args:
            raw: the config JSON (as :meth:`config_dict` writes it).
            state: the tokenizer's ``state_dict`` (loaded strictly); None leaves it unfitted.
            where: the file or field the config / state came from, named in error messages.

        Raises:
            ValueError: a config that is not a JSON object with a registered ``type``.
            ArtifactCorruptedError: state with NaN/inf values, other keys or shapes, or invalid statistics.
        """
        tok_cls, fields = split_config(raw, where)
        if cls is not ActionTokenizer and not issubclass(tok_cls, cls):
            raise TypeError(f"{where} holds a {raw['type']!r} tokenizer, not a {cls.__name__}")
        tok = tok_cls(draccus.decode(tok_cls.config_class, fields))
        if state is None:
            return tok
        for key, value in state.items():
            if value.is_floating_point() and not bool(torch.isfinite(value).all()):
                raise ArtifactCorruptedError(
                    f"artifact corrupted: {where}: tensor {key!r} holds NaN/inf values"
                )
        try:
            tok.load_state_dict(state, strict=True)
        except (ValueError, RuntimeError) as e:
            raise ArtifactCorruptedError(f"artifact corrupted: {where}: {e}") from e
        return tok.eval()

    def model_card(
        self,
        metrics: dict[str, Any] | None = None,
        train_config: dict[str, Any] | None = None,
        repo_id: str | None = None,
        has_curves: bool = False,
    ) -> ModelCard:
        """The Hub model card (``lerobot_salt.tokenizers.card.tokenizer_card``): metadata, rate, metrics, usage."""
        from lerobot_salt.tokenizers.card import tokenizer_card

        return tokenizer_card(self, metrics, train_config, repo_id=repo_id, has_curves=has_curves)

    def _write(self, directory: Path, card: ModelCard | None = None) -> None:
        """Write weights, config (with the weights' sha256) and card into an existing, empty directory."""
        state = {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}
        save_file(state, str(directory / WEIGHTS_NAME))
        config = {**self.config_dict(), HASH_KEY: {WEIGHTS_NAME: file_sha256(directory / WEIGHTS_NAME)}}
        (directory / CONFIG_NAME).write_text(json.dumps(config, indent=2))
        (card if card is not None else self.model_card()).save(directory / "README.md")

    def save_pretrained(self, save_directory: str | os.PathLike, card: ModelCard | None = None) -> Path:
        """Write the artifact atomically (``lerobot_salt.atomic.atomic_directory``); ``"."`` works.

        ``card`` replaces the default model card (e.g. one with the run's metrics, see :meth:`model_card`).

        Only a previous tokenizer artifact's files (:data:`ARTIFACT_FILES`, beside a ``tokenizer_config.json``
        of a registered type) are replaced; other files in the directory are kept, and a foreign file with one
        of those names is refused with a ``FileExistsError``.
        """
        target = Path(save_directory)
        with atomic_directory(
            target, owned=ARTIFACT_FILES, marker=CONFIG_NAME, is_ours=is_tokenizer_artifact,
            kind="lerobot-salt action tokenizer",
        ) as tmp:  # fmt: skip
            self._write(tmp, card)
        return target

    @classmethod
    def from_pretrained(
        cls, pretrained: str | os.PathLike, revision: str | None = None, **kwargs: Any
    ) -> ActionTokenizer:
        """Load any saved tokenizer from a local directory or a Hub repo id (``user/repo``).

        Called on the base class it dispatches on the saved ``type``; on a subclass it also checks it. The Hub
        arguments (:data:`HUB_OPTIONS`: ``cache_dir``, ``force_download``, ``local_files_only``, ``token``, as
        :func:`resolve_artifact_dir` takes them; ``revision``: branch, tag or commit sha) are ignored for a
        local directory; other keyword arguments override saved config fields.

        Raises:
            FileNotFoundError: no such directory / Hub repo, or no config or weights in it.
            ValueError: a config that is not a JSON object with a registered ``type``.
            ArtifactCorruptedError: a sha256 mismatch, weights that do not parse or hold NaN/inf, invalid
                statistics (see the module docstring).
        """
        hub = {k: kwargs.pop(k) for k in HUB_OPTIONS if k in kwargs}
        config_overrides = kwargs
        path = resolve_artifact_dir(pretrained, revision, **hub)
        cfg_file, weights = path / CONFIG_NAME, path / WEIGHTS_NAME
        if not cfg_file.is_file():
            raise FileNotFoundError(f"{pretrained}: no {CONFIG_NAME}; is this a lerobot-salt tokenizer?")
        try:
            raw = json.loads(cfg_file.read_text())
        except ValueError as e:  # JSONDecodeError and UnicodeDecodeError
            raise ArtifactCorruptedError(f"artifact corrupted: {cfg_file} is not valid JSON ({e})") from e
        hashes = raw.pop(HASH_KEY, None) if isinstance(raw, dict) else None
        if isinstance(raw, dict):
            raw.update(config_overrides)
        if isinstance(raw, dict) and "type" not in raw:  # another library's artifact a family can name?
            for config_cls in TokenizerConfig.get_known_choices().values():
                foreign = config_cls.foreign_artifact_error(path, pretrained)
                if foreign:
                    raise ValueError(foreign)
        tok_cls, _ = split_config(raw, str(cfg_file))
        if cls is not ActionTokenizer and not issubclass(tok_cls, cls):
            raise TypeError(f"{pretrained} holds a {raw['type']!r} tokenizer, not a {cls.__name__}")
        if not weights.is_file():
            raise FileNotFoundError(f"{pretrained}: no {WEIGHTS_NAME} beside {CONFIG_NAME}")
        _check_hashes(path, hashes)
        try:
            state = load_file(str(weights))
        except Exception as e:  # safetensors' SafetensorError is not an OSError / ValueError
            raise ArtifactCorruptedError(f"artifact corrupted: {weights} does not parse ({e})") from e
        return cls.from_config(raw, state, where=str(weights))

    def _load_from_state_dict(
        self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
    ):
        super()._load_from_state_dict(
            state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
        )
        # Whatever the route (from_pretrained, a processor step, a policy holding the tokenizer), loaded
        # statistics must be usable: NaN or q99 < q01 would decode to NaN actions flagged valid.
        if (prefix + "stats_q01" in state_dict or prefix + "stats_q99" in state_dict) and not (
            self.stats_q01.is_meta or self.stats_q99.is_meta
        ):
            try:
                check_stats(
                    self.stats_q01.detach().cpu(),
                    self.stats_q99.detach().cpu(),
                    tuple(self.config.gripper_dims),
                )
            except ValueError as e:
                raise ValueError(f"loaded tokenizer state ({prefix}stats_q01 / stats_q99): {e}") from e

    def push_to_hub(
        self,
        repo_id: str,
        private: bool | None = None,
        token: str | None = None,
        commit_message: str | None = None,
        *,
        revision: str | None = None,
        create_pr: bool = False,
        commit_description: str | None = None,
        extra_files: dict[str, str | os.PathLike] | None = None,
        card: ModelCard | None = None,
    ) -> str:
        """Upload the artifact to the Hub with ``huggingface_hub``; returns the commit (or PR) URL.

        Args:
            repo_id: the Hub model repo (``owner/name``), created when missing.
            private: create the repo as private (an existing repo keeps its visibility).
            token: a Hub token (None: the logged-in one / ``HF_TOKEN``).
            commit_message: default ``Upload <type> tokenizer``.
            revision: the branch to commit to (created from the default branch when missing); None: main.
            create_pr: open a pull request instead of committing to the branch.
            commit_description: the commit's (or PR's) description.
            extra_files: name in the repo -> local file, uploaded in the same commit (``metrics.json``,
                ``training_curves.png``, ``train_config.json``); a name that collides with an artifact file is
                refused.
            card: the model card (default: :meth:`model_card` with this repo id in the load snippet).
        """
        extra = {name: Path(p) for name, p in (extra_files or {}).items()}
        bad = [n for n in extra if not isinstance(n, str) or Path(n).name != n or n in (".", "..")]
        if bad:
            raise ValueError(f"extra_files: {bad} are not plain file names (the files go to the repo's root)")
        clash = sorted(set(extra) & set(ARTIFACT_FILES))
        if clash:
            raise ValueError(f"extra_files {clash} would replace the artifact's own files; rename them")
        missing = [str(p) for p in extra.values() if not p.is_file()]
        if missing:
            raise FileNotFoundError(f"extra_files: no such file: {', '.join(missing)}")
        api = HfApi(token=token)
        api.create_repo(repo_id, private=private, exist_ok=True, repo_type="model")
        upload_options: dict[str, Any] = {}
        if revision is not None:
            if not create_pr:
                api.create_branch(repo_id, branch=revision, exist_ok=True, repo_type="model")
            upload_options["revision"] = revision
        if create_pr:
            upload_options["create_pr"] = True
        if commit_description is not None:
            upload_options["commit_description"] = commit_description
        with tempfile.TemporaryDirectory() as tmp:
            self._write(Path(tmp), card if card is not None else self.model_card(repo_id=repo_id))
            for name, src in extra.items():
                (Path(tmp) / name).write_bytes(src.read_bytes())
            info = api.upload_folder(
                repo_id=repo_id,
                folder_path=tmp,
                commit_message=commit_message or f"Upload {self.config.type} tokenizer",
                **upload_options,
            )
        pr_url = getattr(info, "pr_url", None)
        return str(pr_url) if create_pr and pr_url else str(info)
