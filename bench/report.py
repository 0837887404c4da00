"""Figures into the docs: each bench writes what it measured into ``docs/benchmarks.md``.

A bench's figures live between ``<!-- bench:NAME -->`` and ``<!-- /bench:NAME -->``
in ``docs/benchmarks.md``; :func:`write_docs` replaces that block (or appends
it), headed by the date (UTC), the machine (platform, CPU model, cores, RAM),
the git commit (``+dirty`` when the tree differs from it) and the exact command,
so that every figure on the page says where it comes from and how to measure
it again.  Nobody edits these blocks by hand.

    from bench.report import command_line, write_docs
    write_docs("scale", markdown_tables, command_line())
"""

from __future__ import annotations

import datetime
import os
import platform
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
DOCS_PAGE = ROOT / "docs" / "benchmarks.md"
PAGE_TITLE = "# Benchmarks\n\nWritten by the benches (`python -m bench.NAME --write-docs`), not by hand.\n"
# Files the writers themselves rewrite: a change to them is not a change of the
# measured code, so it does not make the commit "+dirty".
WRITTEN_BY_BENCHES = ("docs/benchmarks.md", "README.md", "docs/seams.md", "docs/elements.md")


@dataclass(frozen=True)
class Provenance:
    """Where and how figures were measured (all human-readable strings)."""

    date: str  # "2026-01-31 14:05 UTC"
    machine: str  # platform; CPU model; cores; RAM
    commit: str  # short hash, "+dirty" if the work tree differs
    command: str  # the exact command line

    def markdown(self) -> str:
        """Two paragraphs: date, machine and commit; the command."""
        return f"Measured {self.date} on {self.machine}; commit `{self.commit}`.\n\nCommand: `{self.command}`"


def cpu_model() -> str:
    """The CPU's model name from ``/proc/cpuinfo``, else what ``platform`` knows."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def machine() -> str:
    """``platform; CPU model; cores; RAM`` of this machine, on one line."""
    logical = os.cpu_count() or 1
    usable = usable_cores()
    cores = f"{logical} logical cores" + (f" ({usable} usable)" if usable != logical else "")
    ram = psutil.virtual_memory().total / 2**30
    return f"{platform.platform()}; {cpu_model()}; {cores}; {ram:.1f} GiB RAM"


def _git(*args, root: Path = ROOT) -> str:
    try:
        proc = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return ""
    return proc.stdout.strip() if proc.returncode == 0 else ""


def git_commit(root: Path = ROOT) -> str:
    """``git rev-parse --short HEAD``, plus ``+dirty`` if the tree differs (files of :data:`WRITTEN_BY_BENCHES` aside)."""
    head = _git("rev-parse", "--short", "HEAD", root=root)
    if not head:
        return "unknown"
    excluded = [f":(exclude){p}" for p in WRITTEN_BY_BENCHES]
    dirty = _git("status", "--porcelain", "--", ".", *excluded, root=root)
    return head + ("+dirty" if dirty else "")


def command_line(argv: list[str] | None = None) -> str:
    """The command that ran this bench, as ``python -m bench.NAME ARGS`` (shell-quoted)."""
    argv = sys.argv if argv is None else argv
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    if spec is not None and spec.name:
        head = f"python -m {spec.name}"
    else:
        head = f"python {shlex.quote(argv[0])}" if argv else "python"
    return " ".join([head] + [shlex.quote(a) for a in argv[1:]])


def provenance(command: str) -> Provenance:
    now = datetime.datetime.now(datetime.timezone.utc)
    return Provenance(now.strftime("%Y-%m-%d %H:%M UTC"), machine(), git_commit(), command)


def fenced(text: str) -> str:
    """Plain-text output (aligned columns) as a markdown code block."""
    return "```text\n" + text.rstrip("\n") + "\n```"


def replace_block(text: str, begin: str, end: str, block: str) -> str:
    """``text`` with everything from ``begin`` to ``end`` (markers included) replaced by ``block``.

    ``block`` must start with ``begin`` and end with ``end``.  Without the
    markers in ``text`` the block is appended at its end.
    """
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.DOTALL)
    if len(pattern.findall(text)) > 1:
        raise ValueError(f"{begin} ... {end} occurs more than once")
    if pattern.search(text):
        return pattern.sub(lambda _: block, text, count=1)
    if begin in text or end in text:
        raise ValueError(f"only one of {begin!r} and {end!r} is present: not overwriting")
    return text.rstrip("\n") + ("\n\n" if text.strip() else "") + block + "\n"


def write_block(path: Path, begin: str, end: str, content: str, new_file: str = "") -> Path:
    """Write ``content`` between the markers ``begin`` and ``end`` of ``path`` (``new_file`` heads a new file)."""
    path = Path(path)
    text = path.read_text() if path.is_file() else new_file
    block = f"{begin}\n{content.strip(chr(10))}\n{end}"
    updated = replace_block(text, begin, end, block)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(updated)
    tmp.replace(path)
    return path


def bench_markers(name: str) -> tuple[str, str]:
    return f"<!-- bench:{name} -->", f"<!-- /bench:{name} -->"


def write_docs(name: str, body: str, command: str, page: Path = DOCS_PAGE, title: str | None = None,
               prov: Provenance | None = None) -> Path:
    """Write/replace the block of bench ``name`` in ``page``: a heading, provenance, ``body`` (markdown).

    Parameters
    ----------
    name : str
        The bench, as in ``python -m bench.NAME``; names the markers.
    body : str
        Markdown: tables of what the bench measured.
    command : str
        The exact command line (:func:`command_line`).
    page : Path
        The docs page, ``docs/benchmarks.md`` unless told.
    title : str, optional
        Heading of the block (default ``bench.NAME``).
    prov : Provenance, optional
        Taken when the measurement started (default: now, for ``command``).
    """
    begin, end = bench_markers(name)
    heading = f"## {title or f'`bench.{name}`'}"
    prov = prov or provenance(command)
    content = f"{heading}\n\n{prov.markdown()}\n\n{body.strip()}\n"
    path = write_block(page, begin, end, content, new_file=PAGE_TITLE)
    print(f"wrote the {name} block of {path}", flush=True)
    return path


class Transcript:
    """Print lines as a bench goes and keep them for :func:`write_docs`."""

    def __init__(self):
        self.lines: list[str] = []

    def __call__(self, text: str = "") -> None:
        print(text, flush=True)
        self.lines.append(str(text))

    def text(self) -> str:
        return "\n".join(self.lines)


def demote_headings(markdown: str, levels: int = 1) -> str:
    """Every ATX heading of ``markdown`` ``levels`` deeper (a bench's sections under its block's heading)."""
    return re.sub(r"^(#{1,5}) ", lambda m: "#" * (len(m[1]) + levels) + " ", markdown, flags=re.MULTILINE)
