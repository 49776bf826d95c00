"""Loading configs: YAML files and `--set` overrides into a validated `Config`, strictly.

Loading fails on unknown keys, wrong types and out-of-range values with a message naming the key
and the file, so a typo never silently falls back to a default.
"""

from __future__ import annotations

import dataclasses
import re
import types
import typing
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin

import yaml

from common.config import Config, ConfigError
from common.layout import NUM_OPTIONS


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


_FLOAT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def _coerce(value: Any, tp: Any, key: str, src: str) -> Any:
    """Check `value` against the annotation `tp`; ints are accepted where floats are expected."""
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        options = get_args(tp)
        if value is None and type(None) in options:
            return None
        for option in options:
            if option is type(None):
                continue
            try:
                return _coerce(value, option, key, src)
            except ConfigError:
                pass
        raise ConfigError(f"{src}: '{key}' must be {_type_name(tp)}, got {value!r}")
    if origin is Literal:
        if value not in get_args(tp):
            raise ConfigError(f"{src}: '{key}' must be one of {list(get_args(tp))}, got {value!r}")
        return value
    if origin is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:  # tuple[T, ...]: any length
            if not isinstance(value, (list, tuple)):
                raise ConfigError(f"{src}: '{key}' must be a list, got {value!r}")
            return tuple(_coerce(v, args[0], key, src) for v in value)
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise ConfigError(f"{src}: '{key}' must be a list of {len(args)} values, got {value!r}")
        return tuple(_coerce(v, a, key, src) for v, a in zip(value, args, strict=True))
    if tp is float:
        if isinstance(value, str) and _FLOAT.fullmatch(value.strip()):
            # YAML 1.1 reads 3e-5 (no dot) as a string; it is plainly a number
            return float(value)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{src}: '{key}' must be a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{src}: '{key}' must be an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{src}: '{key}' must be true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{src}: '{key}' must be a string, got {value!r}")
        return value
    raise ConfigError(f"{src}: '{key}' has an unsupported type {_type_name(tp)}")


def _check_range(value: Any, f: dataclasses.Field[Any], key: str, src: str) -> None:
    lo, hi = f.metadata.get("range", (None, None))
    for v in value if isinstance(value, tuple) else (value,):
        if v is None:
            continue
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise ConfigError(f"{src}: '{key}' = {v!r} is outside [{lo}, {hi}]")


def _build(cls: type[Any], data: Any, prefix: str, src: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"{src}: '{prefix or 'top level'}' must be a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = f"{prefix}.{unknown[0]}" if prefix else unknown[0]
        raise ConfigError(f"{src}: unknown key '{where}' (known: {', '.join(sorted(fields))})")
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        key = f"{prefix}.{name}" if prefix else name
        tp = hints[name]
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            kwargs[name] = _build(tp, value, key, src)
        else:
            kwargs[name] = _coerce(value, tp, key, src)
            _check_range(kwargs[name], fields[name], key, src)
    return cls(**kwargs)


def _set_path(tree: dict[str, Any], dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    node = tree
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"--set {dotted}: '{part}' is not a section")
        node = child
    node[parts[-1]] = value


def apply_overrides(data: dict[str, Any], overrides: list[str] | tuple[str, ...]) -> dict[str, Any]:
    """Set `key.sub=value` items (values parsed as YAML) in a nested dict, in place; returns it."""
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected key=value")
        key, raw = item.split("=", 1)
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            raise ConfigError(f"--set {item!r}: invalid value: {exc}") from exc
        _set_path(data, key.strip(), value)
    return data


def config_from_dict(data: dict[str, Any], src: str = "<dict>") -> Config:
    """Validate a nested dict (as read from YAML) into a Config."""
    result: Config = _build(Config, data, "", src)
    planner = result.planner
    if planner.horizon % planner.option_length:
        raise ConfigError(
            f"{src}: 'planner.horizon' ({planner.horizon}) must be a multiple of "
            f"'planner.option_length' ({planner.option_length})"
        )
    if result.observation.future_steps < planner.horizon:
        raise ConfigError(
            f"{src}: 'observation.future_steps' ({result.observation.future_steps}) must cover "
            f"'planner.horizon' ({planner.horizon}): the planner reads predictions that far"
        )
    if result.model.num_actions != NUM_OPTIONS:
        raise ConfigError(
            f"{src}: 'model.num_actions' ({result.model.num_actions}) must equal the planner's "
            f"{NUM_OPTIONS} macro-actions (common/layout.py), one Q value per option"
        )
    if result.observation.num_tracked >= result.observation.num_agents:
        raise ConfigError(f"{src}: 'observation.num_tracked' must be below 'observation.num_agents'")
    return result


def read_config_data(path: str | Path | None) -> tuple[dict[str, Any], str]:
    """The nested dict a YAML config holds (empty for None) and its name for messages."""
    if path is None:
        return {}, "<defaults>"
    src = str(path)
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ConfigError(f"{src}: cannot read config ({exc.strerror})") from exc
    try:
        loaded = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{src}: invalid YAML: {exc}") from exc
    data = loaded if loaded is not None else {}
    if not isinstance(data, dict):
        raise ConfigError(f"{src}: top level must be a mapping")
    return data, src


def _read_with_overrides(path: str | Path | None, overrides: list[str] | tuple[str, ...]) -> tuple[dict[str, Any], str]:
    data, src = read_config_data(path)
    apply_overrides(data, overrides)
    return data, f"{src} (with --set overrides)" if overrides else src


def configured(
    path: str | Path | None, overrides: list[str] | tuple[str, ...], section: str, key: str, default: Any
) -> Any:
    """One key as the file and overrides set it (else `default`), read before the config is
    checked as a whole: a run's start model must be known before its sizes are merged in."""
    data, _ = _read_with_overrides(path, overrides)
    sec = data.get(section)
    return sec.get(key, default) if isinstance(sec, dict) else default


def load_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()) -> Config:
    """Load a YAML config (None: all defaults) and apply `key.sub=value` overrides (YAML values)."""
    return config_from_dict(*_read_with_overrides(path, overrides))


SIZED = ("model", "observation")
"""The sections a trained model fixes: its architecture and the observation it reads."""
UNTRAINED = ("model.offroad_prior", "model.inference", "model.prior_temperature")
"""Keys of those sections that nothing learns, so a stored model runs under any value of them."""


def load_config_for(
    stored: Config,
    name: str,
    path: str | Path | None = None,
    overrides: list[str] | tuple[str, ...] = (),
    free: tuple[str, ...] = (),
) -> Config:
    """A config to run a stored model under: like `load_config`, but every `model.*` and
    `observation.*` key that the file and overrides leave unset is the stored model's, and one they
    set to another value is an error naming the key and both values (keys in `free` and
    `UNTRAINED` excepted)."""
    data, src = _read_with_overrides(path, overrides)
    given = [(sec, key) for sec in SIZED if isinstance(data.get(sec), dict) for key in data[sec]]
    stored_data = stored.to_dict()
    for sec in SIZED:
        mine = data.get(sec, {})
        if isinstance(mine, dict):  # anything else is config_from_dict's error to report
            data[sec] = {**stored_data[sec], **mine}
    cfg = config_from_dict(data, src)
    for sec, key in given:
        if f"{sec}.{key}" in free or f"{sec}.{key}" in UNTRAINED:
            continue
        want, have = getattr(getattr(stored, sec), key), getattr(getattr(cfg, sec), key)
        if want != have:
            raise ConfigError(f"{src}: '{sec}.{key}' is {have!r}, but {name} was trained with {want!r}")
    return cfg
