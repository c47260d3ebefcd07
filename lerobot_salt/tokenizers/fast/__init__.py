"""FAST, DCT + BPE action tokenization, written from the paper.

Pertsch et al. 2025, "FAST: Efficient Action Tokenization for Vision-Language-Action Models", Sec. 4.

Encode a normalized chunk x (T, D) in [-1, 1]:

    1. DCT-II, orthonormal, per dimension along time:   C = dct(x, axis=T)           (T, D), C[f, d]
    2. quantize:                                         q = round(scale * C)         integers
    3. flatten frequency-major (all dims at frequency 0, then frequency 1, ...): s[f * D + d] = q[f, d]
    4. shift by the fitted minimum and map each integer to one character:  chr(OFFSET + s - coeff_min)
    5. BPE over those characters (HF ``tokenizers``, vocab 1024, min_frequency 2) -> a variable number of ids

Decode inverts each step: ids -> characters -> integers -> (T, D) -> inverse DCT / scale. The gripper dims
are binary, so the decoded chunk is canonicalized (clipped to [-1, 1], gripper snapped to -1 / +1).

Departures from the reference code, and why:

- The BPE runs on the coefficient characters themselves (the ``tokenizers`` BPE model with no pre-tokenizer
  and an alphabet of exactly the fitted symbols), not through a byte-level wrapper: one symbol is one
  character, so no token can split a symbol's UTF-8 bytes, and a space-valued symbol is not a word boundary.
  Symbols start at ``OFFSET`` (U+0100) so the saved vocabulary is printable.
- Decoding never returns a silent all-zero chunk on a malformed sequence (openpi issues #299, #782, #833):
  every sample gets a ``valid`` flag, and ``on_invalid`` picks what invalid rows hold (see :class:`FastConfig`).
- Coefficients outside the fitted range (possible only for data unlike the fitting set) are clipped into it at
  encode time, with a warning, so that every normalized chunk is encodable.

For a constrained decoder, :attr:`FastTokenizer.stop_rule` (the base class's capability) spends
:attr:`FastTokenizer.token_symbol_counts`, the number of coefficients each id spells, from a budget of T * D:
a prefix is extendable by id ``v`` while ``count_symbols(prefix) + counts[v] <= T * D``, and it is finished
when :meth:`FastTokenizer.is_complete` holds. Any complete sequence has at most T * D ids.

Axis letters: B batch, N fitting chunks, T chunk steps (8), D action dims (7), L token positions.
"""

from __future__ import annotations

import itertools
import logging
import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
import torch
from scipy.fft import dct, idct
from tokenizers import Tokenizer, decoders, models, trainers

from lerobot_salt.tokenizers.base import (
    ActionTokenizer,
    StopRule,
    TokenIds,
    TokenizerConfig,
    check_normalized_chunks,
)
from lerobot_salt.tokenizers.normalization import ActionStats, canonicalize

logger = logging.getLogger(__name__)

# Convention: integer symbol s (already shifted to >= 0) is the character chr(OFFSET + s).
OFFSET = 0x100
# Largest alphabet the mapping allows before reaching the UTF-16 surrogate block (U+D800).
MAX_SYMBOLS = 0xD800 - OFFSET
# Scale search range for rate matching (log-bisection); tokens per chunk grows with the scale.
SCALE_SEARCH_RANGE = (1e-2, 1e3)
SCALE_SEARCH_STEPS = 40

OnInvalid = Literal["flag", "raise", "hold"]


def dct_coefficients(chunks: np.ndarray) -> np.ndarray:
    """Orthonormal DCT-II of each dimension along time, flattened frequency-major.

    Args:
        chunks: (B, T, D) normalized chunks.

    Returns:
        (B, T * D) float64 coefficients, index ``f * D + d`` for frequency f of dim d.
    """
    c = dct(np.asarray(chunks, dtype=np.float64), type=2, norm="ortho", axis=1)  # (B, T, D), axis 1 = freq
    return c.reshape(
        c.shape[0], c.shape[1] * c.shape[2]
    )  # (B, T * D): row-major over (f, d) is frequency-major


def inverse_dct(coefficients: np.ndarray, chunk_size: int, action_dim: int) -> np.ndarray:
    """Inverse of :func:`dct_coefficients`: (B, T * D) frequency-major -> (B, T, D) float64."""
    c = np.asarray(coefficients, dtype=np.float64).reshape(-1, chunk_size, action_dim)  # (B, T, D)
    return idct(c, type=2, norm="ortho", axis=1)


