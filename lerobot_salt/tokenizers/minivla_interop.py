"""Moved: the miniVLA VQ import is part of the VQ-VAE family, :mod:`lerobot_salt.tokenizers.vqvae.minivla`.

This path keeps working for one release (every name resolves to that module's object, and
``python -m lerobot_salt.tokenizers.minivla_interop`` still runs ``lerobot-salt-minivla-interop``); import
from ``lerobot_salt.tokenizers.vqvae.minivla`` instead.
"""

from lerobot_salt.tokenizers.vqvae import minivla as _moved


def __getattr__(name: str):
    return getattr(_moved, name)


if __name__ == "__main__":
    _moved.main()
