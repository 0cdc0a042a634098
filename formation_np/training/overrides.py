"""``--set FIELD=VALUE``: a configuration field overridden from the command line.

``parse_override("gamma=0.5")`` -> ("gamma", 0.5); ``env.`` in front names a field of
:class:`formation_np.config.EnvConfig`. The value is read against the field's declared type
(:func:`parse_value`), so a typo is a ValueError naming the field, never a silently wrong type.
"""
from __future__ import annotations

import json
import math
from dataclasses import fields

from formation_np import cli
from formation_np.config import EnvConfig, TaskConfig, TrainConfig

_TRUE, _FALSE = ("true", "1", "yes", "on"), ("false", "0", "no", "off")


def parse_value(kind: str, text: str, key: str):
    """The text of ``--set key=text`` read as a value of the field's declared type ``kind``:
    bool (true/false/1/0/yes/no/on/off, any case), int (digits only: no 2.0, no true), float (a
    finite number), str (as written, or a JSON string), tuple (of integers: ``[64, 64]``,
    ``64,64``, ``()`` or ``[]``). ValueError naming the field and the type if it does not fit."""
    t = text.strip()
    if kind == "bool":
        if t.lower() in _TRUE:
            return True
        if t.lower() in _FALSE:
            return False
        raise ValueError(f"--set {key}: expected a bool (true/false/1/0), got {text!r}")
    if kind == "int":
        try:
            return cli._int(t)
        except Exception:
            raise ValueError(f"--set {key}: expected an integer, got {text!r}") from None
    if kind == "float":
        try:
            v = float(t)
        except ValueError:
            raise ValueError(f"--set {key}: expected a number, got {text!r}") from None
        if math.isnan(v) or (math.isinf(v) and key != "grad_clip"):
            raise ValueError(f"--set {key}: expected a finite number, got {text!r}")
        return v
    if kind == "tuple":
        inner = t[1:-1] if t[:1] in "[(" and t[-1:] in "])" else t
        parts = [p for p in inner.replace(" ", "").split(",") if p != ""]
        try:
            return tuple(cli._int(p) for p in parts)
        except Exception:
            raise ValueError(f"--set {key}: expected a tuple of integers like [64,64] or (), got {text!r}") from None
    if kind == "str":
        if len(t) >= 2 and t[0] == t[-1] == '"':
            try:
                return json.loads(t)
            except json.JSONDecodeError:
                pass
        return text
    raise ValueError(f"--set {key}: this field ({kind}) cannot be set from the command line")


def parse_override(item: str):
    """'field=value', 'env.field=value' or 'tasks.field=value' -> (key, value), the value parsed
    against the field's declared type (:func:`parse_value`); ValueError for an unknown field or
    a value that does not fit."""
    if "=" not in item:
        raise ValueError(f"--set takes FIELD=VALUE, got {item!r}")
    key, text = item.split("=", 1)
    key = key.strip()
    cls, name = (EnvConfig, key[4:]) if key.startswith("env.") else (TrainConfig, key)
    if key.startswith("tasks."):
        cls, name = TaskConfig, key[6:]
    decl = {f.name: f for f in fields(cls)}
    if name not in decl or name in ("env", "tasks"):
        raise ValueError(f"--set: unknown field {key!r}; see formation_np/config.py")
    kind = decl[name].type if isinstance(decl[name].type, str) else decl[name].type.__name__
    return key, parse_value(kind, text, key)
