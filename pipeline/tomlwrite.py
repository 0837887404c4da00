"""A small TOML 1.0 writer: what :func:`tomllib.loads` reads back to the same document.

It writes the types a job config holds: tables (``dict``), arrays of tables
(a non-empty ``list`` of ``dict``), strings, booleans, integers (64-bit, as
TOML requires), floats and arrays of those.  Strings are basic strings with
every character the spec forbids there escaped (``"``, ``\\``, the control
characters U+0000 to U+001F and U+007F); any other Unicode character is
written as it is, so the file is UTF-8.  Keys are bare where the spec allows
(``A-Za-z0-9_-``) and quoted otherwise.  Floats are written by ``repr``,
which gives the shortest decimal that reads back to the same double, with
``inf``, ``-inf`` and ``nan`` for the special values.

    from pipeline.tomlwrite import dumps
    tomllib.loads(dumps(doc)) == doc

A value TOML cannot hold (None, an integer outside 64 bits, a string with a
lone surrogate) raises :class:`TypeError` or :class:`ValueError` naming the
key, dotted.  An array that mixes tables and other values is written inline.
"""

from __future__ import annotations

import math
import re

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_NAMED_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}
_INT64 = (-(2**63), 2**63 - 1)


def dumps(doc: dict, header: str = "") -> str:
    """``doc`` as a TOML document; ``header`` (one or more lines) goes first as comments."""
    out = [f"# {line}" for line in header.splitlines()]
    if out:
        out.append("")
    _table(out, (), doc, array_item=False)
    while out and out[-1] == "":
        out.pop()
    return "\n".join(out) + "\n"


def key(k) -> str:
    """A key as TOML writes it: bare if it may be, else a basic string."""
    if not isinstance(k, str):
        raise TypeError(f"TOML keys are strings, got {k!r}")
    return k if _BARE_KEY.fullmatch(k) else string(k)


def string(s: str) -> str:
    """``s`` as a TOML basic string (escaped per the spec; lone surrogates refused)."""
    try:
        s.encode("utf-8")
    except UnicodeEncodeError as err:
        raise ValueError(f"{s!r}: not valid Unicode (a lone surrogate at {err.start}); TOML files are UTF-8") from None
    return '"' + "".join(_escape(c) for c in s) + '"'


def _escape(c: str) -> str:
    if c in _NAMED_ESCAPES:
        return _NAMED_ESCAPES[c]
    if ord(c) < 0x20 or ord(c) == 0x7F:
        return f"\\u{ord(c):04X}"
    return c


def _is_table_array(v) -> bool:
    return isinstance(v, (list, tuple)) and len(v) > 0 and all(isinstance(x, dict) for x in v)


def _path(path) -> str:
    return ".".join(key(k) for k in path)


def _table(out: list, path: tuple, table: dict, array_item: bool):
    scalars = [(k, v) for k, v in table.items() if not isinstance(v, dict) and not _is_table_array(v)]
    subs = [(k, v) for k, v in table.items() if isinstance(v, dict) or _is_table_array(v)]
    # a table holding only sub-tables needs no header of its own
    header = array_item or (path and (scalars or not subs))
    if header:
        out.append(f"[[{_path(path)}]]" if array_item else f"[{_path(path)}]")
    for k, v in scalars:
        out.append(f"{key(k)} = {value(v, path + (k,))}")
    if header or scalars:
        out.append("")
    for k, v in subs:
        if isinstance(v, dict):
            _table(out, path + (k,), v, array_item=False)
        else:
            for item in v:
                _table(out, path + (k,), item, array_item=True)


def value(v, where=()) -> str:
    """An inline TOML value (``where``: the key path, for errors)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        if not _INT64[0] <= v <= _INT64[1]:
            raise ValueError(f"{_path(where)}: {v} does not fit TOML's 64-bit integers")
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)  # the shortest decimal that reads back to the same double
    if isinstance(v, str):
        return string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(value(x, where) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{key(k)} = {value(x, where + (k,))}" for k, x in v.items()) + "}"
    raise TypeError(f"{_path(where)}: TOML has no value for {type(v).__name__} {v!r}")
