"""Command-line entry points, one module per CLI (thin: parse a draccus config, call library code)."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from typing import Any

# Set to 1 to see the full traceback of a bad-path error instead of its one line.
TRACEBACK_ENV = "LEROBOT_SALT_TRACEBACK"


def _show_traceback() -> bool:
    return os.environ.get(TRACEBACK_ENV, "") not in ("", "0")


def run_cli(entry: Callable[[], Any]) -> Any:
    """Call a CLI's parsed entry (every ``lerobot-salt-*`` console script goes through here); bad input is one line.

    - A config value its ``__post_init__`` rejects: draccus wraps that ``ValueError`` in a ``ParsingError``
      ("Couldn't instantiate class ...") under a traceback; here it is ``<prog>: error: <the ValueError's
      message>`` (the message names the field; ``<prog>`` as argparse names the program) and exit status 1.
    - A missing or already-existing path (``FileNotFoundError`` / ``FileExistsError`` / ``NotADirectoryError``)
      or a missing pip extra (:class:`lerobot_salt.extras.MissingExtraError`): one ``error: ...`` line, exit 1.

    Their messages already say what and how to fix it; a traceback would only bury it. Any other exception
    propagates with its traceback, and ``LEROBOT_SALT_TRACEBACK=1`` shows the traceback of these too.
    """
    from draccus.utils import ParsingError

    from lerobot_salt.extras import MissingExtraError

    try:
        return entry()
    except ParsingError as err:
        if not isinstance(err.__cause__, ValueError) or _show_traceback():
            raise
        # sys.exit(message): printed on stderr, exit status 1.
        raise SystemExit(f"{os.path.basename(sys.argv[0])}: error: {err.__cause__}") from None
    except (FileNotFoundError, FileExistsError, NotADirectoryError, MissingExtraError) as err:
        if _show_traceback():
            raise
        sys.stderr.write(f"error: {err}\n")
        raise SystemExit(1) from None