def _to_strings(symbols: np.ndarray) -> list[str]:
    """(B, T * D) non-negative integer symbols -> one string per row (one character per symbol)."""
    b, k = symbols.shape
    text = (symbols + OFFSET).astype("<u4").tobytes().decode("utf-32-le")  # all rows, one decode
    return [text[i * k : (i + 1) * k] for i in range(b)]


def _from_string(text: str) -> np.ndarray:
    """Inverse of :func:`_to_strings`: a string -> (n,) int64 symbols, one per character."""
    return np.frombuffer(text.encode("utf-32-le"), dtype="<u4").astype(np.int64) - OFFSET


class _BPEFit(NamedTuple):
    """One BPE fitted at one scale."""

    bpe: Tokenizer
    coeff_min: int
    coeff_max: int
    lengths: np.ndarray  # (N,) tokens per fitting chunk


@TokenizerConfig.register_subclass("fast")
@dataclass
class FastConfig(TokenizerConfig):
    """FAST: DCT + BPE.

    Args:
        scale: multiplier applied to the DCT coefficients before rounding (the paper's default 10). With
            ``target_tokens_per_chunk`` set, ``fit`` searches it and writes the chosen value back here.
        vocab_size: BPE vocabulary size, including the coefficient alphabet (the paper: 1024).
        min_frequency: a pair must occur this often to be merged.
        target_tokens_per_chunk: rate matching: when set, ``fit`` picks the scale whose mean tokens per chunk
            on the fitting data is this value (the SALT paper compares tokenizers at ~7 tokens per 8-step
            chunk). None keeps ``scale``.
        target_tolerance: relative tolerance on that mean; the search stops inside it.
        on_invalid: what an invalid row of ``decode`` holds. ``"flag"``: a best-effort reconstruction (the
            coefficients read, truncated or zero-padded to T * D, i.e. missing high frequencies are dropped)
            with ``valid=False``; ``"raise"``: a ValueError naming the sample; ``"hold"``: every step of the
            chunk is "do not move, keep the gripper": non-gripper dims take the normalized value of a raw
            zero (a zero delta, meaningful for delta action spaces such as BridgeV2) and gripper dims the
            gripper of ``prev_action`` (required by ``decode``), with ``valid=False``.
    """

    display_name = "FAST"

    # Multiplier on DCT coefficients before rounding (rate / precision trade-off).
    scale: float = 10.0
    # BPE vocabulary size (ids are in [0, vocab_size)), including the coefficient alphabet.
    vocab_size: int = 1024
    # Minimum pair count for a BPE merge.
    min_frequency: int = 2
    # Rate matching: mean tokens per chunk to reach on the fitting data (searches `scale`); None = use `scale`.
    target_tokens_per_chunk: float | None = None
    # Relative tolerance of the rate-matching search.
    target_tolerance: float = 0.02
    # Decode policy for malformed id sequences: "flag" | "raise" | "hold".
    on_invalid: str = "flag"

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.scale > 0:
            raise ValueError(f"scale must be > 0, got {self.scale}")
        if self.vocab_size < 2:
            raise ValueError(f"vocab_size must be >= 2, got {self.vocab_size}")
        if self.min_frequency < 1:
            raise ValueError(f"min_frequency must be >= 1, got {self.min_frequency}")
        n = self.chunk_size * self.action_dim
        if self.target_tokens_per_chunk is not None and not 1 <= self.target_tokens_per_chunk <= n:
            raise ValueError(
                f"target_tokens_per_chunk must be in [1, chunk_size * action_dim = {n}], "
                f"got {self.target_tokens_per_chunk}"
            )
        if not 0 < self.target_tolerance < 1:
            raise ValueError(f"target_tolerance must be in (0, 1), got {self.target_tolerance}")
        if self.on_invalid not in ("flag", "raise", "hold"):
            raise ValueError(f"on_invalid must be 'flag', 'raise' or 'hold', got {self.on_invalid!r}")


