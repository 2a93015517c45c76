"""Validation of container metadata, run configs and manifests against the JSON Schemas (schemas/).

Two ways, one set of schemas: ``validate`` runs jsonschema (writers, `animz verify`, tests);
``check`` interprets the small subset of JSON Schema that the container schemas use, so that
a reader never imports jsonschema (0.11 s of a cold open). ``check`` refuses a schema that
uses any other keyword, and the tests hold both to the same verdicts.
"""
from __future__ import annotations

import functools
import json
import os
import re

from stages.errors import FormatError


@functools.lru_cache(maxsize=None)
def _schema(name: str) -> dict:
    """A plain file read beside the package where there is one: importlib.resources' readers
    (zipfile, threading) cost a cold open ~1 ms of imports."""
    import schemas
    path = os.path.join(os.path.dirname(schemas.__file__), f"{name}.schema.json")
    if os.path.isfile(path):
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    from importlib import resources
    return json.loads(resources.files("schemas").joinpath(f"{name}.schema.json").read_text())


@functools.lru_cache(maxsize=None)
def _validator(name: str):
    import jsonschema
    schema = _schema(name)
    # The schemas themselves are checked against their metaschema by the test suite
    # (test_schemas_are_valid); checking them again here would cost every cold open ~10 ms.
    return jsonschema.validators.validator_for(schema)(schema)


def validate(instance, name: str, what: str) -> None:
    """Raise FormatError naming the first violation of schema ``name`` (jsonschema)."""
    import jsonschema
    error = jsonschema.exceptions.best_match(_validator(name).iter_errors(instance))
    if error is not None:
        where = "/".join(str(p) for p in error.absolute_path) or "(top)"
        raise FormatError(f"{what}: {where}: {error.message[:200]}")


def check(instance, name: str, what: str) -> None:
    """Raise FormatError at the first violation of schema ``name`` (no jsonschema import)."""
    schema = _schema(name)
    _refuse(_violation(instance, schema, schema, ()), what)


def _refuse(problem, what: str) -> None:
    if problem is not None:
        where, message = problem
        raise FormatError(f"{what}: {'/'.join(map(str, where)) or '(top)'}: {message[:200]}")


def check_fields(instance: dict, name: str, fields: tuple, what: str) -> None:
    """``check`` of some top-level properties only: each present and valid by its own subschema
    (a reader indexes chunks by a few fields and checks the rest when it reads the chunk)."""
    schema = _schema(name)
    for key in fields:
        _refuse(((), f"{key!r} is a required property") if key not in instance else
                _violation(instance[key], schema["properties"][key], schema, (key,)), what)


_ANNOTATIONS = {"$schema", "$id", "$defs", "title", "description"}
_TYPES = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, list),
    "string": lambda v: isinstance(v, str),
    "boolean": lambda v: isinstance(v, bool),
    "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
    "integer": lambda v: (isinstance(v, int) and not isinstance(v, bool)) or (isinstance(v, float) and v.is_integer()),
    "null": lambda v: v is None,
}


def _equal(a, b) -> bool:
    """JSON equality: true is not 1, 1 is 1.0."""
    if isinstance(a, bool) or isinstance(b, bool):
        return isinstance(a, bool) and isinstance(b, bool) and a == b
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if _TYPES["number"](a) and _TYPES["number"](b):
        return a == b
    return type(a) is type(b) and a == b


def _violation(v, s: dict, root: dict, at: tuple):
    """(path, message) of the first violation of schema ``s`` by ``v``, or None."""
    for key, rule in s.items():
        problem = _keyword(key, rule, v, s, root, at)
        if problem is not None:
            return problem
    return None


