"""Where results go: atomic writes, the resumable store of finished cells (which knows the
configuration, the input digests and the side files each cell was computed from) and the
provenance every ``results.json`` carries. No numerics; the pkd_jax modules it needs are
:mod:`pkd_jax.experiment.digests` (re-exported here) and :mod:`pkd_jax.experiment.progress`,
which have none either."""
from __future__ import annotations

import csv
import io
import json
import os
import platform
import subprocess
import sys
import time
import zipfile
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

import numpy as np

from pkd_jax.core.files import atomic_write_bytes, atomic_write_text  # noqa: F401  (re-exported)
from pkd_jax.core.train import OBJECTIVES
from pkd_jax.experiment.digests import array_digest, file_digest, files_digest, json_digest, splits_digest  # noqa: F401
from pkd_jax.experiment.progress import progress

_MISSING = object()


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


def _checked_inputs(inputs, who: str) -> dict[str, str]:
    """``inputs`` as a plain dict name -> digest ({} for None); ``ValueError`` for anything else."""
    if inputs is None:
        return {}
    if not isinstance(inputs, Mapping):
        raise ValueError(f"{who}: inputs must be a dict name -> digest string, got {type(inputs).__name__}")
    for name, digest in inputs.items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"{who}: input names must be non-empty strings, got {name!r}")
        if not isinstance(digest, str) or not digest:
            raise ValueError(f"{who}: input {name!r}: the digest must be a non-empty string "
                             f"(see pkd_jax.experiment.digests), got {digest!r}")
    return dict(inputs)


def _config_change(stored, wanted) -> str:
    if isinstance(stored, dict) and isinstance(wanted, dict):
        names = sorted(k for k in set(stored) | set(wanted) if stored.get(k, _MISSING) != wanted.get(k, _MISSING))
        if names:
            return f"configuration changed: {', '.join(names[:8])}{', ...' if len(names) > 8 else ''}"
    return "configuration changed"


def _inputs_change(cell: dict, current: dict[str, str]) -> str | None:
    """Why the inputs ``cell`` records differ from ``current``, None when they are equal."""
    if "inputs" not in cell:
        if not current:
            return None
        return f"inputs not recorded (a cell from before inputs were kept), now {', '.join(sorted(current))}"
    stored = cell["inputs"]
    if not isinstance(stored, dict):
        return "inputs unreadable in the cell file"
    changed = []
    for name in sorted(set(stored) | set(current)):
        if name not in current:
            changed.append(f"{name} (no longer given)")
        elif name not in stored:
            changed.append(f"{name} (not recorded)")
        elif stored[name] != current[name]:
            changed.append(name)
    return f"inputs changed: {', '.join(changed)}" if changed else None


# ------------------------------------------------------------------- a cell's members file
def members_path(out: str | Path, key: str) -> Path:
    """Where a cell keeps what its JSON cannot (members' parameters, predictions):
    ``out/members/<key>.npz``."""
    return Path(out) / "members" / f"{key}.npz"


def write_members(path: str | Path, arrays: Mapping[str, object]) -> str:
    """Write named arrays as one .npz atomically; returns their digest (in order), which a cell
    records so that a changed or damaged file is recomputed, never trusted."""
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())
    return array_digest(*arrays.values())


def read_members(path: str | Path, prefix: str = "", digest: str | None = None) -> dict | None:
    """{name less ``prefix``: array} of the entries of a members file whose name starts with
    ``prefix``; None where the file is missing or unreadable, or (with ``digest``) holds other
    arrays than the ones written (:func:`write_members`)."""
    p = Path(path)
    if not p.is_file():
        return None
    try:
        with np.load(p) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None
    if digest is not None and array_digest(*arrays.values()) != digest:
        return None
    return {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}


def side_files(out: str | Path, paths: Iterable[str | Path]) -> dict[str, str]:
    """{path relative to ``out``: :func:`file_digest`} of files written beside a cell (its
    ``side_files``, checked by :meth:`CellStore.side_files_change`); ValueError for a path
    outside ``out``."""
    root = Path(out).resolve()
    rec = {}
    for p in paths:
        try:
            rel = Path(p).resolve().relative_to(root)
        except ValueError:
            raise ValueError(f"side_files: {p} is not under the cell store's folder {out}") from None
        rec[rel.as_posix()] = file_digest(p)
    return rec


RENAMED = {"method": "objective"}
"""Keys of a TrainConfig record that were written under another name: a stored cell's
``cfg`` with ``"method": "lfs"`` is the same cell as one with ``"objective": "lfs"``."""


