"""Opt-in fast path for LeRobot 0.6.1's ``DatasetReader._query_hf_dataset`` (``LEROBOT_SALT_FAST_QUERY=1``).

``LeRobotDataset.__getitem__`` fetches the ``delta_timestamps`` rows of each non-video key (for salt_minivla:
the 8 ``action`` rows of the chunk) with ``self.hf_dataset[key][relative_indices]``. In ``datasets`` 4.x that
is a ``Column`` lookup, and on a dataset with a custom format (LeRobot's ``set_transform``) ``Column`` formats
*whole rows* ("the formatting transform may require all columns", ``datasets/arrow_dataset.py``): every
image column of those 8 rows is PNG-decoded and converted to float, then dropped. On an image-feature
(PNG-in-parquet) dataset each sample therefore decodes 1 + 8 frames per camera instead of 1.

:func:`enable_fast_action_query` replaces the method with the same loop that reads only the queried column
(``hf_dataset.select_columns([key])[relative_indices][key]``). Everything else is upstream's: video keys are
skipped (they are decoded from the video files by timestamp), absolute indices map to the relative rows of an
episode-filtered dataset through ``_absolute_to_relative_idx``, and any case the column path does not take
(a key that is not a column, an index error) runs upstream's own method, so it returns or raises what
upstream does. LeRobot's transform (``io_utils.hf_transform_to_torch``) converts each column on its own, so
the items are identical (``tests/data/test_fast_query.py`` checks every key with ``torch.equal``).

Scope: the patch changes LeRobot's class for the whole process, so it is opt-in. Importing ``lerobot_salt``
(which ``lerobot-train`` does through plugin discovery) enables it when the environment variable
``LEROBOT_SALT_FAST_QUERY=1`` is set::

    LEROBOT_SALT_FAST_QUERY=1 lerobot-train --policy.type=salt_minivla ...

DataLoader workers: forked workers inherit the patched class. ``lerobot-train`` starts its workers with
``spawn`` by default (``--dataloader_multiprocessing_context``); a spawned worker re-imports LeRobot unpatched
and unpickles the dataset. So while enabled, a pickled ``DatasetReader`` is rebuilt through
:func:`_rebuild_reader`, which enables the patch in the receiving process first (the pickled state itself is
unchanged). The patch is refused, with a warning, when the installed method's source is not the LeRobot
0.6.1 code it replaces (compared by the sha256 of its source, ``_UPSTREAM_SHA256``).
"""

from __future__ import annotations

import copyreg
import hashlib
import inspect
import logging
import os
import textwrap
from typing import Any

import torch

logger = logging.getLogger(__name__)

# The environment variable that enables the fast path when lerobot_salt is imported ("1": on).
ENV_VAR = "LEROBOT_SALT_FAST_QUERY"

# sha256 of LeRobot 0.6.1's DatasetReader._query_hf_dataset source (lerobot/datasets/dataset_reader.py, dedented
# with textwrap): the code the patch replaces. Any other source (a newer LeRobot) is left alone.
_UPSTREAM_SHA256 = "b7cd376db1ae0525f80d9794a3a49314798d25a7a389260055ebf8d2a405c6b1"

# The stock method, kept while the patch is on (for disable and for the cases the column path leaves to it).
_original: Any = None


def _query_hf_dataset(self, query_indices: dict[str, list[int]]) -> dict:
    """Query dataset for indices across keys, skipping video keys; read only the queried column."""
    result: dict = {}
    for key, q_idx in query_indices.items():
        if key in self._meta.video_keys:
            continue
        relative_indices = (
            q_idx
            if self._absolute_to_relative_idx is None
            else [self._absolute_to_relative_idx[idx] for idx in q_idx]
        )
        if key not in self.hf_dataset.column_names:
            result.update(_original(self, {key: q_idx}))  # upstream's result or error
            continue
        try:
            rows = self.hf_dataset.select_columns([key])[relative_indices]  # formats `key` only
        except (KeyError, TypeError, IndexError, ValueError):
            result.update(_original(self, {key: q_idx}))
            continue
        result[key] = torch.stack(rows[key])
    return result


def _reduce_reader(self, protocol: int) -> tuple:
    """Pickle a ``DatasetReader`` as usual, but rebuild it through :func:`_rebuild_reader`."""
    rv = object.__reduce_ex__(self, protocol)
    if rv[0] is not copyreg.__newobj__:  # protocols 0-1: left as they are (DataLoader workers use >= 2)
        return rv
    return (_rebuild_reader, *rv[1:])


def _rebuild_reader(cls: type, *args: Any) -> Any:
    """``copyreg.__newobj__`` after enabling the patch in this process (a spawned DataLoader worker)."""
    enable_fast_action_query()
    return cls.__new__(cls, *args)


def _refusal(reader_cls: type) -> str | None:
    """Why the installed ``_query_hf_dataset`` cannot be patched, or None when it is LeRobot 0.6.1's."""
    method = reader_cls.__dict__.get("_query_hf_dataset")
    if method is None:
        return "DatasetReader has no _query_hf_dataset"
    params = list(inspect.signature(method).parameters)
    if params != ["self", "query_indices"]:
        return f"its signature is {params}, expected ['self', 'query_indices']"
    try:
        source = textwrap.dedent(inspect.getsource(method))
    except (OSError, TypeError) as exc:
        return f"its source cannot be read ({exc})"
    if hashlib.sha256(source.encode()).hexdigest() != _UPSTREAM_SHA256:
        return "its source differs from the LeRobot 0.6.1 code this patch replaces"
    return None


def is_enabled() -> bool:
    """Whether ``DatasetReader._query_hf_dataset`` is the fast path in this process."""
    from lerobot.datasets.dataset_reader import DatasetReader

    return DatasetReader.__dict__.get("_query_hf_dataset") is _query_hf_dataset


def enable_fast_action_query() -> bool:
    """Replace ``DatasetReader._query_hf_dataset`` with the column-selected query; idempotent.

    Returns:
        True when the fast path is on (now or already), False when it was refused (a warning says why).
    """
    global _original
    from lerobot.datasets.dataset_reader import DatasetReader

    if is_enabled():
        return True
    reason = _refusal(DatasetReader)
    if reason is not None:
        logger.warning(
            "%s=1 ignored: LeRobot's DatasetReader._query_hf_dataset is not patched: %s. "
            "Datasets load with LeRobot's own (slower) query.",
            ENV_VAR,
            reason,
        )
        return False
    _original = DatasetReader.__dict__["_query_hf_dataset"]
    DatasetReader._query_hf_dataset = _query_hf_dataset
    DatasetReader.__reduce_ex__ = _reduce_reader
    logger.info(
        "lerobot_salt: DatasetReader._query_hf_dataset reads only the queried columns "
        "(delta_timestamps rows no longer decode the images of those rows)"
    )
    return True


def disable_fast_action_query() -> None:
    """Put LeRobot's own ``_query_hf_dataset`` (and pickling) back; a no-op when the patch is off."""
    global _original
    from lerobot.datasets.dataset_reader import DatasetReader

    if not is_enabled():
        return
    DatasetReader._query_hf_dataset = _original
    del DatasetReader.__reduce_ex__
    _original = None


def enable_from_env() -> bool:
    """Enable the fast path when ``LEROBOT_SALT_FAST_QUERY=1``; returns whether it is on."""
    value = os.environ.get(ENV_VAR, "").strip()
    if value in ("", "0"):
        return False
    if value != "1":
        logger.warning(
            "%s=%r ignored: set it to 1 to enable the fast query, 0 or unset for off", ENV_VAR, value
        )
        return False
    return enable_fast_action_query()
