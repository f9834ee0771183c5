"""The ``bridgenav`` command line.

Exit codes: 0 success, 1 invalid input, 2 usage error (click), 3 infeasible.
Results go to stdout or files; logs go to stderr. Commands that start processes import the
services lazily so ``import bridgenav`` stays transport-free.
"""

from __future__ import annotations

import functools
import json
import logging
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from bridgenav.errors import InfeasibleError, InvalidInputError

app = typer.Typer(no_args_is_help=True, add_completion=False, help=__doc__)
log = logging.getLogger("bridgenav.cli")

F = TypeVar("F", bound=Callable[..., Any])


def _exit_codes(fn: F) -> F:
    """Map bridgenav errors to the documented exit codes with a one-line message."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except InvalidInputError as err:
            typer.echo(f"error: {err}", err=True)
            raise typer.Exit(1) from err
        except InfeasibleError as err:
            typer.echo(f"infeasible: {err}", err=True)
            raise typer.Exit(3) from err

    return wrapper  # type: ignore[return-value]


@app.command()
@_exit_codes
def route(
    structure: Annotated[
        Path, typer.Argument(help="perception JSON (its 'graph' object) or a bare graph JSON")
    ],
    start: Annotated[int, typer.Option(help="vertex id where the walk begins")],
    end: Annotated[int, typer.Option(help="vertex id where the walk ends")],
    method: Annotated[str, typer.Option(help="exact | paper (Bui & La Algorithm 3)")] = "exact",
    json_out: Annotated[
        Path | None, typer.Option("--json", help="write the route JSON here")
    ] = None,
) -> None:
    """Write the shortest walk over every bar of the graph from START to END."""
    from bridgenav.postman import inspection_route
    from bridgenav.structure_graph import StructureGraph

    try:
        data = json.loads(structure.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InvalidInputError(f"cannot read graph JSON {structure}: {err}") from err
    if not isinstance(data, dict):
        raise InvalidInputError(f"{structure}: expected a JSON object with a graph")
    graph = StructureGraph.from_dict(data.get("graph", data))
    result = inspection_route(graph, start, end, method=method)  # type: ignore[arg-type]
    if json_out is None:
        typer.echo(
            f"{result.method} route {start} -> {end}: {len(result.edge_walk)} edges, "
            f"{result.length_m:.3f} m ({result.deadhead_m:.3f} m deadhead, "
            f"backend {result.backend})"
        )
    else:
        try:
            json_out.write_text(json.dumps(result.to_dict(), indent=2) + "\n")
        except OSError as err:
            raise InvalidInputError(f"cannot write route JSON {json_out}: {err}") from err


def main() -> None:
    logging.basicConfig(
        level=logging.INFO, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s"
    )
    app()
