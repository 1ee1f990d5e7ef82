"""Discovery shim: LeRobot imports this module by the distribution name; importing the package registers CasIL."""

import lerobot_casil  # noqa: F401
