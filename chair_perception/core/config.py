"""Typed configuration: frozen dataclasses validated in one place.

Every configuration of the package is a frozen dataclass whose fields are made with
:func:`param`: a default, a description and the allowed range. :func:`validate` checks every
field against its range and raises :class:`~chair_perception.errors.ConfigError` naming the
parameter and the allowed values; dataclasses call it from ``__post_init__``. The nodes declare
one ROS parameter a field from the same metadata (``nodes/common.py``), so the description and
the range a user sees in ``ros2 param describe`` are the ones enforced here.

Tuples stand for ROS arrays; their length is checked with ``length=``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar, get_type_hints

from chair_perception.errors import ConfigError

T = TypeVar("T")

_META_KEY = "chair_perception"


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """What a configuration field accepts: description, numeric range, choices, array length."""

    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] | None = None
    length: int | None = None
    odd: bool = False
    read_only: bool = False

    def range_text(self) -> str:
        """Human-readable allowed values, for error messages and parameter descriptors."""
        parts = []
        if self.choices is not None:
            parts.append("one of " + ", ".join(repr(c) for c in self.choices))
        if self.low is not None or self.high is not None:
            lo = "-inf" if self.low is None else f"{self.low:g}"
            hi = "inf" if self.high is None else f"{self.high:g}"
            parts.append(f"in [{lo}, {hi}]")
        if self.odd:
            parts.append("odd")
        if self.length is not None:
            parts.append(f"{self.length} values")
        return ", ".join(parts) if parts else "any value"


def param(
    default: Any,
    description: str,
    *,
    low: float | None = None,
    high: float | None = None,
    choices: Sequence[str] | None = None,
    length: int | None = None,
    odd: bool = False,
    read_only: bool = False,
) -> Any:
    """A dataclass field with its description and allowed range (see :class:`ParamSpec`)."""
    spec = ParamSpec(
        description=description,
        low=low,
        high=high,
        choices=tuple(choices) if choices is not None else None,
        length=length,
        odd=odd,
        read_only=read_only,
    )
    return dataclasses.field(default=default, metadata={_META_KEY: spec})


def param_spec(field: dataclasses.Field[Any]) -> ParamSpec:
    """The :class:`ParamSpec` of a field made with :func:`param`."""
    spec = field.metadata.get(_META_KEY)
    if spec is None:
        return ParamSpec(description=field.name)
    return spec


def _check_scalar(name: str, value: Any, spec: ParamSpec) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        if spec.choices is None and not isinstance(value, bool):
            raise ConfigError(f"parameter '{name}' must be a number, got {value!r}")
    if isinstance(value, str):
        if spec.choices is not None and value not in spec.choices:
            raise ConfigError(
                f"parameter '{name}' is {value!r}; allowed: {spec.range_text()}"
            )
        return
    if isinstance(value, bool):
        return
    v = float(value)
    if not math.isfinite(v):
        raise ConfigError(f"parameter '{name}' must be finite, got {value!r}")
    if (spec.low is not None and v < spec.low) or (spec.high is not None and v > spec.high):
        raise ConfigError(f"parameter '{name}' is {value!r}; allowed: {spec.range_text()}")
    if spec.odd and (int(v) != v or int(v) % 2 == 0):
        raise ConfigError(f"parameter '{name}' is {value!r}; allowed: {spec.range_text()}")


def validate(config: Any) -> None:
    """Check every field of a config dataclass against its :class:`ParamSpec`.

    Raises ``ConfigError`` (a ``ValueError``) naming the first bad parameter.
    """
    for field in dataclasses.fields(config):
        spec = param_spec(field)
        value = getattr(config, field.name)
        if isinstance(value, tuple):
            if spec.length is not None and len(value) != spec.length:
                raise ConfigError(
                    f"parameter '{field.name}' has {len(value)} values; allowed: "
                    f"{spec.range_text()}"
                )
            for item in value:
                _check_scalar(field.name, item, spec)
        elif value is not None:
            _check_scalar(field.name, value, spec)


def _coerce(name: str, value: Any, annotation: Any) -> Any:
    """Convert a plain value (from YAML or ROS) to the field's annotated type."""
    text = str(annotation)
    try:
        if text.startswith("tuple"):
            if isinstance(value, str) or not hasattr(value, "__iter__"):
                raise TypeError
            items = list(value)
            if "float" in text:
                return tuple(float(v) for v in items)
            if "int" in text:
                out = []
                for v in items:
                    if float(v) != int(v):
                        raise ValueError
                    out.append(int(v))
                return tuple(out)
            return tuple(str(v) for v in items)
        if annotation is bool or text == "bool":
            if not isinstance(value, bool):
                raise TypeError
            return value
        if annotation is int or text == "int":
            if isinstance(value, bool) or float(value) != int(value):
                raise ValueError
            return int(value)
        if annotation is float or text == "float":
            if isinstance(value, bool):
                raise TypeError
            return float(value)
        if annotation is str or text == "str":
            if not isinstance(value, str):
                raise TypeError
            return value
    except (TypeError, ValueError) as exc:
        raise ConfigError(
            f"parameter '{name}' must be of type {text}, got {value!r}"
        ) from exc
    return value


def from_mapping(cls: type[T], values: Mapping[str, Any], *, strict: bool = True) -> T:
    """Build config ``cls`` from a mapping (a YAML ``ros__parameters`` block, say).

    Unknown keys raise ``ConfigError`` when ``strict``; missing keys take their defaults.
    """
    hints = get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(values) - names)
    if strict and unknown:
        raise ConfigError(
            f"unknown parameter(s) {', '.join(unknown)} for {cls.__name__}; known: "
            f"{', '.join(sorted(names))}"
        )
    kwargs = {k: _coerce(k, v, hints[k]) for k, v in values.items() if k in names}
    return cls(**kwargs)


def to_mapping(config: Any) -> dict[str, Any]:
    """Plain dict of a config (tuples as lists), for YAML and JSON."""
    out: dict[str, Any] = {}
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        out[field.name] = list(value) if isinstance(value, tuple) else value
    return out
