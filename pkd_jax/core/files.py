"""Atomic file writes: a temporary file in the same folder, then a rename, so that a killed run
never leaves half a file (cells, results, models and recordings are all written this way); and
the one reader of a JSON file a user names, whose errors name the file."""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write via a temporary file in the same folder and rename, so a killed run never leaves
    half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


def read_json(path: str | Path, what: str = ""):
    """The parsed content of the JSON file ``path``. FileNotFoundError / ValueError in one line
    that names ``what`` (e.g. the option that gave the path) and the file: no such file, or not
    valid JSON (with the parser's message and line)."""
    p = Path(path)
    name = f"{what} {p}".strip()
    if not p.is_file():
        raise FileNotFoundError(f"{name}: no such file")
    try:
        return json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        why = f"{e.msg}, line {e.lineno}" if isinstance(e, json.JSONDecodeError) else str(e)
        raise ValueError(f"{name}: not valid JSON ({why})") from None


__all__ = ["atomic_write_bytes", "atomic_write_text", "read_json"]
