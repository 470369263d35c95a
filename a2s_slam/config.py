"""Typed configs: pydantic models loaded from YAML, with ``--set key.sub=value`` overrides.

An unknown key is an error that names the key and the file it came from; a run saves its
resolved config (``dump``) so it can be repeated exactly.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, ValidationError

from a2s_slam.errors import ConfigError


class StrictModel(BaseModel):
    """Base of every config: unknown keys are errors, values are validated on assignment too."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


M = TypeVar("M", bound=StrictModel)


def _set(tree: dict, dotted: str, value, origin: str) -> None:
    keys = dotted.split(".")
    for k in keys[:-1]:
        node = tree.setdefault(k, {})
        if not isinstance(node, dict):
            raise ConfigError(f"{origin}: '{k}' is a value, not a section, so '{dotted}' cannot be set")
        tree = node
    tree[keys[-1]] = value


def parse_override(text: str) -> tuple[str, object]:
    """'a.b=3' -> ('a.b', 3); the value is read as YAML (numbers, booleans, lists, null)."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected KEY.SUB=VALUE, for example --set fps=5")
    key, value = text.split("=", 1)
    try:
        return key.strip(), yaml.safe_load(value)
    except yaml.YAMLError as e:
        raise ConfigError(f"--set {text!r}: value is not valid YAML ({e})") from None


def _known_keys(model: type[BaseModel], loc: list[str]) -> list[str] | None:
    """Keys of the section holding the last element of ``loc``."""
    for part in loc[:-1]:
        field = model.model_fields.get(part)
        section = field.annotation if field is not None else None
        if not (isinstance(section, type) and issubclass(section, BaseModel)):
            return None
        model = section
    return list(model.model_fields)


def _explain(e: ValidationError, model: type[BaseModel], origin_of) -> str:
    lines = []
    for err in e.errors():
        key = ".".join(str(p) for p in err["loc"])
        where = origin_of(key)
        if err["type"] == "extra_forbidden":
            known = _known_keys(model, [str(p) for p in err["loc"]])
            lines.append(f"{where}: unknown key '{key}'" + (f" (known keys here: {', '.join(known)})" if known else ""))
        else:
            lines.append(f"{where}: '{key}': {err['msg']} (got {err.get('input')!r})")
    return "\n".join(lines)


def _sections(tree: dict, prefix: str = "") -> set[str]:
    """The dotted names of the sections (mappings) in a loaded YAML tree."""
    out = set()
    for k, v in tree.items():
        if isinstance(v, dict):
            out |= {prefix + str(k)} | _sections(v, f"{prefix}{k}.")
    return out


def load_config(model: type[M], path: str | Path | None = None, overrides: list[str] = ()) -> M:
    """Defaults of ``model``, then the YAML file, then each ``--set`` override, validated strictly."""
    tree: dict = {}
    origin = {}
    if path is not None:
        path = Path(path)
        try:
            loaded = yaml.safe_load(path.read_text())
        except FileNotFoundError:
            raise ConfigError(f"{path}: config file not found") from None
        except yaml.YAMLError as e:
            raise ConfigError(f"{path}: not valid YAML ({e})") from None
        if loaded is not None and not isinstance(loaded, dict):
            raise ConfigError(f"{path}: expected a mapping of keys to values at the top level")
        tree = loaded or {}
    file_sections = _sections(tree) | ({""} if tree else set())  # "": the whole config, if the file sets any key
    for text in overrides:
        key, value = parse_override(text)
        _set(tree, key, value, f"--set {text}")
        origin[key] = f"--set {text}"

    def origin_of(key: str) -> str:
        """Who set ``key``: the last override that set it or a section holding it; for a section (an
        unknown one, or one a validator rejects as a whole), every override inside it and the file if
        the file sets keys in it; else the file."""
        setters = [where for k, where in origin.items() if k == key or key.startswith(k + ".")]
        if setters:
            return setters[-1]
        inside = [where for k, where in origin.items() if not key or k.startswith(key + ".")]
        if path is not None and (not inside or key in file_sections):
            inside.append(str(path))
        return ", ".join(inside) if inside else "config"

    try:
        return model.model_validate(tree)
    except ValidationError as e:
        raise ConfigError(_explain(e, model, origin_of)) from None


def dump(config: BaseModel, exclude: set[str] | None = None) -> str:
    """The resolved config as YAML (every key, defaults included; but those in ``exclude``)."""
    return yaml.safe_dump(config.model_dump(mode="json", exclude=exclude), sort_keys=False)


def config_hash(config: BaseModel, exclude: set[str] | None = None) -> str:
    return hashlib.sha256(dump(config, exclude).encode()).hexdigest()[:16]
