"""lerobot_casil: CasIL skill imitation learning as a LeRobot plugin.

Importing this package registers with LeRobot the policy types `casil`, `bc` (flat behavioural cloning) and
`hbc` (hierarchical behavioural cloning via EM), and the env types `casil_kitchen`, `casil_fetch` and
`casil_maze`.
"""

from lerobot_casil.bench.envs import configs as _env_configs  # noqa: F401
from lerobot_casil.policies.bc.configuration_bc import BCConfig  # noqa: F401
from lerobot_casil.policies.casil.configuration_casil import CasILConfig  # noqa: F401
from lerobot_casil.policies.hbc.configuration_hbc import HBCConfig  # noqa: F401

__version__ = "0.1.0"