def _keyword(key, rule, v, s, root, at):  # noqa: C901 - one branch per JSON Schema keyword
    # the commonest keywords first (a cold open checks every record's metadata)
    if key in ("required", "properties", "additionalProperties"):
        return _object_keyword(key, rule, v, s, root, at) if isinstance(v, dict) else None
    if key == "type":
        ok = any(_TYPES[t](v) for t in rule) if isinstance(rule, list) else _TYPES[rule](v)
        return None if ok else (at, f"{v!r:.60} is not of type {rule!r}")
    if key == "const":
        return None if _equal(v, rule) else (at, f"{rule!r} was expected")
    if key == "enum":
        return None if any(_equal(v, e) for e in rule) else (at, f"{v!r:.60} is not one of {rule!r}")
    if key in _ANNOTATIONS or key in ("then", "else"):
        return None
    if key in ("minimum", "maximum", "exclusiveMinimum"):
        ok = not _TYPES["number"](v) or {"minimum": v >= rule, "maximum": v <= rule, "exclusiveMinimum": v > rule}[key]
        return None if ok else (at, f"{v!r} violates {key} {rule!r}")
    if key in ("minItems", "maxItems", "uniqueItems", "items"):
        return _array_keyword(key, rule, v, root, at) if isinstance(v, list) else None
    if key in ("minLength", "maxLength", "pattern"):
        if not isinstance(v, str):
            return None
        ok = {"minLength": lambda: len(v) >= rule, "maxLength": lambda: len(v) <= rule,
              "pattern": lambda: re.search(rule, v) is not None}[key]()
        return None if ok else (at, f"{v!r:.60} violates {key} {rule!r}")
    if key in ("minProperties", "maxProperties"):
        if not isinstance(v, dict):
            return None
        ok = len(v) >= rule if key == "minProperties" else len(v) <= rule
        return None if ok else (at, f"has {'fewer' if key == 'minProperties' else 'more'} than {rule} properties")
    if key in ("oneOf", "anyOf"):
        problems = [_violation(v, sub, root, at) for sub in rule]
        matches = problems.count(None)
        if matches == 1 or (matches and key == "anyOf"):
            return None
        deepest = max(problems, key=lambda p: len(p[0])) if not matches else None
        if deepest is not None and len(deepest[0]) > len(at):  # the form that got furthest names the place
            return deepest
        return at, f"matches {matches} of the {len(rule)} allowed forms, not {'one' if key == 'oneOf' else 'any'}"
    if key == "not":
        return (at, "matches a form that is not allowed") if _violation(v, rule, root, at) is None else None
    if key == "if":
        branch = s.get("then" if _violation(v, rule, root, at) is None else "else")
        return None if branch is None else _violation(v, branch, root, at)
    if key == "$ref":
        if not rule.startswith("#/$defs/"):
            raise ValueError(f"schema reference {rule!r} is not supported")
        return _violation(v, root["$defs"][rule[len("#/$defs/"):]], root, at)
    raise ValueError(f"schema keyword {key!r} is not supported by pipeline.schema.check")


def _array_keyword(key, rule, v, root, at):
    if key == "minItems":
        return None if len(v) >= rule else (at, f"has fewer than {rule} items")
    if key == "maxItems":
        return None if len(v) <= rule else (at, f"has more than {rule} items")
    if key == "uniqueItems":
        dup = rule and any(_equal(a, b) for i, a in enumerate(v) for b in v[i + 1:])
        return (at, "has non-unique items") if dup else None
    if rule.keys() == {"type"}:  # long arrays of plain values (a chunk's times): one loop
        test = _TYPES[rule["type"]]
        bad = next((i for i, item in enumerate(v) if not test(item)), None)
        return None if bad is None else _keyword("type", rule["type"], v[bad], rule, root, at + (bad,))
    for i, item in enumerate(v):
        problem = _violation(item, rule, root, at + (i,))
        if problem is not None:
            return problem
    return None


def _object_keyword(key, rule, v, s, root, at):
    if key == "required":
        missing = [k for k in rule if k not in v]
        return (at, f"{missing[0]!r} is a required property") if missing else None
    if key == "additionalProperties":
        if rule is not False:
            raise ValueError("only additionalProperties: false is supported")
        extra = [k for k in v if k not in s.get("properties", {})]
        return (at, f"additional property {extra[0]!r} is not allowed") if extra else None
    for name, sub in rule.items():
        if name in v:
            problem = _violation(v[name], sub, root, at + (name,))
            if problem is not None:
                return problem
    return None
