"""Benchmarks of the discrete radiosity pipeline, each run as ``python -m bench.NAME``.

Every bench prints what it measured; with ``--write-docs`` it also writes its
figures into ``docs/benchmarks.md`` (``bench.report``), headed by the date,
the machine, the commit and the exact command.  ``python -m bench.headline``
regenerates the README's table of headline figures.
"""
