"""Reading a user's text files with one-line errors; writing result files whole or not at all."""
from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


def read_user_text(path: str | Path, expected: str, error: type[Exception] | None = None) -> str:
    """The UTF-8 text of a user's file, or one-line ``error`` (default UserError) that says why not.

    ``expected`` names what the file should be ("a YAML file", "a CSV log"), for the message.
    """
    from kbctrl.errors import UserError
    err = error or UserError
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except IsADirectoryError:
        raise err(f"{path}: is a folder, expected {expected}") from None
    except OSError as exc:
        raise err(f"{path}: cannot read file ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise err(f"{path}: not UTF-8 text (byte {exc.start}): expected {expected}") from None


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        # mkstemp makes the file private (0600); results are ordinary files.
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def jsonable(obj: Any) -> Any:
    """Numbers, lists and mappings that ``json`` writes; NaN and inf become null."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        x = float(obj)
        return x if math.isfinite(x) else None
    return obj


def write_json(path: str | Path, data: Any) -> Path:
    return atomic_write_text(path, json.dumps(jsonable(data), indent=2) + "\n")


def write_csv(path: str | Path, columns: dict[str, np.ndarray]) -> Path:
    """Columns of equal length, named in the header (names carry their units)."""
    names = list(columns)
    table = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    lines = [",".join(names)]
    lines += [",".join(f"{x:.10g}" for x in row) for row in table]
    return atomic_write_text(path, "\n".join(lines) + "\n")
