"""The command-line vocabulary every kbctrl command shares, written once.

``--config`` is the vessel file, ``--out DIR`` the output folder, ``--plot`` writes the
figures into it, ``--json PATH`` a copy of the summary, ``--fidelity`` the model,
``--quiet`` silences progress and summaries. Output paths are checked before anything
is computed, so a path that cannot be written is one line and exit 2, with nothing
half-written.
"""
from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

from kbctrl.errors import UserError
from kbctrl.model.dynamics import FIDELITIES
from kbctrl.model.params import DEFAULT_CONFIG


def add_config(ap: argparse.ArgumentParser, *aliases: str) -> None:
    """``--config PATH``: the vessel file (default: the shipped knifebot.yaml)."""
    ap.add_argument("--config", *aliases, dest="config", type=Path, default=DEFAULT_CONFIG,
                    help="vessel config (YAML); default: the shipped knifebot.yaml")


def add_fidelity(ap: argparse.ArgumentParser, help_text: str = "model fidelity; default paper") -> None:
    ap.add_argument("--fidelity", choices=FIDELITIES, default="paper", help=help_text)


def add_outputs(ap: argparse.ArgumentParser, plot_dir_alias: bool = False) -> None:
    """``--out DIR``, ``--json PATH``, ``--plot`` and ``--quiet``.

    ``plot_dir_alias``: the command once took ``--plot DIR``; that spelling still works and
    writes the figures into DIR.
    """
    ap.add_argument("--out", type=Path, metavar="DIR",
                    help="output folder (default: a new folder under ./runs/)")
    ap.add_argument("--json", type=Path, metavar="PATH", help="also write the summary JSON here")
    if plot_dir_alias:
        ap.add_argument("--plot", nargs="?", const=True, default=None, metavar="DIR",
                        help="write the figures into the output folder (or into DIR, if given)")
    else:
        ap.add_argument("--plot", action="store_true", help="write the figures into the output folder")
    ap.add_argument("--quiet", action="store_true", help="no progress bar and no printed summary")


def plot_folder(args: argparse.Namespace, name: str) -> Path | None:
    """Where ``--plot`` writes: DIR if given, else the ``--out`` folder, else a new one under ./runs/."""
    if args.plot is None or args.plot is False:
        return None
    if args.plot is not True:
        return Path(args.plot)
    return args.out or default_out(name)


def default_out(name: str) -> Path:
    """A new folder under ./runs/ named by the time and ``name``."""
    base = Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-{name}"
    out, k = base, 1
    while out.exists():
        k += 1
        out = base.with_name(f"{base.name}-{k}")
    return out


def check_writable(path: Path | None, option: str, folder: bool = False) -> None:
    """Raise a one-line :class:`UserError` when ``path`` could not be written.

    Nothing is created: the nearest existing ancestor must be a writable folder, and the
    path itself, if it exists, a folder (``folder``) or a file.
    """
    if path is None:
        return
    p = Path(path)
    if p.exists():
        if folder and not p.is_dir():
            raise UserError(f"{option} {p}: is a file, expected a folder")
        if not folder and p.is_dir():
            raise UserError(f"{option} {p}: is a folder, expected a file path")
        target = p if folder else p.parent
        if not os.access(target, os.W_OK):
            raise UserError(f"{option} {p}: not writable")
        return
    ancestor = p.parent if not folder else p
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise UserError(f"{option} {p}: cannot be created, {ancestor} is a file")
    if not os.access(ancestor, os.W_OK):
        raise UserError(f"{option} {p}: cannot be created, {ancestor} is not writable")


def positive(option: str, value: float) -> float:
    """``value`` if it is a finite number above 0, else a UserError naming ``option``."""
    if not (math.isfinite(value) and value > 0):
        raise UserError(f"{option} must be a positive number, got {value:g}")
    return value
