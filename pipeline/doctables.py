"""The documentation's tables, rendered from the code they describe.

``docs/store-format.md`` holds the table of stored arrays, from
``pipeline.schema.ARRAYS``; ``docs/configuration.md`` the table of config
keys, from ``pipeline.config.KEYS``.  Each sits between two markers::

    <!-- generated:store -->  ...  <!-- /generated:store -->
    <!-- generated:config --> ...  <!-- /generated:config -->

``python -m pipeline.doctables`` rewrites those blocks; ``tests/test_docs.py``
fails when a file's block differs from what this module renders, so the
documentation cannot drift from the schema or the parser.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def store_table() -> str:
    """The markdown table of every stored array: name, dtype, dims, units, chunks, codec, content."""
    from pipeline.schema import ARRAYS

    rows = [
        "| name | dtype | dims | units | chunks | codec | content |",
        "|---|---|---|---|---|---|---|",
    ]
    for spec in ARRAYS.values():
        dims = "(" + ", ".join(spec.dims) + (",)" if len(spec.dims) == 1 else ")")
        rows.append(
            f"| `{spec.name}` | {spec.dtype} | {dims} | {_cell(spec.units)} | {_cell(spec.chunks)} "
            f"| {_cell(spec.codec)} | {_cell(spec.doc)} |"
        )
    return "\n".join(rows) + "\n"


def _default(key) -> str:
    from pipeline.config import REQUIRED

    if key.shown is not None:
        return key.shown
    value = key.default
    if value is REQUIRED:
        return "required"
    if value is None:
        return "unset"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, tuple):
        return "[" + ", ".join(f"{c:g}" for c in value) + "]"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _kind(key) -> str:
    """The key's type and bounds, as a user reads them: ``integer in [4, 4096]``."""
    if key.choices:
        return "one of " + ", ".join(f'"{c}"' for c in key.choices)
    vector = "[x, y, z]" if key.section == "[[cameras]]" else "[r, g, b]"
    kind = {"vector": vector, "boolean": "true / false"}.get(key.kind, key.kind)
    lo = None if key.lo is None else f"{key.lo:g}"
    hi = None if key.hi is None else f"{key.hi:g}"
    if lo is not None and hi is not None:
        bound = f"in {'(' if key.lo_open else '['}{lo}, {hi}{')' if key.hi_open else ']'}"
    elif lo is not None:
        bound = f"{'>' if key.lo_open else '>='} {lo}"
    elif hi is not None:
        bound = f"{'<' if key.hi_open else '<='} {hi}"
    else:
        return kind
    if key.kind == "vector":
        return f"{kind}, each {bound}"
    return f"{kind} {bound}"


def config_table() -> str:
    """The markdown table of every config key: section, key, type, default, meaning."""
    from pipeline.config import KEYS

    rows = ["| section | key | type | default | meaning |", "|---|---|---|---|---|"]
    for key in KEYS:
        rows.append(
            f"| `{key.section}` | `{key.key}` | {_cell(_kind(key))} | {_cell(_default(key))} | {_cell(key.meaning)} |"
        )
    return "\n".join(rows) + "\n"


# file, marker name, renderer
BLOCKS = (
    ("docs/store-format.md", "store", store_table),
    ("docs/configuration.md", "config", config_table),
)


def _pattern(name: str) -> re.Pattern:
    return re.compile(rf"(<!-- generated:{name} -->\n)(.*?)(<!-- /generated:{name} -->)", re.S)


def block(text: str, name: str) -> str:
    """The text between the ``generated:NAME`` markers of ``text``; ValueError if they are missing."""
    match = _pattern(name).search(text)
    if match is None:
        raise ValueError(f"no <!-- generated:{name} --> ... <!-- /generated:{name} --> block")
    return match.group(2)


def rewrite(text: str, name: str, body: str) -> str:
    """``text`` with its ``generated:NAME`` block replaced by ``body``."""
    block(text, name)
    return _pattern(name).sub(lambda m: m.group(1) + body + m.group(3), text, count=1)


def main(argv=None) -> int:
    """Rewrite every generated block in place; print the files that changed."""
    for rel, name, render in BLOCKS:
        path = ROOT / rel
        text = path.read_text()
        new = rewrite(text, name, render())
        if new != text:
            path.write_text(new)
            print(f"rewrote {rel}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