class FastTokenizer(ActionTokenizer):
    """DCT + BPE with a variable number of ids per chunk; the BPE lives in ``state_dict`` as bytes.

    State (all in ``state_dict``): ``bpe_json`` (uint8, the ``tokenizers`` JSON; empty until fitted and
    resized on load), ``fitted_scale``, ``coeff_min`` / ``coeff_max`` (the fitted integer range; the alphabet
    is ``coeff_max - coeff_min + 1`` symbols), ``fitted_mean_tokens`` and ``fitted_max_tokens``.
    """

    config_class = FastConfig

    def __init__(self, config: FastConfig, stats: ActionStats | None = None):
        super().__init__(config, stats)
        self.config: FastConfig = config
        self.register_buffer("bpe_json", torch.zeros(0, dtype=torch.uint8))
        self.register_buffer("fitted_scale", torch.tensor(float(config.scale), dtype=torch.float64))
        self.register_buffer("coeff_min", torch.tensor(0, dtype=torch.int64))
        self.register_buffer("coeff_max", torch.tensor(-1, dtype=torch.int64))
        self.register_buffer("fitted_mean_tokens", torch.tensor(0.0, dtype=torch.float64))
        self.register_buffer("fitted_max_tokens", torch.tensor(0, dtype=torch.int64))
        self._bpe: Tokenizer | None = None
        self._symbol_counts: torch.Tensor | None = None

    # ----------------------------------------------------------------- state
    @property
    def is_fitted(self) -> bool:
        """Whether a BPE vocabulary is present (after ``fit`` or loading a fitted artifact)."""
        return self._bpe is not None

    def _require_fitted(self) -> Tokenizer:
        if self._bpe is None:
            raise RuntimeError(
                "FastTokenizer is not fitted: call fit(chunks) or load a fitted one with from_pretrained"
            )
        return self._bpe

    def _set_bpe(self, bpe: Tokenizer | None) -> None:
        self._bpe = bpe
        self._symbol_counts = None
        if bpe is not None:
            counts = torch.zeros(bpe.get_vocab_size(), dtype=torch.int64)
            for token, i in bpe.get_vocab().items():
                counts[i] = len(token)
            self._symbol_counts = counts

    def _load_from_state_dict(
        self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
    ):
        # The BPE JSON's length is only known from the checkpoint: resize the buffer before the copy.
        key = prefix + "bpe_json"
        if key in state_dict:
            self.bpe_json = torch.zeros_like(state_dict[key], dtype=torch.uint8, device=self.bpe_json.device)
        super()._load_from_state_dict(
            state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
        )
        if key in state_dict:
            raw = bytes(self.bpe_json.cpu().numpy().tobytes())
            try:
                bpe = Tokenizer.from_str(raw.decode("utf-8")) if raw else None
            except Exception as e:  # UnicodeDecodeError, or the tokenizers library's parse error
                raise ValueError(
                    f"FAST state {key!r} ({len(raw)} bytes) is not a valid BPE vocabulary, the artifact is "
                    f"corrupted ({type(e).__name__}: {e})"
                ) from e
            self._set_bpe(bpe)
            self._set_scale(float(self.fitted_scale))

    # ----------------------------------------------------------------- rate figures
    @property
    def vocab_size(self) -> int:
        """Ids in use: the trained BPE vocabulary (<= ``config.vocab_size``); the config value before fit."""
        return self._bpe.get_vocab_size() if self._bpe is not None else self.config.vocab_size

    @property
    def tokens_per_chunk(self) -> float:
        """Mean tokens per chunk on the fitting data."""
        self._require_fitted()
        return float(self.fitted_mean_tokens)

    @property
    def max_tokens_per_chunk(self) -> int:
        """Longest encoding of a fitting chunk (unseen chunks may need more, never more than T * D)."""
        self._require_fitted()
        return int(self.fitted_max_tokens)

    @property
    def scale(self) -> float:
        """The scale in use (fitted when rate matching): the one value encode and decode read."""
        return float(self.fitted_scale)

    def _set_scale(self, scale: float) -> None:
        """The one way to set the scale: the buffer (weights) and the config's copy (JSON) always agree."""
        self.fitted_scale.fill_(scale)
        self.config.scale = scale

    @property
    def n_symbols(self) -> int:
        """Size of the coefficient alphabet (fitted integer range)."""
        return int(self.coeff_max - self.coeff_min + 1)

    # ----------------------------------------------------------------- constrained decoding
    @property
    def valid_token_ids(self) -> torch.Tensor:
        """All ids a decoder may emit: ``arange(vocab_size)`` (every trained id spells >= 1 coefficient)."""
        return torch.arange(self.vocab_size)

    @property
    def stop_rule(self) -> StopRule:
        """Each id spends the coefficients it spells; a chunk spells exactly T * D."""
        return StopRule(
            costs=self.token_symbol_counts, budget=self.config.chunk_size * self.config.action_dim
        )

    @property
    def token_symbol_counts(self) -> torch.Tensor:
        """(V,) int64: number of DCT coefficients each id spells."""
        self._require_fitted()
        assert self._symbol_counts is not None
        return self._symbol_counts

    def count_symbols(self, ids: torch.Tensor | list[int]) -> int:
        """Coefficients spelled by a 1-D id sequence; raises ValueError on an out-of-range id."""
        ids = self.as_id_tensor(ids).long().reshape(-1).cpu()
        self.check_ids(ids)
        return int(self.token_symbol_counts[ids].sum())

    def is_complete(self, ids: torch.Tensor | list[int]) -> bool:
        """True when a 1-D id sequence is in range and spells exactly T * D coefficients (decodes validly)."""
        ids = self.as_id_tensor(ids).long().reshape(-1).cpu()
        if ids.numel() and (int(ids.min()) < 0 or int(ids.max()) >= self.vocab_size):
            return False
        return self.count_symbols(ids) == self.config.chunk_size * self.config.action_dim

    def quantized_coefficients(self, ids: torch.Tensor | list[int]) -> np.ndarray:
        """The integers ``round(scale * C)`` a 1-D id sequence spells, frequency-major (index ``f * D + d``).

        Raises:
            ValueError: on an id outside [0, vocab_size).
        """
        ids = self.as_id_tensor(ids).long().reshape(-1).cpu()
        self.check_ids(ids)
        return _from_string(self._require_fitted().decode(ids.tolist())) + int(self.coeff_min)

    # ----------------------------------------------------------------- fit
    def fit(self, chunks: torch.Tensor | np.ndarray) -> FastTokenizer:
        """Fit the BPE on normalized chunks (N, T, D); with ``target_tokens_per_chunk``, search the scale too.

        Returns:
            ``self``, fitted: ``tokens_per_chunk`` is the mean over ``chunks`` and ``max_tokens_per_chunk`` the
            longest.
        """
        x = check_normalized_chunks(chunks, self).numpy()  # (N, T, D)
        coeffs = dct_coefficients(x)  # (N, T * D)
        target = self.config.target_tokens_per_chunk
        if target is None:
            scale = float(self.config.scale)
            result = self._fit_bpe(coeffs, scale)
            if result is None:
                raise ValueError(self._alphabet_error(coeffs, scale))
        else:
            scale, result = self._search_scale(coeffs, target)
        self._set_scale(scale)
        self.coeff_min.fill_(result.coeff_min)
        self.coeff_max.fill_(result.coeff_max)
        self.fitted_mean_tokens.fill_(float(result.lengths.mean()))
        self.fitted_max_tokens.fill_(int(result.lengths.max()))
        raw = np.frombuffer(result.bpe.to_str().encode("utf-8"), dtype=np.uint8).copy()
        self.bpe_json = torch.from_numpy(raw).to(self.bpe_json.device)
        self._set_bpe(result.bpe)
        logger.info(
            "FAST fitted on %d chunks: scale %.4g, %d symbols, vocab %d, %.2f tokens/chunk (max %d)",
            len(coeffs),
            scale,
            self.n_symbols,
            self.vocab_size,
            self.tokens_per_chunk,
            self.max_tokens_per_chunk,
        )
        return self

    def _alphabet_error(self, coeffs: np.ndarray, scale: float) -> str:
        q = np.round(coeffs * scale)
        n = int(q.max() - q.min() + 1)
        return (
            f"FAST at scale {scale:.4g} needs {n} coefficient symbols, more than vocab_size="
            f"{self.config.vocab_size} (or the {MAX_SYMBOLS} the character map allows): lower `scale` or "
            "raise `vocab_size`"
        )

    def _fit_bpe(self, coeffs: np.ndarray, scale: float) -> _BPEFit | None:
        """Train the BPE on the coefficients quantized at ``scale``; None if the alphabet does not fit."""
        q = np.round(coeffs * scale).astype(np.int64)  # (N, T * D)
        lo, hi = int(q.min()), int(q.max())
        n_symbols = hi - lo + 1
        if n_symbols > min(self.config.vocab_size, MAX_SYMBOLS):
            return None
        strings = _to_strings(q - lo)
        bpe = Tokenizer(models.BPE())
        bpe.decoder = decoders.Fuse()  # concatenate token strings with no separator
        trainer = trainers.BpeTrainer(
            vocab_size=self.config.vocab_size,
            min_frequency=self.config.min_frequency,
            special_tokens=[],
            initial_alphabet=[chr(OFFSET + s) for s in range(n_symbols)],
            show_progress=False,
        )
        bpe.train_from_iterator(strings, trainer=trainer, length=len(strings))
        lengths = np.array([len(e.ids) for e in bpe.encode_batch_fast(strings)])
        return _BPEFit(bpe=bpe, coeff_min=lo, coeff_max=hi, lengths=lengths)

    def _search_scale(self, coeffs: np.ndarray, target: float) -> tuple[float, _BPEFit]:
        """Bisection on log(scale) for the mean tokens per chunk; returns the closest fit found."""
        lo, hi = (math.log(s) for s in SCALE_SEARCH_RANGE)
        tol = self.config.target_tolerance * target
        best: tuple[float, float, _BPEFit] | None = None  # (|error|, scale, fit)
        for _ in range(SCALE_SEARCH_STEPS):
            mid = 0.5 * (lo + hi)
            scale = math.exp(mid)
            result = self._fit_bpe(coeffs, scale)
            if result is None:  # alphabet too large: the scale is too high
                hi = mid
                continue
            mean = float(result.lengths.mean())
            if best is None or abs(mean - target) < best[0]:
                best = (abs(mean - target), scale, result)
            if abs(mean - target) <= tol:
                break
            lo, hi = (mid, hi) if mean < target else (lo, mid)
        if best is None:
            raise ValueError(self._alphabet_error(coeffs, SCALE_SEARCH_RANGE[0]))
        err, scale, result = best
        if err > tol:
            logger.warning(
                "FAST rate matching: closest mean %.3f tokens/chunk (scale %.4g) misses the target %.3f by more "
                "than target_tolerance=%.3g",
                float(result.lengths.mean()),
                scale,
                target,
                self.config.target_tolerance,
            )
        return scale, result

    # ----------------------------------------------------------------- encode / decode
    def _encode(self, actions: torch.Tensor) -> TokenIds:
        """Normalized chunks (B, T, D) -> ids (B, L) padded with 0 to the batch's longest, with a mask."""
        bpe = self._require_fitted()
        x = actions.detach().to("cpu", torch.float64)
        q = np.round(dct_coefficients(x.numpy()) * self.scale).astype(np.int64)  # (B, T * D)
        lo, hi = int(self.coeff_min), int(self.coeff_max)
        outside = (q < lo) | (q > hi)
        if outside.any():
            logger.warning(
                "FAST encode: %d coefficients of %d chunks fall outside the fitted range [%d, %d] and were "
                "clipped; refit on data like this",
                int(outside.sum()),
                int(outside.any(axis=1).sum()),
                lo,
                hi,
            )
            q = np.clip(q, lo, hi)
        encodings = [e.ids for e in bpe.encode_batch_fast(_to_strings(q - lo))]
        lengths = np.fromiter(map(len, encodings), dtype=np.int64, count=len(encodings))  # (B,)
        width = int(lengths.max()) if len(encodings) else 0
        mask = np.arange(width)[None, :] < lengths[:, None]  # (B, L)
        ids = np.zeros(mask.shape, dtype=np.int64)  # (B, L)
        ids[mask] = np.fromiter(
            itertools.chain.from_iterable(encodings), dtype=np.int64, count=int(lengths.sum())
        )
        return TokenIds(
            ids=torch.from_numpy(ids).to(actions.device), mask=torch.from_numpy(mask).to(actions.device)
        )

    def _decode(self, ids: torch.Tensor, mask: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """Ids (B, L) [+ mask] -> chunks (B, T, D) and a per-sample validity flag.

        A row is valid when all its real ids are in [0, vocab_size) and they spell exactly T * D coefficients
        in the fitted range. Invalid rows hold a best-effort reconstruction, or raise with
        ``on_invalid="raise"``, or hold :meth:`fallback_chunk` with ``"hold"`` (see :class:`FastConfig`).
        """
        bpe = self._require_fitted()
        k = self.config.chunk_size * self.config.action_dim
        ids_np = ids.detach().cpu().numpy().astype(np.int64)  # (B, L)
        real = (
            np.ones(ids_np.shape, bool) if mask is None else torch.as_tensor(mask).cpu().numpy().astype(bool)
        )
        in_range = (ids_np >= 0) & (ids_np < self.vocab_size)  # (B, L)
        n_out_of_range = (real & ~in_range).sum(axis=1)  # (B,)
        keep = real & in_range
        rows = ids_np.tolist() if keep.all() else [r[m].tolist() for r, m in zip(ids_np, keep, strict=True)]
        texts = bpe.decode_batch(rows, skip_special_tokens=False)
        n_coeffs = np.fromiter(map(len, texts), dtype=np.int64, count=len(texts))  # (B,) one char per symbol
        symbols = np.zeros((len(texts), k), dtype=np.int64)  # (B, T * D); 0 marks a missing coefficient
        present = np.zeros((len(texts), k), dtype=bool)
        full = n_coeffs == k
        if full.any():
            symbols[full] = _from_string("".join(texts[i] for i in np.flatnonzero(full))).reshape(-1, k)
            present[full] = True
        for i in np.flatnonzero(~full):  # best effort: truncate, or leave missing high frequencies at zero
            s = _from_string(texts[i])[:k]
            symbols[i, : s.size], present[i, : s.size] = s, True
        alphabet_ok = ((symbols >= 0) & (symbols < self.n_symbols) | ~present).all(axis=1)  # (B,)
        coeffs = np.where(present, np.clip(symbols, 0, self.n_symbols - 1) + int(self.coeff_min), 0)
        valid = (n_out_of_range == 0) & full & alphabet_ok  # (B,)
        if self.config.on_invalid == "raise" and not valid.all():
            reasons = [
                f"{n_out_of_range[i]} ids outside [0, {self.vocab_size})"
                if n_out_of_range[i]
                else (
                    f"{n_coeffs[i]} coefficients instead of {k}"
                    if not full[i]
                    else "symbols off the alphabet"
                )
                for i in range(len(texts))
            ]
            bad = np.flatnonzero(~valid).tolist()
            detail = "; ".join(f"sample {i}: {reasons[i]}" for i in bad[:5])
            raise ValueError(f"FAST decode: {len(bad)} malformed token sequences ({detail})")
        x = inverse_dct(coeffs / self.scale, self.config.chunk_size, self.config.action_dim)  # (B, T, D)
        return torch.from_numpy(x), torch.from_numpy(valid)

    def fallback_chunk(self, prev_action: torch.Tensor | None) -> torch.Tensor | None:
        """With ``on_invalid="hold"``, :meth:`hold_chunk` of ``prev_action`` (required); else None."""
        if self.config.on_invalid != "hold":
            return None
        if prev_action is None:
            raise ValueError("on_invalid='hold' needs prev_action (B, D), the previous normalized action")
        return self.hold_chunk(prev_action)

    def hold_chunk(self, prev_action: torch.Tensor) -> torch.Tensor:
        """The ``"hold"`` chunk (B, T, D): zero raw delta on non-gripper dims, ``prev_action``'s gripper.

        Args:
            prev_action: (B, D) normalized previous action (its gripper dims are canonicalized to -1 / +1).
        """
        t, d = self.config.chunk_size, self.config.action_dim
        prev = torch.as_tensor(prev_action).detach().to("cpu", torch.float32)
        if prev.ndim != 2 or prev.shape[1] != d:
            raise ValueError(f"prev_action must have shape (B, {d}), got {tuple(prev.shape)}")
        g = list(self.config.gripper_dims)
        zero = torch.zeros(1, d)
        zero[:, g] = self.stats.q01[g]  # replaced below; a raw 0 may be outside a gripper's declared range
        still = self.normalize(zero).expand(prev.shape[0], d).clone()  # (B, D): raw 0 normalized
        still[:, g] = canonicalize(prev, tuple(g))[:, g]
        return still[:, None, :].expand(-1, t, -1).clone()  # (B, T, D)
