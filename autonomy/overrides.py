"""``section.field=value`` overrides of a frozen dataclass config (``autonomy.config.Config``):
the value in JSON (or a bare string), coerced to the type of the field it replaces, and a
precise error for an unknown setting, a section named as a field or a value of the wrong type."""

from __future__ import annotations

import json
from dataclasses import fields, is_dataclass, replace
from typing import Any, TypeVar

import numpy as np

C = TypeVar("C")


def _coerce(current: Any, text: str, path: str) -> Any:
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        value = text
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise ValueError(f"{path}: expected true or false, got {text!r}")
        return value
    if isinstance(current, (int, float)) and not isinstance(current, bool):
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise ValueError(f"{path}: expected a number, got {text!r}")
        if isinstance(current, int) and not isinstance(current, bool):
            if float(value) != int(value):
                raise ValueError(f"{path}: expected an integer, got {text!r}")
            return int(value)
        if not np.isfinite(value):
            raise ValueError(f"{path}: expected a finite number, got {text!r}")
        return float(value)
    if isinstance(current, tuple):
        if not isinstance(value, list) or len(value) != len(current):
            raise ValueError(f"{path}: expected a list of {len(current)} numbers, got {text!r}")
        return tuple(_coerce(c, json.dumps(v), path) for c, v in zip(current, value))
    if isinstance(current, str):
        return str(value)
    raise ValueError(f"{path}: cannot be set from the command line")


def with_overrides(config: C, overrides: list[str]) -> C:
    """Apply ``section.field=value`` overrides (values in JSON, or bare strings)."""
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r} must look like section.field=value")
        key, text = item.split("=", 1)
        parts = key.strip().split(".")
        config = _set(config, parts, text.strip(), key)
    return config


def _set(obj: Any, parts: list[str], text: str, full: str) -> Any:
    names = {f.name for f in fields(obj)}
    head = parts[0]
    if head not in names:
        raise ValueError(f"unknown setting {full!r}: {type(obj).__name__} has {sorted(names)}")
    current = getattr(obj, head)
    if len(parts) == 1:
        if is_dataclass(current):
            raise ValueError(f"{full!r} is a section; name one of its fields")
        return replace(obj, **{head: _coerce(current, text, full)})
    if not is_dataclass(current):
        raise ValueError(f"unknown setting {full!r}: {head!r} has no fields")
    return replace(obj, **{head: _set(current, parts[1:], text, full)})
