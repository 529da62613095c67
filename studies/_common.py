"""Where the studies write: studies/out/<name>/ (git-ignored)."""
from pathlib import Path

OUT = Path(__file__).resolve().parent / "out"


def out_dir(name: str) -> Path:
    path = OUT / name
    path.mkdir(parents=True, exist_ok=True)
    return path