def current_names(config):
    """A stored cell configuration with its TrainConfig records under today's field names
    (:data:`RENAMED`; a record is a dict whose renamed key holds an objective name of
    :data:`pkd_jax.core.train.OBJECTIVES`), so that renaming a field keeps stored cells."""
    if isinstance(config, list):
        return [current_names(x) for x in config]
    if not isinstance(config, dict):
        return config
    out = {}
    for k, v in config.items():
        new = RENAMED.get(k)
        if new is not None and v in OBJECTIVES and new not in config:
            out[new] = v
        else:
            out[k] = current_names(v)
    return out


class CellStore:
    """Finished cells of a sweep, one JSON file each under ``out/cells/``; resuming skips them.

    A cell's key names it; a stored cell is reused only where it was computed from the same
    configuration and the same inputs. ``inputs`` (name -> digest, see
    :mod:`pkd_jax.experiment.digests`) are the digests of everything the study reads besides its
    configuration: the recorded files a split came from, the simulated arm's model. Every cell
    written records them, and a cell recorded with other inputs (or none, while the store has
    some) is recomputed rather than silently mixed with cells of other data. A store without
    inputs reuses cells that record none, so cells written before inputs were kept stay valid.
    A file that cannot be read back (a killed write, a disk error) is reported and recomputed,
    never trusted. The store also owns the files a cell keeps beside it (:meth:`side_files_change`):
    a cell that records ``members_digest`` (the digest :func:`write_members` returned for its
    :func:`members_path`) or ``side_files`` ({path relative to ``out``: :func:`file_digest`},
    :func:`side_files`) is stale when such a file is missing or differs from the one recorded.

    Cell file: ``{"config": <configuration>, "inputs": {name: digest}, **<value>}``, where the
    value computed by :func:`run_cells` ends with ``"provenance"`` (commit, dirty files, versions,
    environment of the run that computed it).
    """

    def __init__(self, out: str | Path, inputs: Mapping[str, str] | None = None):
        self.inputs = _checked_inputs(inputs, "CellStore")
        self.out = Path(out)
        self.dir = self.out / "cells"
        self.dir.mkdir(parents=True, exist_ok=True)

    def path(self, key: str) -> Path:
        return self.dir / (key.replace("/", "_") + ".json")

    def read(self, key: str) -> dict | None:
        """The stored cell as written, unchecked; None when there is none or it cannot be read
        (reported)."""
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
        if isinstance(d.get("config"), dict):
            d["config"] = current_names(d["config"])
        return d

    def lookup(self, key: str, config: dict | None = None) -> tuple[dict | None, str | None]:
        """``(cell, None)`` when the stored cell can be reused: its configuration equals
        ``config`` (not checked when ``config`` is None) and its inputs equal the store's;
        otherwise ``(None, why)``, ``why`` being None when no cell is stored."""
        if not self.path(key).exists():
            return None, None
        d = self.read(key)
        if d is None:
            return None, "the cell file could not be read"
        reasons = []
        if config is not None:
            wanted = json.loads(json.dumps(config))
            if d.get("config") != wanted:
                reasons.append(_config_change(d.get("config"), wanted))
        for why in (_inputs_change(d, self.inputs), self.side_files_change(key, d)):
            if why:
                reasons.append(why)
        return (None, "; ".join(reasons)) if reasons else (d, None)

    def side_files_change(self, key: str, cell: dict) -> str | None:
        """Why the files kept beside ``cell`` no longer back it, None when they do (or it keeps
        none): its members file (``members_digest``, checked by :func:`read_members`) and its
        ``side_files`` ({path relative to the store's folder: :func:`file_digest`})."""
        digest = cell.get("members_digest")
        if digest is not None:
            p = members_path(self.out, key)
            if not p.is_file():
                return f"its members file {p} is missing"
            if read_members(p, digest=digest) is None:
                return f"its members file {p} is unreadable or holds other arrays than the cell recorded"
        files = cell.get("side_files")
        if files is None:
            return None
        if not isinstance(files, dict):
            return "side_files unreadable in the cell file"
        for rel, want in files.items():
            p = self.out / rel
            if not p.is_file():
                return f"its side file {p} is missing"
            if file_digest(p) != want:
                return f"its side file {p} differs from the one the cell recorded"
        return None

    def get(self, key: str, config: dict | None = None):
        """The stored cell if it can be reused (:meth:`lookup`), else None."""
        return self.lookup(key, config)[0]

    def put(self, key: str, value: dict, config: dict | None = None) -> None:
        """Store ``value`` as the cell ``key`` computed under ``config`` from the store's inputs."""
        reserved = sorted({"config", "inputs"} & set(value))
        if reserved:
            raise ValueError(f"cell {key}: the value may not hold {', '.join(reserved)} (the store writes those fields)")
        atomic_write_json(self.path(key), {"config": config, "inputs": self.inputs, **value})


