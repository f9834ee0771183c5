"""The ``bridgenav`` command line.

Exit codes: 0 success, 1 invalid input, 2 usage error (click), 3 infeasible.
Results go to stdout or files; logs go to stderr. Commands that start processes import the
services lazily so ``import bridgenav`` stays transport-free.
"""

from __future__ import annotations

import functools
import logging
import sys
from collections.abc import Callable
from typing import Any, TypeVar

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


def main() -> None:
    logging.basicConfig(
        level=logging.INFO, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s"
    )
    app()
