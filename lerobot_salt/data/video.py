"""The video decoding backend for LeRobot datasets, chosen without LeRobot's fallback traceback.

LeRobot 0.6.1 decodes with torchcodec when it imports, else with pyav. torchcodec's wheel ships one
``libtorchcodec_coreN.so`` per FFmpeg major version (4 to 8) but no FFmpeg: without FFmpeg's shared libraries
(``libavutil.so.56`` ... ``.60``; Debian 12's ``ffmpeg`` package gives 5.1, which
``tools/install_system_deps.sh`` installs) every one fails to load, and LeRobot's
``get_safe_default_video_backend`` logs the whole ~105-line loading traceback before falling back to pyav.
:func:`video_backend` makes the same choice with one line at INFO level instead; pass it as
``LeRobotDataset(..., video_backend=video_backend())`` (and to ``LeRobotDataset.create``, which makes the same
choice for reading back): every dataset lerobot-salt opens or creates does (``tests/data/test_video.py``).
"""

import logging

logger = logging.getLogger(__name__)


def video_backend() -> str:
    """``"torchcodec"`` when it loads, else ``"pyav"`` (LeRobot's fallback), with no traceback."""
    try:
        import torchcodec  # noqa: F401  (loads FFmpeg's shared libraries or raises)
    except (ImportError, OSError, RuntimeError):
        logger.info(
            "torchcodec cannot load FFmpeg's shared libraries (FFmpeg 4 to 8; tools/install_system_deps.sh "
            "installs Debian's): decoding videos with pyav"
        )
        return "pyav"
    return "torchcodec"
