"""Module and function sizes of the code: the largest modules, functions over 80 lines, functions with > 8 positional arguments.

    python -m bench.sizes [ROOT]

Reads the Python files of pipeline/, workers/, reference/ and bench/ under
ROOT (default: this checkout) with ``ast``; run it on two checkouts to compare.
"""

from __future__ import annotations

import ast
from pathlib import Path

import click

PACKAGES = ("pipeline", "workers", "reference", "bench")
LONG = 80
MANY = 8


def sizes(root: Path) -> tuple[list, list, list]:
    """``(modules, long, many)``: ``[(lines, module)]``, ``[(lines, module:function)]``, ``[(positional args, module:function)]``, largest first."""
    modules, long, many = [], [], []
    for path in sorted(root.glob("**/*.py")):
        rel = path.relative_to(root)
        if rel.parts[0] not in PACKAGES:
            continue
        source = path.read_text()
        modules.append((len(source.splitlines()), str(rel)))
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > LONG:
                    long.append((lines, f"{rel}:{node.name}"))
                positional = len(node.args.posonlyargs) + len(node.args.args)
                if positional > MANY:
                    many.append((positional, f"{rel}:{node.name}"))
    return sorted(modules, reverse=True), sorted(long, reverse=True), sorted(many, reverse=True)


@click.command()
@click.argument("root", required=False, type=click.Path(exists=True, file_okay=False, path_type=Path),
                default=Path(__file__).resolve().parents[1])
def main(root):
    """Print the sizes of the checkout at ROOT."""
    modules, long, many = sizes(root)
    click.echo("largest modules: " + ", ".join(f"{m} {n}" for n, m in modules[:6]))
    click.echo(f"functions over {LONG} lines ({len(long)}): " + ", ".join(f"{m} {n}" for n, m in long))
    click.echo(f"functions with > {MANY} positional args ({len(many)}): " + ", ".join(f"{m} {n}" for n, m in many))


if __name__ == "__main__":
    main()