def _short(commit: str) -> str:
    return commit[:12]


def _reuse_notes(cell: dict, now: Callable[[], tuple[str | None, dict]]) -> list[str]:
    """What differs between the run that computed a reused cell and this one without forcing a
    recompute: the commit (code changes that leave the numbers alone are common) and the
    recorded environment (``XLA_FLAGS`` and the like)."""
    prov = cell.get("provenance")
    if not isinstance(prov, dict):
        return []
    commit, env = now()
    notes = []
    if prov.get("commit") and commit and prov["commit"] != commit:
        notes.append(f"computed at commit {_short(prov['commit'])}, now {_short(commit)}")
    if isinstance(prov.get("env"), dict):
        for name in sorted(set(prov["env"]) | set(env)):
            was, is_ = prov["env"].get(name), env.get(name)
            if was != is_:
                notes.append(f"computed with {name}={'unset' if was is None else repr(was)}, "
                             f"now {'unset' if is_ is None else repr(is_)}")
    return notes


def run_cells(store: CellStore, cells: Iterable[tuple[str, dict]], compute: Callable[[str], dict],
              describe: Callable[[str], str] | None = None, *, recompute: bool = False,
              prov: dict | None = None) -> dict:
    """The resumable loop of every sweep: for each ``(key, config)``, the stored cell if it was
    finished with that configuration and the store's inputs (:meth:`CellStore.lookup`), else
    ``compute(key)`` stored under ``config``. ``recompute=True`` computes every cell afresh.
    Returns ``{key: cell}`` (each cell as read back from its file, so a fresh and a resumed run
    see the same numbers). Every computed cell records its :func:`provenance` (a reused cell
    keeps the one of the run that computed it).

    Each cell's progress line says why it is computed (no cell yet, its file unreadable, the
    configuration or which inputs changed, ``recompute``) or, when reused, what differs without
    forcing a recompute (another commit, other ``XLA_FLAGS``); :func:`cell_commits` summarises
    the commits for ``results.json``.

    ``prov``: the provenance every computed cell records; by default taken once, before the
    first cell is computed (a process runs the code it loaded, whatever is committed while it
    runs; a caller that loops over ``run_cells`` passes the provenance of its start)."""
    cells = list(cells)
    out, here = {}, None

    def now():
        nonlocal here
        if here is None:
            here = (_commit(), _env())
        return here

    for i, (key, config) in enumerate(cells):
        tag = f"[{i + 1}/{len(cells)}] {key}"
        cell, why = (None, "recompute asked for every cell") if recompute else store.lookup(key, config)
        if cell is None:
            what = describe(key) if describe else "computing"
            progress(f"{tag}: {why}; {what}" if why else f"{tag}: {what}")
            prov = prov or provenance()
            value = compute(key)
            store.put(key, {**value, "provenance": prov}, config)
            cell = store.get(key, config)
            if cell is None:
                raise RuntimeError(f"cell {key}: written to {store.path(key)} but cannot be read back")
        else:
            notes = _reuse_notes(cell, now)
            progress(f"{tag}: finished earlier, reusing {store.path(key)}" + (f" ({'; '.join(notes)})" if notes else ""))
        out[key] = cell
    summary = cell_commits(out)
    if summary["mixed"]:
        progress(summary["text"])
    return out


def cell_commits(cells: Mapping[str, dict]) -> dict:
    """Which commits computed the cells of a result (``{key: cell}`` as :func:`run_cells` returns
    it), for ``results.json`` under ``"cell_commits"``: ``by_commit`` ({commit: [keys]},
    ``"unknown"`` for a cell without a recorded commit), ``mixed`` (more than one commit),
    ``dirty`` (keys computed on a tree with uncommitted changes) and a one-line ``text``."""
    by_commit: dict[str, list[str]] = {}
    dirty = []
    for key, cell in cells.items():
        prov = cell.get("provenance") if isinstance(cell, dict) else None
        prov = prov if isinstance(prov, dict) else {}
        by_commit.setdefault(prov.get("commit") or "unknown", []).append(key)
        if prov.get("dirty"):
            dirty.append(key)
    n = len(cells)
    if not by_commit:
        text = "no cells"
    elif len(by_commit) == 1:
        text = f"all {n} cells computed at commit {_short(next(iter(by_commit)))}"
    else:
        def keys(ks):
            return ", ".join(ks[:3]) + (f", ... ({len(ks)} cells)" if len(ks) > 3 else "")
        text = (f"the {n} cells were computed at {len(by_commit)} commits: "
                + "; ".join(f"{_short(c)}: {keys(ks)}" for c, ks in by_commit.items()))
    if dirty:
        text += f"; {len(dirty)} of them with uncommitted changes"
    return {"by_commit": by_commit, "mixed": len(by_commit) > 1, "dirty": dirty, "text": text}


