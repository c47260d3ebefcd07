"""Moved: SALT's config and objective are the SALT family module, :mod:`lerobot_salt.tokenizers.salt`.

This path keeps working for one release (every name, public or private, resolves to that module's object);
import from ``lerobot_salt.tokenizers.salt`` instead.
"""

from lerobot_salt.tokenizers import salt as _moved


def __getattr__(name: str):
    return getattr(_moved, name)
