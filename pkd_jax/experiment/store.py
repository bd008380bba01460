"""Where results go: atomic writes, the resumable store of finished cells, progress lines and
the provenance every ``results.json`` carries. No numerics; no other pkd_jax module needed."""
from __future__ import annotations

import csv
import io
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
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


def atomic_write_json(path: str | Path, obj) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=1, sort_keys=False) + "\n")


def atomic_write_csv(path: str | Path, rows, comment: str | None = None) -> Path:
    """Rows (a header first) as CSV; ``comment`` becomes a first line ``# ...`` (for example
    the commit that produced the numbers)."""
    buf = io.StringIO()
    if comment:
        buf.write(f"# {comment}\n")
    csv.writer(buf).writerows(rows)
    return atomic_write_text(path, buf.getvalue())


def write_table(out: str | Path, lines) -> str:
    """Join, save as ``out/table.txt`` (atomically) and print a sweep's summary table."""
    text = "\n".join(lines)
    atomic_write_text(Path(out) / "table.txt", text + "\n")
    print(text)
    return text


def progress(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


class CellStore:
    """Finished cells of a sweep, one JSON file each under ``out/cells/``; resuming skips them.

    A cell's key names its configuration; if the stored configuration differs from the one
    asked for (other flags), the cell is recomputed rather than silently reused. A file that
    cannot be read back (a killed write from an older version, a disk error) is reported and
    recomputed, never trusted.
    """

    def __init__(self, out: str | Path):
        self.dir = Path(out) / "cells"
        self.dir.mkdir(parents=True, exist_ok=True)

    def path(self, key: str) -> Path:
        return self.dir / (key.replace("/", "_") + ".json")

    def get(self, key: str, config: dict | None = None):
        p = self.path(key)
        if not p.exists():
            return None
        try:
            d = json.loads(p.read_text())
            if not isinstance(d, dict):
                raise ValueError("not a JSON object")
        except (ValueError, UnicodeDecodeError) as e:
            progress(f"warning: cell file {p} is corrupt ({type(e).__name__}: {e}); recomputing it")
            return None
        if config is not None and d.get("config") != json.loads(json.dumps(config)):
            return None
        return d

    def put(self, key: str, value: dict, config: dict | None = None) -> None:
        atomic_write_json(self.path(key), {"config": config, **value})


def run_cells(store: CellStore, cells: Iterable[tuple[str, dict]], compute: Callable[[str], dict],
              describe: Callable[[str], str] | None = None) -> dict:
    """The resumable loop of every sweep: for each ``(key, config)``, the stored cell if it was
    finished with that configuration, else ``compute(key)`` stored under ``config``. Returns
    ``{key: cell}`` (each cell as read back from its file, so a fresh and a resumed run see the
    same numbers). Every computed cell records its :func:`provenance` (a resumed cell keeps
    the one of the run that computed it)."""
    cells = list(cells)
    out, prov = {}, None
    for i, (key, config) in enumerate(cells):
        cell = store.get(key, config)
        tag = f"[{i + 1}/{len(cells)}] {key}"
        if cell is None:
            progress(f"{tag}: {describe(key) if describe else 'computing'}")
            value = compute(key)
            prov = prov or provenance()
            store.put(key, {**value, "provenance": prov}, config)
            cell = store.get(key, config)
            if cell is None:
                raise RuntimeError(f"cell {key}: written to {store.path(key)} but cannot be read back")
        else:
            progress(f"{tag}: finished earlier, reusing {store.path(key)}")
        out[key] = cell
    return out


def _git(*args: str) -> str | None:
    try:
        r = subprocess.run(["git", *args], cwd=Path(__file__).resolve().parent, capture_output=True,
                           text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def provenance(argv: list[str] | None = None) -> dict:
    """What produced a result: git commit (``$PKD_JAX_COMMIT`` for a tree without git) and whether
    the tree was dirty, the command line,
    Python / JAX / jaxlib / numpy / scipy / mujoco / mujoco-mjx versions, the device(s).
    Imports JAX lazily (this module stays free of numerics)."""
    import jax
    import jaxlib
    import numpy
    import scipy
    from importlib import metadata

    def version(dist):
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            return None

    status = _git("status", "--porcelain", "--untracked-files=no")
    commit = _git("rev-parse", "HEAD")
    if commit is None:  # an exported tree (git archive) run where git is absent: its stated commit
        commit = os.environ.get("PKD_JAX_COMMIT") or None
    return {"commit": commit, "dirty": None if status is None else bool(status),
            "command": " ".join([Path(sys.argv[0]).name if sys.argv and sys.argv[0] else "python",
                                 *(sys.argv[1:] if argv is None else argv)]),
            "python": platform.python_version(), "jax": jax.__version__, "jaxlib": jaxlib.__version__,
            "numpy": numpy.__version__, "scipy": scipy.__version__, "mujoco": version("mujoco"),
            "mujoco_mjx": version("mujoco-mjx"), "platform": platform.platform(),
            "device": str(jax.devices()[0]), "device_count": jax.device_count(),
            "backend": jax.default_backend(), "time": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def commit_comment(prov: dict) -> str:
    """One line for a CSV header: ``commit <sha>[ (dirty)], <command>``."""
    sha = prov.get("commit") or "unknown"
    return f"commit {sha}{' (dirty)' if prov.get('dirty') else ''}; {prov.get('command', '')}"
