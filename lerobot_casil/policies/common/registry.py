"""Registering this package's policy types without ever shadowing another package's."""

from lerobot.configs import PreTrainedConfig


class PolicyNameCollisionError(ValueError):
    """A policy type name this package registers is already taken by another package."""


def register_policy_type(name: str):
    """`@PreTrainedConfig.register_subclass(name)`, refusing a name LeRobot or another plugin already uses.

    LeRobot's built-in policy configs are imported first, so a collision with a built-in is caught here, at
    import time, with the owner named, instead of one registration silently winning over the other.
    """
    import lerobot.policies  # noqa: F401  (registers LeRobot's built-in policy types)

    def decorator(config_cls):
        if name in PreTrainedConfig.get_known_choices():
            other = PreTrainedConfig.get_choice_class(name)
            same = (other.__module__, other.__qualname__) == (config_cls.__module__, config_cls.__qualname__)
            if not same:
                raise PolicyNameCollisionError(
                    f"Policy type {name!r} is already registered by {other.__module__}.{other.__qualname__}; "
                    f"lerobot_casil cannot register {config_cls.__qualname__} under the same name. "
                    "Uninstall the other package, or rename one of the policy types."
                )
            PreTrainedConfig._choice_registry.pop(name)  # the same class re-imported (e.g. a module reload)
        return PreTrainedConfig.register_subclass(name)(config_cls)

    return decorator
