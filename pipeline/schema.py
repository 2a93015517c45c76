"""JSON Schema validation of container metadata, run configs and manifests (schemas/)."""
from __future__ import annotations

import functools
import json
from importlib import resources

import jsonschema

from stages.errors import FormatError


@functools.lru_cache(maxsize=None)
def _validator(name: str):
    text = resources.files("schemas").joinpath(f"{name}.schema.json").read_text()
    schema = json.loads(text)
    cls = jsonschema.validators.validator_for(schema)
    # The schemas themselves are checked against their metaschema by the test suite
    # (test_schemas_are_valid); checking them again here would cost every cold open ~10 ms.
    return cls(schema)


def validate(instance, name: str, what: str) -> None:
    """Raise FormatError naming the first violation of schema ``name``."""
    error = jsonschema.exceptions.best_match(_validator(name).iter_errors(instance))
    if error is not None:
        where = "/".join(str(p) for p in error.absolute_path) or "(top)"
        raise FormatError(f"{what}: {where}: {error.message[:200]}")
