"""Where the shipped configurations are, and how a path on the command line is resolved.

The files of ``configs/`` in the repository are package data (``kbctrl.configs``), so an
installed wheel finds them from any folder. A user's path is taken as written when it
exists (relative to the current folder); otherwise a path that names a shipped file, as
``configs/paths/square.yaml``, ``paths/square.yaml`` or just ``square`` for a course, is
the shipped one. Outputs go under the current folder, never into the installation.
"""
from __future__ import annotations

from importlib.resources import files
from pathlib import Path

_KINDS = {"course": "paths", "campaign": "campaigns"}


def shipped_dir() -> Path:
    """The folder of the shipped configurations."""
    return Path(str(files("kbctrl.configs")))


def shipped(relative: str) -> Path:
    """A shipped file, e.g. ``shipped("knifebot.yaml")`` or ``shipped("paths/square.yaml")``."""
    return shipped_dir() / relative


def shipped_names(kind: str) -> list[str]:
    """The names of the shipped courses (``kind="course"``) or campaign specs (``"campaign"``), sorted."""
    return sorted(f.stem for f in (shipped_dir() / _KINDS[kind]).glob("*.yaml"))


def resolve_named(path: str | Path, kind: str) -> Path:
    """:func:`resolve` for a file of ``kind`` ("course" or "campaign"); a bare name that is neither a
    file here nor a shipped one is refused with the shipped names (ConfigError)."""
    given = Path(path)
    found = resolve(given, kind)
    if not found.exists() and len(given.parts) == 1 and given.suffix in ("", ".yaml", ".yml"):
        from kbctrl.errors import ConfigError
        raise ConfigError(f"{given}: no such {kind} file, nor a shipped {kind} "
                          f"(the shipped ones: {', '.join(shipped_names(kind))})")
    return found


def resolve(path: str | Path, kind: str | None = None) -> Path:
    """``path`` if it exists, else the shipped file it names, else ``path`` unchanged.

    ``kind`` ("course" or "campaign") also lets a bare name (``square``) name a shipped
    course or spec. A path that names nothing comes back unchanged, so the caller's
    reading reports it as missing, with the user's own spelling.
    """
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    parts = p.parts[1:] if p.parts and p.parts[0] == "configs" else p.parts
    candidates = [shipped_dir().joinpath(*parts)] if parts else []
    if kind in _KINDS and len(p.parts) == 1:
        name = p.name if p.suffix else p.name + ".yaml"
        candidates.append(shipped_dir() / _KINDS[kind] / name)
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    return p
