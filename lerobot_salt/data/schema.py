"""The BridgeV2 episode schema every lerobot-salt dataset shares: one source for its constants.

The synthetic generator (:mod:`lerobot_salt.data.synthetic`), the BridgeV2 converter
(:mod:`lerobot_salt.data.bridge`) and the SimplerEnv collector write datasets with this frame rate, robot type
and feature keys, so that a tokenizer or a policy trained on one reads the others.
"""

from __future__ import annotations

# BridgeV2 (and its ManiSkill3 port) record and control at 5 Hz.
FPS = 5
# LeRobot robot type: BridgeV2's WidowX 250.
ROBOT_TYPE = "widowx"
# Feature keys (those of ``IPEC-COMMUNITY/bridge_orig_lerobot``); the synthetic camera is ``image_0``.
ACTION_KEY = "action"
STATE_KEY = "observation.state"
IMAGE_PREFIX = "observation.images."
IMAGE_KEY = IMAGE_PREFIX + "image_0"
# Names of the 7 state / action dims: EE position (m), orientation (rad), gripper.
STATE_NAMES = ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]
