"""The one place where action-tokenizer ids meet the LM vocabulary.

The LM's vocabulary of ``V_lm`` rows is extended with new rows for action tokens; a tokenizer id ``k`` at
chunk position ``j`` is the LM id

    lm_id(j, k) = V_lm + block(j) * K + k,          K = tokenizer.vocab_size

where ``block(j)`` is the position's block of K rows. Bin and FAST use one block (their ids mean the same
thing at every position: a bin index of a shared grid, a BPE token). **Tokenizers with a codebook per
position (the residual-VQ VAE and SALT: ``tokenizer.codebook_per_position``) get one block per group**, ``block(j) = j``, G * K rows in all: the code ``k`` of group 1 (coarse) and
the code ``k`` of group 7 (a fine residual) are unrelated vectors, and sharing one input embedding and one
output row between them (miniVLA's ``bridge_vq_extra`` gives all groups the same 256 ids) makes the LM undo
that aliasing from position alone; per-group rows also give the paper's ``E_in`` probe one embedding per
(group, code). The cost is (G - 1) * K extra rows: 1,536 x 896 = 1.4 M parameters for Qwen2.5-0.5B (0.3 %).
``share_group_ids=True`` restores miniVLA's sharing.

Decoding is constrained by construction: the policy scores only the K rows of the position's block, so an
out-of-range or wrong-group id cannot be produced. A tokenizer without a stop rule (Bin, VQ) emits exactly
``tokens_per_chunk`` ids. One with a stop rule (``tokenizer.stop_rule``, FAST's: each id spends the DCT
coefficients it spells from a budget of T * D) is variable-length: an id is allowed while the spend so far
plus its own does not exceed the budget, and a chunk ends when it reaches it, so every decoded sequence
spells exactly one chunk (:meth:`ActionVocabulary.greedy_step`). Training scores the same restricted sets
(teacher-forced), so the model is trained on the distribution it decodes from.

Axis letters: B batch, L token positions, K ids per block (tokenizer vocabulary), H LM width.
"""

from __future__ import annotations

import torch
from torch import nn

from lerobot_salt.tokenizers.base import ActionTokenizer


