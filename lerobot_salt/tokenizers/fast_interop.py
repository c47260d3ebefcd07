"""Moved: FAST's interop with LeRobot / openpi is part of the FAST family, :mod:`lerobot_salt.tokenizers.fast.interop`.

This path keeps working for one release (every name resolves to that module's object, and
``python -m lerobot_salt.tokenizers.fast_interop`` still runs ``lerobot-salt-fast-interop``); import from
``lerobot_salt.tokenizers.fast.interop`` instead.
"""

from lerobot_salt.tokenizers.fast import interop as _moved


def __getattr__(name: str):
    return getattr(_moved, name)


if __name__ == "__main__":
    _moved.main()
