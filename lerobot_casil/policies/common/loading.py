"""Loading a checkpoint with errors that name the checkpoint, what is wrong with it and what to do.

LeRobot's own loader lets the raw errors through: a truncated `model.safetensors` gives safetensors'
"incomplete metadata", a checkpoint evaluated on an env with other observation or action features gives
pages of tensor size mismatches, a `config.json` of another policy type a long list of unknown fields. The
mixin catches them at the plugin's boundary (the policy's own load path), without patching LeRobot.
"""

from __future__ import annotations

import json
from pathlib import Path


class CheckpointError(ValueError):
    """A checkpoint cannot be loaded by this policy class; the message names the checkpoint and the fix."""


def _saved_features(folder: Path) -> dict | None:
    """{feature: shape} of the checkpoint's own config.json (its training features), or None if unreadable."""
    try:
        config = json.loads((folder / "config.json").read_text())
        return {k: tuple(v["shape"]) for part in ("input_features", "output_features")
                for k, v in (config.get(part) or {}).items()}
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _check_known_fields(folder: Path, saved: dict, config_class) -> None:
    """A config.json with fields this version's config does not have was written by another version of the
    plugin (or edited by hand); say so, instead of draccus' list of decoding errors."""
    import dataclasses

    known = {f.name for f in dataclasses.fields(config_class)} | {"type"}
    unknown = sorted(set(saved) - known)
    if unknown:
        from importlib.metadata import PackageNotFoundError, version

        try:
            installed = version("lerobot_policy_casil")
        except PackageNotFoundError:
            installed = "unknown"
        raise CheckpointError(
            f"{folder / 'config.json'} has fields this version of lerobot_casil ({installed}) does not know: "
            f"{unknown}. The checkpoint was written by another version of the plugin (or the file was edited). "
            "Install the version that wrote it, or remove those fields from config.json if their defaults are fine."
        )


class CheckpointLoadingMixin:
    """For `PreTrainedPolicy` subclasses: clear errors for a checkpoint of another type, damaged weights and
    weights trained on other features.

    `legacy_field_values`: config fields added after checkpoints without them were written, each with the value
    that reproduces those checkpoints (a new policy gets the dataclass default instead); a config.json that
    lacks one loads with that value."""

    legacy_field_values: dict = {}

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *args, config=None, **kwargs):
        folder = Path(pretrained_name_or_path)
        if config is None and (folder / "config.json").is_file():
            try:
                saved = json.loads((folder / "config.json").read_text())
            except ValueError as e:
                raise CheckpointError(f"{folder / 'config.json'} is not valid JSON ({e}); re-copy the checkpoint.") from e
            saved_type = saved.get("type")
            if saved_type != cls.name:
                raise CheckpointError(
                    f"{folder} holds a {saved_type!r} checkpoint (its config.json says type {saved_type!r}), not a "
                    f"{cls.name!r} one. Load it with get_policy_class({saved_type!r}), or lerobot-eval "
                    "--policy.path, which picks the class from config.json."
                )
            _check_known_fields(folder, saved, cls.config_class)
            cls._check_saved_config(folder, saved)
        config = cls._with_legacy_fields(folder, config)
        return super().from_pretrained(pretrained_name_or_path, *args, config=config, **kwargs)

    @classmethod
    def _with_legacy_fields(cls, folder: Path, config):
        """`config` (parsed from the checkpoint's config.json when None) with `legacy_field_values` set for the
        fields config.json lacks; `config` unchanged when it lacks none or is unreadable."""
        try:
            saved = json.loads((folder / "config.json").read_text())
        except (OSError, ValueError):
            return config  # a local folder without config.json (Hub ids are LeRobot's), or one the checks report
        missing = {k: v for k, v in cls.legacy_field_values.items() if k not in saved}
        if not missing or saved.get("type") != cls.name:
            return config
        if config is None:
            from lerobot.configs.policies import PreTrainedConfig

            config = PreTrainedConfig.from_pretrained(folder)
        for key, value in missing.items():
            setattr(config, key, value)
        return config

    @classmethod
    def _check_saved_config(cls, folder: Path, saved: dict) -> None:
        """A policy type's own checks of a checkpoint's config.json (raise CheckpointError); none by default."""

    @classmethod
    def _load_as_safetensor(cls, model, model_file, map_location, strict):
        from safetensors import SafetensorError

        folder = Path(model_file).parent
        try:
            return super()._load_as_safetensor(model, model_file, map_location, strict)
        except SafetensorError as e:
            raise CheckpointError(
                f"The weights of the checkpoint {folder} ({model_file}) are damaged or incomplete ({e}). Copy or "
                "download the checkpoint folder again, or load another checkpoint of the run "
                "(checkpoints/<step>/pretrained_model)."
            ) from e
        except RuntimeError as e:
            if "size mismatch" not in str(e):
                raise
            wanted = {k: tuple(f.shape) for k, f in {**(model.config.input_features or {}),
                                                     **(model.config.output_features or {})}.items()}
            saved = _saved_features(folder)
            raise CheckpointError(
                f"The checkpoint {folder} was trained on the features {saved if saved is not None else '(unknown)'}, "
                f"but is being loaded for {wanted}: the env or dataset has other observations or actions (or "
                "config.json was edited). Evaluate it on the env it was trained for (with the same image size), or "
                "train a new policy for this one."
            ) from e
