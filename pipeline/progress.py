"""Terminal progress for the long stages: a redrawn line on a TTY, a line every few seconds otherwise.

:class:`Progress` counts units of work (shards, chunks, batches) as the
caller finishes them.  :class:`Phases` is for a stage whose work is a few
long calls that report nothing while they run (one numba kernel each): it
names the phase under way and its time, from a thread of its own, so a
phase that runs for minutes still shows it is alive.  Both stay silent for
their first ``delay`` seconds, so a stage that takes less says only its own
summary line.
"""

from __future__ import annotations

import sys
import threading
import time

# seconds between lines when the stream is not a terminal (a log file, submit's log.txt)
LOG_EVERY = 10.0
# seconds between redraws on a terminal
TTY_EVERY = 0.2


def _is_tty(stream):
    return hasattr(stream, "isatty") and stream.isatty()


class Progress:
    """``label [#####.....] done/total unit  elapsed  eta``, updated by :meth:`update` as work finishes."""

    def __init__(self, label: str, total: int, unit: str = "", enabled: bool = True, stream=None, delay: float = 0.0):
        self.label, self.total, self.unit, self.enabled = label, max(int(total), 0), unit, enabled
        self.stream = stream or sys.stderr
        self.done = 0
        self.start = time.perf_counter()
        self.delay = delay
        self._last = 0.0
        self._shown = False
        self._tty = _is_tty(self.stream)

    def update(self, n: int = 1, note: str = ""):
        self.done += n
        now = time.perf_counter()
        if not self.enabled:
            return
        final = self.done >= self.total
        elapsed = now - self.start
        if final and not self._shown and elapsed < self.delay:
            return  # done before the first line was due: the stage's own line says it
        if not final and (elapsed < self.delay or now - self._last < (TTY_EVERY if self._tty else LOG_EVERY / 2)):
            return
        self._last = now
        self._shown = True
        frac = self.done / self.total if self.total else 1.0
        eta = elapsed * (1 - frac) / frac if frac > 0 else float("nan")
        width = 24
        bar = "#" * int(frac * width) + "." * (width - int(frac * width))
        text = f"{self.label:<12} [{bar}] {self.done}/{self.total}{self.unit} {elapsed:6.1f}s eta {eta:5.1f}s {note}"
        if self._tty:
            self.stream.write("\r" + text + ("\n" if final else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


class Phases:
    """``label  k/K phase  elapsed``: the phase under way of a stage, drawn by a thread while the stage runs.

    Use as a context manager; :meth:`phase` names the next phase.  The
    numba kernels release the GIL, and a compiling one lets other threads
    run, so the line keeps its time during either.  On a terminal the line
    is redrawn and cleared at the end (the stage then prints its summary);
    otherwise a line is written every :data:`LOG_EVERY` seconds.  ``total``:
    the phases, or 0 when they are not counted (``detail()`` then gives the
    text after the label, like a sweep's chunks).
    """

    def __init__(self, label: str, total: int = 0, enabled: bool = True, stream=None, delay: float = 2.0,
                 detail=None):
        self.label, self.total, self.enabled, self.delay = label, total, enabled, delay
        self.stream = stream or sys.stderr
        self.detail = detail
        self.k, self.name = 0, ""
        self._tty = _is_tty(self.stream)
        self._stop = threading.Event()
        self._thread = None
        self._drawn = 0

    def phase(self, name: str):
        self.k += 1
        self.name = name

    def text(self, elapsed: float) -> str:
        what = self.detail() if self.detail is not None else (
            f"{self.k}/{self.total} {self.name}" if self.total else self.name)
        return f"{self.label:<12} {what}  {elapsed:.0f}s"

    def __enter__(self):
        self.start = time.perf_counter()
        if self.enabled:
            self._thread = threading.Thread(target=self._run, name=f"progress-{self.label}", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc):
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            if self._tty and self._drawn:
                self.stream.write("\r" + " " * self._drawn + "\r")
                self.stream.flush()
        return False

    def _run(self):
        if self._stop.wait(self.delay):
            return
        every = 0.5 if self._tty else LOG_EVERY
        while True:
            text = self.text(time.perf_counter() - self.start)
            if self._tty:
                self.stream.write("\r" + text.ljust(self._drawn))
                self._drawn = max(self._drawn, len(text))
            else:
                self.stream.write(text + "\n")
            self.stream.flush()
            if self._stop.wait(every):
                return


def say(message: str, enabled: bool = True):
    if enabled:
        print(message, flush=True)
