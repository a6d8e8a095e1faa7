"""Setting files and ``--set`` options read into plain mappings, and the one error type of
settings. Kept apart from espo_ros/config.py (which re-exports all three) so that the
settings module stays one screenful of rules.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from espo_ros.strict_yaml import safe_load_unique


class ConfigError(ValueError):
    """A setting is unknown or outside its valid range."""


def load_overrides(path: str | Path) -> dict[str, Any]:
    """Reads a YAML file of overrides; unknown keys fail with the valid keys."""
    path = Path(path)
    try:
        data = safe_load_unique(path.read_text()) or {}
    except FileNotFoundError:
        raise ConfigError(f"config file {path} does not exist") from None
    except IsADirectoryError:
        raise ConfigError(f"config file {path} is a directory; expected a YAML file") from None
    except OSError as err:
        raise ConfigError(f"config file {path} cannot be read: {err.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"config file {path} is not a text file; expected YAML") from None
    except yaml.YAMLError as err:
        problem = " ".join(str(err).split())  # YAML's message spans lines: keep one
        raise ConfigError(f"config file {path} is not valid YAML: {problem}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping of setting: value")
    return data


def parse_set_options(items: list[str]) -> dict[str, Any]:
    """Parses ``key=value`` strings (values read as YAML scalars)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set {item!r} is not of the form key=value")
        try:
            out[key.strip()] = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError:
            out[key.strip()] = raw  # not a YAML scalar ("[1,"): the setting's check names it
    return out
