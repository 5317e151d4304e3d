"""Load a TOML config file into its typed model, with errors a person can act on.

Every problem becomes one line ``<file>: <key.path>: <what is wrong> (got <value>)``, and all
of a file's problems are reported together in one :class:`~facadebot.errors.ConfigError`.
"""

from __future__ import annotations

import difflib
import re
import tomllib
import types
import typing
from collections.abc import Iterable
from pathlib import Path
from typing import Any, TypeVar

import tomli_w
from pydantic import BaseModel, ValidationError
from pydantic_core import ErrorDetails

from facadebot.errors import ConfigError

from .schema import CROSS_FIELD, KINDS, Section

M = TypeVar("M", bound=Section)

_TYPE_WORDS = {
    "float_type": "a number",
    "float_parsing": "a number",
    "int_type": "an integer",
    "int_parsing": "an integer",
    "int_from_float": "an integer",
    "bool_type": "true or false",
    "bool_parsing": "true or false",
    "string_type": "a string",
    "list_type": "a list",
    "model_type": "a table",
    "model_attributes_type": "a table",
    "dict_type": "a table",
    "path_type": "a path (a string)",
    "finite_number": "a finite number",
}
_BOUND_WORDS = {
    "greater_than": ("gt", "greater than"),
    "greater_than_equal": ("ge", "at least"),
    "less_than": ("lt", "less than"),
    "less_than_equal": ("le", "at most"),
}


def kind_of(path: Path) -> str:
    """The config kind a file's name announces: ``robot.toml``, ``sim-lab.toml`` → robot, sim."""
    word = re.split(r"[-_.]", path.name, maxsplit=1)[0].lower()
    if word not in KINDS:
        kinds = ", ".join(KINDS)
        raise ConfigError(
            [
                f"{path}: cannot tell which config this is from its name; "
                f"name it <kind>.toml or pass --kind ({kinds})"
            ]
        )
    return word


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file; unreadable files and syntax errors become a :class:`ConfigError`."""
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as err:
        raise ConfigError([f"{path}: cannot read: {err.strerror or err}"]) from err
    except UnicodeDecodeError as err:
        raise ConfigError([f"{path}: not UTF-8 text (byte offset {err.start})"]) from err
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError([f"{path}: invalid TOML: {err}"]) from err


def load_config(path: str | Path, kind: str | None = None) -> Section:
    """Read ``path`` and validate it as config ``kind`` (default: from the file's name)."""
    path = Path(path)
    kind = kind or kind_of(path)
    if kind not in KINDS:
        raise ConfigError([f"{path}: unknown config kind {kind!r} (one of {', '.join(KINDS)})"])
    return validate_config(KINDS[kind], read_toml(path), source=str(path), base_dir=path.parent)


def validate_config(
    model: type[M], data: dict[str, Any], *, source: str, base_dir: Path | None = None
) -> M:
    """Validate parsed TOML ``data`` as ``model``; relative paths are taken from ``base_dir``."""
    try:
        return model.model_validate(data, context={"base_dir": base_dir})
    except ValidationError as err:
        raise ConfigError([f"{source}: {line}" for line in explain(model, err.errors())]) from err


def explain(model: type[BaseModel], errors: Iterable[ErrorDetails]) -> list[str]:
    """One ``key.path: problem`` line per pydantic error."""
    lines = []
    for error in errors:
        loc = [str(part) for part in error["loc"]]
        kind = error["type"]
        ctx = error.get("ctx") or {}
        got = _show(error.get("input"))
        if kind == CROSS_FIELD:
            loc += str(ctx["field"]).split(".")
            problem = str(ctx["rule"])
        elif kind == "extra_forbidden":
            problem = "unknown key"
            known = _keys_at(model, loc[:-1])
            close = difflib.get_close_matches(loc[-1], known, n=1, cutoff=0.6)
            if close:
                problem += f" (did you mean {close[0]!r}?)"
            elif known:
                problem += f" (known keys: {', '.join(known)})"
        elif kind == "missing":
            problem = "required key is missing"
        elif kind in _BOUND_WORDS:
            key, words = _BOUND_WORDS[kind]
            problem = f"must be {words} {ctx[key]} (got {got})"
        elif kind == "literal_error":
            problem = f"must be one of {ctx['expected']} (got {got})"
        elif kind in _TYPE_WORDS:
            problem = f"must be {_TYPE_WORDS[kind]} (got {got})"
        else:
            problem = f"{error['msg']} (got {got})"
        lines.append(f"{'.'.join(loc) or '(top level)'}: {problem}")
    return lines


def dump_toml(config: BaseModel) -> str:
    """The effective config as TOML: every key with its value, defaults filled in.

    TOML has no null, so unset optional keys are left out (their absence is their default).
    """
    return tomli_w.dumps(config.model_dump(mode="json", exclude_none=True))


def _show(value: Any) -> str:
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def _keys_at(model: type[BaseModel], loc: list[str]) -> list[str]:
    """The keys the schema allows at ``loc`` (a table path) below ``model``."""
    current: type[BaseModel] | None = model
    for part in loc:
        if current is None or part not in current.model_fields:
            return []
        current = _model_in(current.model_fields[part].annotation)
    return list(current.model_fields) if current is not None else []


def _model_in(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        for arg in typing.get_args(annotation):
            found = _model_in(arg)
            if found is not None:
                return found
    return None
