"""The generic configuration machinery: frozen, validated, JSON-safe dataclasses.

Every config is a frozen dataclass deriving from :class:`ConfigBase`. :meth:`ConfigBase.from_dict`
builds one from plain data and rejects unknown keys with the list of allowed ones;
:meth:`ConfigBase.to_dict` returns plain JSON-safe data; :meth:`ConfigBase.merged` deep-merges a
dict of overrides. Values are checked in ``__post_init__`` so that a bad value fails when the
config is made, with a message that names the field, the value and what is allowed.

This module imports nothing of the package; :mod:`accompany_gym.config` holds the env's configs.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, TypeVar, Union

T = TypeVar("T", bound="ConfigBase")


class ConfigError(ValueError):
    """A configuration value or key is not allowed."""


def _suggest(key: str, allowed: list[str]) -> str:
    close = difflib.get_close_matches(key, allowed, n=1)
    return f" Did you mean {close[0]!r}?" if close else ""


def _convert(value: Any, hint: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    if isinstance(hint, type) and issubclass(hint, ConfigBase):
        if isinstance(value, hint):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a mapping for {hint.__name__}, got {value!r}")
        return hint.from_dict(value, _where=where)
    if origin in (Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, where)
            except (ConfigError, TypeError, ValueError) as exc:
                errors.append(str(exc))
        raise ConfigError(f"{where}: {value!r} does not fit {hint}: {'; '.join(errors)}")
    if origin is tuple:
        args = typing.get_args(hint)
        if isinstance(value, (str, bytes, Mapping)) or not hasattr(value, "__iter__"):
            raise ConfigError(f"{where}: expected a sequence, got {value!r}")
        items = list(value)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(items))
        if len(items) != len(args):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(items)}: {value!r}")
        return tuple(_convert(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(items, args)))
    if origin in (dict, Mapping) or hint in (dict, Mapping):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a mapping, got {value!r}")
        return dict(value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def _to_plain(value: Any) -> Any:
    if isinstance(value, ConfigBase):
        return value.to_dict()
    if isinstance(value, tuple):
        return [_to_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _to_plain(v) for k, v in value.items()}
    return value


#: Every number in every config is finite and at most this large in magnitude unless its field
#: says otherwise (``field(metadata={"allow_inf": True})`` or ``{"max_abs": X}``): a value like
#: 1e300 in a rate, a count or a horizon is a typo, and would hang the simulation.
MAX_ABS = 1e6


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    hints = _HINTS.get(cls)
    if hints is None:
        hints = _HINTS[cls] = typing.get_type_hints(cls)
    return hints


def _check_leaf(value: Any, hint: Any, where: str, meta: Mapping[str, Any]) -> None:
    origin = typing.get_origin(hint)
    if origin in (Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return
        kinds = [a for a in args if a is not type(None)]
        if len(kinds) == 1:
            _check_leaf(value, kinds[0], where, meta)
        return
    if origin is tuple:
        if not isinstance(value, tuple):
            raise ConfigError(f"{where}: expected a sequence, got {value!r}")
        args = typing.get_args(hint)
        for i, v in enumerate(value):
            a = args[0] if len(args) == 2 and args[1] is Ellipsis else args[min(i, len(args) - 1)]
            _check_leaf(v, a, f"{where}[{i}]", meta)
        return
    if hint is float or hint is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if hint is int and not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        if value != value:
            raise ConfigError(f"{where} must be a number, got NaN")
        if math.isinf(value) and not meta.get("allow_inf"):
            raise ConfigError(f"{where} must be finite, got {value!r}")
        limit = meta.get("max_abs", MAX_ABS)
        if math.isfinite(value) and abs(value) > limit:
            raise ConfigError(f"{where} must be at most {limit:g} in magnitude, got {value!r}")
        return
    if hint is bool and not isinstance(value, bool):
        raise ConfigError(f"{where}: expected true or false, got {value!r}")
    if hint is str and not isinstance(value, str):
        raise ConfigError(f"{where}: expected a string, got {value!r}")


def check_values(obj: Any) -> None:
    """Types, finiteness and magnitude of every number field of a config (see MAX_ABS)."""
    cls = type(obj)
    hints = _hints(cls)
    for f in dataclasses.fields(obj):
        _check_leaf(getattr(obj, f.name), hints[f.name], f"{cls.__name__}.{f.name}", f.metadata)


@dataclass(frozen=True)
class ConfigBase:
    """Base of all configs: strict ``from_dict``, JSON-safe ``to_dict``, deep ``merged``.

    Every config, however it is built (``from_dict``, keyword arguments, ``merged``), checks
    the types, finiteness and magnitude of its numbers (:func:`check_values`) before its own
    ``__post_init__`` checks.
    """

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        own = cls.__dict__.get("__post_init__")
        if own is None:
            if hasattr(cls, "__post_init__"):
                return  # it inherits a config parent's checked __post_init__

            def post_init(self: Any) -> None:
                check_values(self)

        else:

            def post_init(self: Any) -> None:
                check_values(self)
                own(self)

        cls.__post_init__ = post_init  # type: ignore[attr-defined]

    @classmethod
    def from_dict(cls: type[T], data: Mapping[str, Any], _where: str | None = None) -> T:
        where = _where or cls.__name__
        if not isinstance(data, Mapping):
            raise ConfigError(f"{where}: expected a mapping, got {data!r}")
        hints = typing.get_type_hints(cls)
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = [k for k in data if k not in names]
        if unknown:
            key = unknown[0]
            raise ConfigError(
                f"{where}: unknown key {key!r}.{_suggest(str(key), names)} "
                f"Allowed keys: {', '.join(names)}."
            )
        kwargs = {k: _convert(v, hints[k], f"{where}.{k}") for k, v in data.items()}
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON-serialisable data that :meth:`from_dict` turns back into this config."""
        return {f.name: _to_plain(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def merged(self: T, overrides: Mapping[str, Any] | None) -> T:
        """A copy with ``overrides`` deep-merged in (nested configs merge, other values replace)."""
        if not overrides:
            return self
        data = self.to_dict()
        _deep_update(data, overrides, type(self).__name__, type(self))
        return type(self).from_dict(data)


def merge_mappings(base: Mapping[str, Any], new: Mapping[str, Any]) -> dict[str, Any]:
    """Plain nested mappings (``gym.make`` keyword overrides, ROS parameters) merged: a copy of
    ``base`` with ``new`` over it, nested mappings merged, other values replaced. Unlike
    :meth:`ConfigBase.merged` it knows no config, so it checks no key."""
    out = dict(base)
    for key, value in new.items():
        old = out.get(key)
        if isinstance(value, Mapping) and isinstance(old, Mapping):
            out[key] = merge_mappings(old, value)
        else:
            out[key] = value
    return out


def _deep_update(base: dict[str, Any], new: Mapping[str, Any], where: str, cls: type) -> None:
    if not isinstance(new, Mapping):
        raise ConfigError(f"{where}: expected a mapping of overrides, got {new!r}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for key, value in new.items():
        if key not in names:
            raise ConfigError(
                f"{where}: unknown key {key!r}.{_suggest(str(key), names)} "
                f"Allowed keys: {', '.join(names)}."
            )
        hint = hints[key]
        if isinstance(value, ConfigBase):
            value = value.to_dict()
        if (
            isinstance(hint, type)
            and issubclass(hint, ConfigBase)
            and isinstance(value, Mapping)
            and isinstance(base.get(key), dict)
        ):
            _deep_update(base[key], value, f"{where}.{key}", hint)
        else:
            base[key] = _to_plain(value)


# ----------------------------------------------------------------------------- checks


def _positive(obj: Any, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if value is None:
            continue
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(
                f"{type(obj).__name__}.{name} must be a finite number > 0, got {value!r}"
            )


def _non_negative(obj: Any, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (math.isfinite(value) and value >= 0):
            raise ConfigError(
                f"{type(obj).__name__}.{name} must be a finite number >= 0, got {value!r}"
            )


def _probability(obj: Any, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (0.0 <= value <= 1.0):
            raise ConfigError(f"{type(obj).__name__}.{name} must lie in [0, 1], got {value!r}")


def _at_most(obj: Any, limit: float, *names: str, why: str = "") -> None:
    """Upper bounds: a value beyond them is a typo or switches something off."""
    for name in names:
        value = getattr(obj, name)
        if value is not None and value > limit:
            raise ConfigError(
                f"{type(obj).__name__}.{name} must be at most {limit:g}, got {value!r}"
                + (f" ({why})" if why else "")
            )


def _at_least(obj: Any, limit: float, *names: str, why: str = "") -> None:
    for name in names:
        value = getattr(obj, name)
        if value is not None and value < limit:
            raise ConfigError(
                f"{type(obj).__name__}.{name} must be at least {limit:g}, got {value!r}"
                + (f" ({why})" if why else "")
            )


def _choice(obj: Any, name: str, allowed: tuple[str, ...]) -> None:
    value = getattr(obj, name)
    if value not in allowed:
        raise ConfigError(
            f"{type(obj).__name__}.{name} must be one of {', '.join(map(repr, allowed))}, "
            f"got {value!r}.{_suggest(str(value), list(allowed))}"
        )
