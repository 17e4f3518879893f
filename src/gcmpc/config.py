"""Typed configs: dataclasses <-> TOML, and atomic file writes.

Every run writes its resolved config next to its results with :func:`write_config`.
A config file (TOML) fills a dataclass with :func:`load_config`; unknown keys and
wrong types are refused with a sentence that names the key.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
import tomllib
import typing
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file in the same folder + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp makes the file 0600; give it the usual permissions (umask applies)
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def to_dict(obj: Any) -> Any:
    """A dataclass (nested) as plain dicts, lists and scalars."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): to_dict(v) for k, v in obj.items()}
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalar
        return obj.item()
    return obj


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


#: TOML has no null: None is written as this string and read back as None for
#: optional fields.
NONE = "none"


def dumps_toml(d: dict, _prefix: str = "") -> str:
    """A small TOML writer for nested dicts of scalars and lists (None -> "none")."""
    lines: list[str] = []
    tables: list[tuple[str, dict]] = []
    for k, v in d.items():
        if v is None:
            lines.append(f"{k} = {json.dumps(NONE)}")
        elif isinstance(v, dict):
            tables.append((k, v))
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    out = "\n".join(lines)
    for k, v in tables:
        name = f"{_prefix}{k}"
        body = dumps_toml(v, name + ".")
        out += ("\n\n" if out else "") + f"[{name}]\n" + body
    return out.strip("\n") + "\n"


def write_config(path: str | os.PathLike, cfg: Any) -> Path:
    """Write the resolved config ``cfg`` (a dataclass) as TOML, atomically."""
    path = Path(path)
    atomic_write_text(path, dumps_toml(to_dict(cfg)))
    return path


def from_dict(cls: type[T], data: dict, *, where: str = "", base: T | None = None) -> T:
    """Build dataclass ``cls`` from ``data``, refusing unknown keys and bad types.

    A key left out keeps its default: for a nested table the default of the field
    that holds it (``base``), so that ``[controller]`` with one key changes that key
    of the parent's default controller, not of a plain ``ControllerConfig()``.
    """
    if not isinstance(data, dict):
        raise ValueError(f"config section '{where or cls.__name__}' must be a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    names = set(fields)
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(
            f"unknown config key(s) {unknown} in '{where or cls.__name__}'; "
            f"valid keys: {sorted(names)}"
        )
    kwargs = {}
    for key, value in data.items():
        hint = hints[key]
        label = f"{where}.{key}" if where else key
        if dataclasses.is_dataclass(hint):
            if base is not None:
                nested = getattr(base, key)
            else:
                nested = field_default(fields[key])
            if nested is dataclasses.MISSING:
                nested = None
            kwargs[key] = from_dict(hint, value, where=label, base=nested)
            continue
        kwargs[key] = _coerce(hint, value, label)
    if base is not None:
        return dataclasses.replace(base, **kwargs)
    return cls(**kwargs)


def merge_tables(into: dict, table: dict) -> dict:
    """Merge the nested dict ``table`` into ``into`` (in place; returned): a key
    whose values are tables on both sides is merged key by key, any other value
    replaces the old one."""
    for k, v in table.items():
        if isinstance(v, dict) and isinstance(into.get(k), dict):
            merge_tables(into[k], v)
        else:
            into[k] = v
    return into


def dotted(table: dict, prefix: str = "") -> dict[str, Any]:
    """A nested table as ``{"a.b": value}`` (the keys :func:`parse_settings`
    reads)."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        if isinstance(v, dict):
            out.update(dotted(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def parse_settings(items: list[str]) -> dict:
    """``FIELD=VALUE`` strings (VALUE in TOML, FIELD dotted for a nested table:
    ``cost.w_v=2``) as one nested table, unchecked (check it with
    :func:`from_dict`)."""
    import tomllib

    out: dict = {}
    for item in items:
        key, eq, raw = item.partition("=")
        if not eq or not key.strip():
            raise ValueError(f"{item!r} is not FIELD=VALUE")
        try:
            table = tomllib.loads(f"{key.strip()} = {raw.strip()}")
        except tomllib.TOMLDecodeError as e:
            hint = (
                f"; a string needs quotes: {key.strip()}='\"{raw.strip()}\"'"
                if raw.strip().isidentifier()
                else ""
            )
            raise ValueError(f"{item!r}: the value is not TOML ({e}){hint}") from None
        merge_tables(out, table)
    return out


#: dataclass field metadata of a setting that no run reads, because it is resolved
#: into others before the run starts (``ValueMPCConfig.realtime_horizon``, which
#: ``gcmpc track`` turns into ``horizon``): a run's cache key leaves it out
#: (:func:`gcmpc.experiments.cache.describe`), since the run is the same without it
RESOLVED_BEFORE_RUN = "resolved_before_run"


def field_default(f: dataclasses.Field) -> Any:
    """A dataclass field's default value (a fresh one from its factory), or
    ``dataclasses.MISSING`` if it has none."""
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return f.default


def _coerce(hint: Any, value: Any, label: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        if type(None) in args and (value is None or value == NONE):
            return None
        if isinstance(value, dict):
            for a in args:
                if dataclasses.is_dataclass(a):
                    return from_dict(a, value, where=label)
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(a, value, label)
            except ValueError:
                pass
        raise ValueError(f"config key '{label}' = {value!r} does not fit {hint}")
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"config key '{label}' must be a list, got {value!r}")
        inner = args[0] if args else Any
        seq = [_coerce(inner, v, label) for v in value]
        return tuple(seq) if origin is tuple else seq
    if origin is typing.Literal:
        if value not in args:
            raise ValueError(
                f"config key '{label}' must be one of {list(args)}, got {value!r}"
            )
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"config key '{label}' must be a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"config key '{label}' must be an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(
                f"config key '{label}' must be true or false, got {value!r}"
            )
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"config key '{label}' must be a string, got {value!r}")
        return value
    return value


def load_config(cls: type[T], path: str | os.PathLike) -> T:
    """Read a TOML file into dataclass ``cls``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config file {path} does not exist")
    with open(path, "rb") as f:
        try:
            data = tomllib.load(f)
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"config file {path} is not valid TOML: {exc}") from exc
    return from_dict(cls, data)
