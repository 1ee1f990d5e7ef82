"""lerobot_casil: CasIL skill imitation learning as a LeRobot plugin.

Importing this package registers the `casil` policy type and the `casil_fetch` env type with LeRobot.
"""

from lerobot_casil.envs import configs as _env_configs  # noqa: F401
from lerobot_casil.policies.casil.configuration_casil import CasILConfig  # noqa: F401

__version__ = "0.1.0"
