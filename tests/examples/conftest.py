"""Fixtures of the examples' tests: the faked-HTTP Hub of the tokenizer Hub tests."""

from tests.tokenizers.test_hub import fake_hub  # noqa: F401  (huggingface_hub against an in-memory Hub)
