"""One rule for every tokenizer's ids (integer dtype, from the base class), and empty batches."""

import numpy as np
import pytest
import torch

from tests.tokenizers._data import fitted_tokenizer, normalized_chunks

NAMES = ["bin", "fast", "vqvae"]


def _encoded(name: str):
    tok = fitted_tokenizer(name)
    return tok, tok.encode(normalized_chunks(tok, 1)[:6])


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.bool])
def test_non_integer_ids_are_a_type_error(name, dtype):
    tok, enc = _encoded(name)
    ids = (
        enc.ids.to(dtype) + 0.4 if dtype.is_floating_point else enc.ids.bool()
    )  # 3.4 was decoded as 3, valid
    with pytest.raises(TypeError, match=rf"token ids must have an integer dtype, got {dtype}"):
        tok.decode(ids, enc.mask)
    with pytest.raises(TypeError, match="integer dtype"):
        tok.decode(ids.numpy(), enc.mask)


@pytest.mark.parametrize(
    ("name", "dtype"),
    [
        (n, d)
        for n in NAMES
        for d in (torch.int32, torch.int16, torch.uint8)
        if (n, d) != ("fast", torch.uint8)
    ],
)  # FAST's 1024 ids do not fit uint8
def test_any_integer_dtype_decodes_as_int64(name, dtype):
    tok, enc = _encoded(name)
    assert int(enc.ids.max()) <= torch.iinfo(dtype).max
    a, b = tok.decode(enc.ids, enc.mask), tok.decode(enc.ids.to(dtype), enc.mask)
    assert torch.equal(a.actions, b.actions) and torch.equal(a.valid, b.valid) and bool(a.valid.all())
    c = tok.decode(enc.ids.numpy().tolist(), enc.mask)  # a nested list of ints
    assert torch.equal(a.actions, c.actions)


def test_fast_sequence_helpers_follow_the_same_rule():
    tok, enc = _encoded("fast")
    seq = enc.ids[0][enc.mask[0]]
    assert tok.is_complete(seq) and tok.is_complete(seq.int())
    assert tok.count_symbols([]) == 0 and not tok.is_complete([])
    for fn in (tok.count_symbols, tok.is_complete, tok.quantized_coefficients):
        with pytest.raises(TypeError, match="integer dtype"):
            fn(seq.double() + 0.5)
        with pytest.raises(TypeError, match="integer dtype"):
            fn([float(i) + 0.5 for i in seq.tolist()])
    with pytest.raises(TypeError, match="integer dtype"):
        tok.check_ids(torch.tensor([1.5]))


@pytest.mark.parametrize("name", NAMES)
def test_an_empty_batch_encodes_and_decodes_to_empty_results(name):
    tok = fitted_tokenizer(name)
    width = {"bin": 56, "fast": 0, "vqvae": getattr(tok.config, "num_quantizers", None)}[name]
    enc = tok.encode(torch.zeros(0, 8, 7))
    assert enc.ids.shape == enc.mask.shape == (0, width) and enc.ids.dtype == torch.int64
    dec = tok.decode(enc.ids, enc.mask)
    assert dec.actions.shape == (0, 8, 7) and dec.valid.shape == (0,)
    assert tok.decode(np.zeros((0, width), dtype=np.int64)).actions.shape == (0, 8, 7)