# The folder git runs in to describe the code: this package's checkout.
GIT_CWD = Path(__file__).resolve().parent
# Environment variables that change what XLA compiles or computes; recorded in provenance.
ENV_VARS = ("XLA_FLAGS", "JAX_ENABLE_X64", "JAX_PLATFORMS", "JAX_DEFAULT_MATMUL_PRECISION")
_MAX_DIRTY_FILES = 20


def _git(*args: str, cwd: str | Path | None = None, strip: bool = True) -> str | None:
    try:
        r = subprocess.run(["git", *args], cwd=GIT_CWD if cwd is None else cwd, capture_output=True,
                           text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    if r.returncode != 0:
        return None
    return r.stdout.strip() if strip else r.stdout


def _commit(cwd: str | Path | None = None) -> str | None:
    """The checked-out commit (``$PKD_JAX_COMMIT`` for an exported tree where git is absent)."""
    commit = _git("rev-parse", "HEAD", cwd=cwd)
    if commit is None:
        commit = os.environ.get("PKD_JAX_COMMIT") or None
    return commit


def _env() -> dict[str, str]:
    return {k: os.environ[k] for k in ENV_VARS if k in os.environ}


def git_state(cwd: str | Path | None = None) -> dict:
    """The code's state: ``commit`` and whether the tree is ``dirty``, counting modified,
    staged, deleted and untracked files (what ``.gitignore`` ignores does not count);
    ``dirty_files`` names at most 20 of them (an untracked folder as one name), ``dirty_count``
    counts all. ``dirty`` is None where git cannot tell (no git, not a checkout)."""
    status = _git("status", "--porcelain", "-z", "--untracked-files=normal", cwd=cwd, strip=False)
    names = []
    if status is not None:
        entries = iter(status.split("\0"))
        for entry in entries:
            if not entry:
                continue
            names.append(entry[3:])
            if entry[0] in "RC":   # a rename or copy: its source follows
                next(entries, None)
    return {"commit": _commit(cwd), "dirty": None if status is None else bool(names),
            "dirty_files": names[:_MAX_DIRTY_FILES], "dirty_count": len(names)}


def provenance(argv: list[str] | None = None, inputs: Mapping[str, str] | None = None) -> dict:
    """What produced a result: the code (:func:`git_state`: commit, ``$PKD_JAX_COMMIT`` for a
    tree without git, whether it was dirty and which files), the command line, the digests of
    the study's ``inputs`` when given (as :class:`CellStore` takes them), the environment
    variables that change XLA's numbers (``XLA_FLAGS``, ``JAX_ENABLE_X64``, ``JAX_PLATFORMS``,
    ``JAX_DEFAULT_MATMUL_PRECISION``, those set) and JAX's x64 / matmul precision settings,
    Python / JAX / jaxlib / numpy / scipy / mujoco / mujoco-mjx versions, the device(s).
    Imports JAX lazily (this module stays free of numerics)."""
    from importlib import metadata

    import jax
    import jaxlib
    import numpy
    import scipy

    def version(dist):
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            return None

    checked = None if inputs is None else _checked_inputs(inputs, "provenance")
    return {**git_state(),
            "command": " ".join([Path(sys.argv[0]).name if sys.argv and sys.argv[0] else "python",
                                 *(sys.argv[1:] if argv is None else argv)]),
            **({} if checked is None else {"inputs": checked}),
            "env": _env(), "jax_enable_x64": bool(getattr(jax.config, "jax_enable_x64", False)),
            "jax_default_matmul_precision": getattr(jax.config, "jax_default_matmul_precision", None),
            "python": platform.python_version(), "jax": jax.__version__, "jaxlib": jaxlib.__version__,
            "numpy": numpy.__version__, "scipy": scipy.__version__, "mujoco": version("mujoco"),
            "mujoco_mjx": version("mujoco-mjx"), "platform": platform.platform(),
            "device": str(jax.devices()[0]), "device_count": jax.device_count(),
            "backend": jax.default_backend(), "time": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def commit_comment(prov: dict) -> str:
    """One line for a CSV header: ``commit <sha>[ (dirty)], <command>``."""
    sha = prov.get("commit") or "unknown"
    return f"commit {sha}{' (dirty)' if prov.get('dirty') else ''}; {prov.get('command', '')}"
