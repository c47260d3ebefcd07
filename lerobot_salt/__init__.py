"""lerobot-salt: SALT (Semantically ALigned action Tokenizer) as a LeRobot plugin.

Importing this package registers everything the plugin adds to LeRobot:

- the action-tokenizer processor step (``lerobot_salt.tokenizers.processor``),
- the ``salt_minivla`` policy (``lerobot_salt.policies.salt_minivla``),
- the SimplerEnv WidowX env config (``lerobot_salt.envs.simpler``),
- the synthetic world's closed-loop env config ``salt_synthetic`` (``lerobot_salt.envs.synthetic.env``).

With ``LEROBOT_SALT_FAST_QUERY=1`` it also enables the column-selected ``delta_timestamps`` query of
LeRobot's dataset reader (``lerobot_salt.data.fast_query``).
"""

__version__ = "0.1.0"

from lerobot_salt.data import fast_query  # noqa: E402  (opt-in: LEROBOT_SALT_FAST_QUERY=1)
from lerobot_salt.envs import simpler  # noqa: E402, F401  (registers the simpler_widowx env config)
from lerobot_salt.envs.synthetic import env  # noqa: E402, F401  (registers the salt_synthetic env config)
from lerobot_salt.policies import salt_minivla  # noqa: E402, F401  (registers the salt_minivla policy)
from lerobot_salt.tokenizers import processor  # noqa: E402, F401  (registers the processor step)

fast_query.enable_from_env()