class ActionVocabulary(nn.Module):
    """Tokenizer ids <-> LM ids, and the per-position logits over the allowed ids.

    Args:
        tokenizer: the frozen action tokenizer.
        lm_vocab_size: rows of the LM's embedding before the action rows are appended.
        share_group_ids: tokenizers with a codebook per position only: one shared block instead of one per
            position (group).
    """

    def __init__(self, tokenizer: ActionTokenizer, lm_vocab_size: int, share_group_ids: bool = False):
        super().__init__()
        self.k = int(tokenizer.vocab_size)
        self.start = int(lm_vocab_size)
        rule = tokenizer.stop_rule
        self.variable_length = rule is not None
        if rule is not None:
            self.symbols_per_chunk = int(rule.budget)
            self.max_tokens = int(rule.budget)  # every id spends >= 1
        else:
            if float(tokenizer.tokens_per_chunk) != float(tokenizer.max_tokens_per_chunk):
                raise ValueError(
                    f"{tokenizer.config.type} tokenizer: {tokenizer.tokens_per_chunk} tokens per chunk on average "
                    f"but up to {tokenizer.max_tokens_per_chunk}; salt_minivla decodes variable-length "
                    "tokenizers only with a stop rule (ActionTokenizer.stop_rule, as FAST has)"
                )
            self.symbols_per_chunk = 0
            self.max_tokens = int(tokenizer.max_tokens_per_chunk)
        per_group = tokenizer.codebook_per_position and not share_group_ids
        self.num_blocks = self.max_tokens if per_group else 1
        block = torch.arange(self.max_tokens) if per_group else torch.zeros(self.max_tokens, dtype=torch.long)
        self.register_buffer("block_of_position", block, persistent=False)  # (L_max,)
        sym = rule.costs.long().clone() if rule is not None else torch.zeros(self.k, dtype=torch.long)
        self.register_buffer("symbol_counts", sym, persistent=False)  # (K,) budget each id spends

    @property
    def num_rows(self) -> int:
        """LM rows added for action tokens."""
        return self.num_blocks * self.k

    @property
    def end(self) -> int:
        """LM vocabulary size after the action rows."""
        return self.start + self.num_rows

    def to_lm(self, ids: torch.Tensor, first_position: int = 0) -> torch.Tensor:
        """Tokenizer ids (B, L) at positions ``first_position ..`` -> LM ids (B, L)."""
        pos = torch.arange(first_position, first_position + ids.shape[1], device=ids.device)
        block = self.block_of_position[pos.clamp(max=self.max_tokens - 1)]  # (L,)
        return self.start + block[None, :] * self.k + ids.clamp(0, self.k - 1)

    def block_weights(self, output_embeddings: nn.Module) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The action rows of the LM head: weight (num_blocks, K, H) and bias (num_blocks, K) or None."""
        w = output_embeddings.weight[self.start : self.end].view(self.num_blocks, self.k, -1)
        b = getattr(output_embeddings, "bias", None)
        return w, None if b is None else b[self.start : self.end].view(self.num_blocks, self.k)

    def logits(
        self, hidden: torch.Tensor, output_embeddings: nn.Module, first_position: int = 0
    ) -> torch.Tensor:
        """Hidden states (B, L, H) predicting positions ``first_position ..`` -> logits (B, L, K) of their blocks."""
        w, b = self.block_weights(output_embeddings)
        if self.num_blocks == 1:
            out = hidden @ w[0].to(hidden.dtype).T  # (B, L, K)
            return out if b is None else out + b[0]
        pos = torch.arange(first_position, first_position + hidden.shape[1], device=hidden.device)
        blocks = self.block_of_position[pos]  # (L,)
        out = torch.einsum("blh,lkh->blk", hidden, w[blocks].to(hidden.dtype))  # (B, L, K)
        return out if b is None else out + b[blocks][None]

    def allowed(self, remaining: torch.Tensor) -> torch.Tensor:
        """The stop rule's allowed ids: those whose cost fits in ``remaining`` (...,) -> bool (..., K)."""
        return self.symbol_counts <= remaining[..., None]

    def constrain(self, logits: torch.Tensor, remaining: torch.Tensor) -> torch.Tensor:
        """Logits (..., K) with the ids the stop rule forbids at budget ``remaining`` (...,) set to the minimum.

        The identity for a tokenizer without a stop rule.
        """
        if not self.variable_length:
            return logits
        return logits.masked_fill(~self.allowed(remaining), torch.finfo(logits.dtype).min)

    def start_budget(self, batch_size: int, device: torch.device) -> torch.Tensor:
        """The budget (B,) int64 a chunk starts with (0 without a stop rule: unused)."""
        return torch.full((batch_size,), self.symbols_per_chunk, dtype=torch.long, device=device)

    def greedy_step(
        self, logits: torch.Tensor, remaining: torch.Tensor, done: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One constrained greedy decode step: logits (B, K) -> ``(token (B,), remaining (B,), done (B,))``.

        The token is the best id the stop rule allows; a sample is done once its chunk is complete (the
        budget spent, with a stop rule); a sample already done keeps its budget. Without a stop rule no
        sample is ever done early (the caller stops after ``max_tokens``).
        """
        token = self.constrain(logits, remaining).argmax(dim=-1)  # (B,)
        if self.variable_length:
            remaining = torch.where(done, remaining, remaining - self.symbol_counts[token])
            done = done | (remaining <= 0)
        return token, remaining, done

    def teacher_forced_remaining(self, ids: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Coefficients still to spell before each position of target ids (B, L) -> (B, L)."""
        spelled = torch.where(mask, self.symbol_counts[ids.clamp(0, self.k - 1)], 0)  # (B, L)
        before = spelled.cumsum(dim=1) - spelled  # (B, L): exclusive prefix sum
        return self.symbols_per_chunk - before
