"""Errors a user can cause, and how the command-line modules report them."""
from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Callable


class UserError(ValueError):
    """A mistake in what the user asked for: a file, a value or an option.

    Its message is one line that says what is wrong and where. Command-line
    modules print it on stderr and exit with status 2.
    """


class ConfigError(UserError):
    """A configuration, course or spec file that cannot be used as written."""


def _one_line_warning(message, category, filename, lineno, line=None) -> str:
    return f"warning: {' '.join(str(message).split())}\n"


def run_cli(main: Callable[[list[str] | None], int], argv: list[str] | None = None) -> None:
    """Run a ``main(argv) -> status`` and turn a :class:`UserError` into exit status 2; warnings
    (a setting the run had to adapt) are printed as one line each, ``warning: ...``."""
    warnings.formatwarning = _one_line_warning
    try:
        status = main(argv)
    except UserError as exc:
        msg = " ".join(str(exc).split())
        print(f"error: {msg}", file=sys.stderr)
        sys.exit(2)
    sys.exit(status or 0)


class ArgumentParser(argparse.ArgumentParser):
    """argparse whose mistakes (unknown option, missing value) are one-line UserErrors, exit 2."""

    def error(self, message):
        raise UserError(f"{self.prog}: {message}")
