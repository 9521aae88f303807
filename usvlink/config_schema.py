"""JSON Schema (draft 2020-12) of the config files, generated from the dataclasses in usvlink/config.py.

Types, enums, required keys and defaults come from the type hints and field
defaults; ranges from the fields' checks (``Range``: ``above(lo, hi)``, ``in_range(lo, hi)``;
``entries(lo, hi)``); descriptions from the fields' ``doc`` and the classes' docstrings. Every
object is closed (``additionalProperties: false``), as the loader rejects
unknown keys. The schema is what an editor can check as you type; the loader
checks more (cross-field rules such as "give exactly one of shape or slots"),
so a file the schema accepts can still be a config error, never the reverse.
"""
from __future__ import annotations

import dataclasses
import inspect
import types
import typing
from typing import Any, Literal, Union

from usvlink import config as c

DIALECT = "https://json-schema.org/draft/2020-12/schema"
KINDS = {"fleet": c.FleetConfig, "scenario": c.ScenarioConfig}
VESSEL_ID_PATTERN = "^[A-Za-z0-9_-]{1,32}$"   # config._vessel_id's rule

# a field check -> its JSON Schema keywords (Range for numbers, entries for arrays)
_CHECKS = {
    c._vessel_id: {"pattern": VESSEL_ID_PATTERN},
}


def check_keywords(check: Any) -> dict:
    """JSON Schema keywords for a field check; {} for a check the schema cannot say."""
    if check is None:
        return {}
    if isinstance(check, c.Range):
        return {"exclusiveMinimum" if check.lo_open else "minimum": check.lo, "maximum": check.hi}
    if check in _CHECKS:
        return dict(_CHECKS[check])
    if getattr(check, "__qualname__", "") == "entries.<locals>.check":
        lo, hi = (inspect.getclosurevars(check).nonlocals[k] for k in ("lo", "hi"))
        return {"minItems": lo, "maxItems": hi}
    return {}


def config_data(v: Any) -> Any:
    """A config dataclass (or a field's value) as plain YAML/JSON data: mappings, lists, scalars."""
    if isinstance(v, tuple):
        return [config_data(x) for x in v]
    if dataclasses.is_dataclass(v):
        return {f.name: config_data(getattr(v, f.name)) for f in dataclasses.fields(v)}
    return v


class _Builder:
    def __init__(self) -> None:
        self.defs: dict[str, dict] = {}

    def type_schema(self, tp: Any) -> dict:
        origin = typing.get_origin(tp)
        if tp is Any:
            return {}
        if origin in (Union, types.UnionType):
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            nullable = len(args) < len(typing.get_args(tp))
            inner = self.type_schema(args[0]) if len(args) == 1 else {"anyOf": [self.type_schema(a) for a in args]}
            return _nullable(inner) if nullable else inner
        if origin is Literal:
            values = list(typing.get_args(tp))
            return {"type": _json_type(type(values[0])), "enum": values}
        if origin is tuple:
            item, _ellipsis = typing.get_args(tp)
            return {"type": "array", "items": self.type_schema(item)}
        if dataclasses.is_dataclass(tp):
            return {"$ref": f"#/$defs/{self.object_def(tp)}"}
        return {"type": _json_type(tp)}

    def object_def(self, cls: type) -> str:
        name = cls.__name__
        if name in self.defs:
            return name
        self.defs[name] = {}  # placeholder against recursion
        hints = typing.get_type_hints(cls)
        props, required = {}, []
        for f in dataclasses.fields(cls):
            if not f.init:
                continue
            s = self.type_schema(hints[f.name])
            keywords = check_keywords(f.metadata.get("check"))
            if keywords:
                s = _constrain(s, keywords)
            doc = f.metadata.get("doc")
            if doc:
                s = {"description": doc, **s}
            if f.default is not dataclasses.MISSING:
                s["default"] = config_data(f.default)
            elif f.default_factory is dataclasses.MISSING:
                required.append(f.name)
            props[f.name] = s
        d: dict = {"type": "object", "properties": props, "additionalProperties": False}
        if required:
            d["required"] = required
        doc = inspect.getdoc(cls)
        if doc and not doc.startswith(f"{name}("):  # not dataclass's generated signature
            d = {"description": " ".join(doc.split()), **d}
        self.defs[name] = d
        return name


def _json_type(tp: type) -> str:
    return {bool: "boolean", int: "integer", float: "number", str: "string"}[tp]


def _nullable(s: dict) -> dict:
    if "$ref" in s or "anyOf" in s:
        return {"anyOf": [s, {"type": "null"}]}
    s = dict(s)
    s["type"] = [s["type"], "null"]
    if "enum" in s:
        s["enum"] = s["enum"] + [None]
    return s


def _constrain(s: dict, keywords: dict) -> dict:
    """Add a check's keywords where they apply: number checks to numbers, minItems to arrays."""
    types_ = s.get("type")
    types_ = set(types_ if isinstance(types_, list) else [types_])
    s = dict(s)
    for k, v in keywords.items():
        if k == "minItems" and "array" not in types_:
            if "string" in types_:
                s["minLength"] = v
            continue
        s[k] = v
    return s


def config_schema(kind: str = "any") -> dict:
    """The schema of a fleet file, a scenario file, or (``any``) either."""
    b = _Builder()
    if kind == "any":
        refs = [{"$ref": f"#/$defs/{b.object_def(KINDS[k])}"} for k in KINDS]
        top: dict = {"title": "usvlink config (a fleet file or a scenario file)", "oneOf": refs}
    else:
        top = {"title": f"usvlink {kind} config", "$ref": f"#/$defs/{b.object_def(KINDS[kind])}"}
    return {"$schema": DIALECT, **top, "$defs": b.defs}
