"""Content digests (sha256, hex) of a study's inputs: the files a split was read from, an
in-memory model or array, a JSON-able description. A cell of a sweep records the digests of
the inputs it was computed from (:class:`pkd_jax.experiment.store.CellStore`), so a resumed run
recomputes a cell whose data changed instead of mixing it with cells of other data.

Digests depend on content only, never on where a file lives: moving a data folder keeps them.
No numerics at import time (numpy is imported inside :func:`array_digest`)."""
from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Iterable, Mapping
from pathlib import Path

_CHUNK = 1 << 20
# A file modified less than this many seconds before it is hashed is hashed again next time:
# file times are coarse (a few ms), so a rewrite of the same size within that window can keep
# size and mtime, and only a file that has been quiet for a while is safe to cache.
_RACY_S = 2.0
_FILE_CACHE: dict[tuple, str] = {}


def _hash_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def file_digest(path: str | Path) -> str:
    """sha256 of a file's bytes. Cached within the process by (path, size, mtime, ctime, inode),
    so hashing every file of an arm folder again on each call of a study is free; a file changed
    within the last two seconds is hashed afresh each time (file times are too coarse to tell
    two quick rewrites of the same size apart). Raises ``ValueError`` when the path is not a
    readable regular file."""
    p = Path(path).resolve()
    try:
        st = p.stat()
    except OSError as e:
        raise ValueError(f"file_digest: cannot read {path}: {e.strerror or e}") from None
    if not p.is_file():
        raise ValueError(f"file_digest: {path} is not a regular file")
    key = (str(p), st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino)
    if key in _FILE_CACHE:
        return _FILE_CACHE[key]
    digest = _hash_file(p)
    if time.time() - max(st.st_mtime_ns, st.st_ctime_ns) / 1e9 > _RACY_S:
        _FILE_CACHE[key] = digest
    return digest


def files_digest(paths: Iterable[str | Path], root: str | Path | None = None) -> str:
    """One digest of a set of files (e.g. every file of an arm folder that a split was read
    from): sha256 over ``name, file digest`` lines sorted by name, where a name is the path
    relative to ``root`` (default: the folder the files have in common). The order in which the
    paths are given does not matter; a renamed, added or removed file, or changed bytes, change
    it. Raises ``ValueError`` for a path outside ``root``."""
    resolved = sorted({Path(p).resolve() for p in paths})
    if root is None:
        base = Path(os.path.commonpath([str(p.parent) for p in resolved])) if resolved else Path(".")
    else:
        base = Path(root).resolve()
    lines = []
    for p in resolved:
        try:
            name = p.relative_to(base).as_posix()
        except ValueError:
            raise ValueError(f"files_digest: {p} is not under the root {base}") from None
        lines.append(f"{name}\0{file_digest(p)}\n")
    h = hashlib.sha256()
    for line in sorted(lines):
        h.update(line.encode())
    return h.hexdigest()


def splits_digest(split_files: Mapping[str, Iterable[tuple[str | Path, int]]]) -> str:
    """Digest of a recorded arm's splits, as ``ArmData.split_files`` gives them
    (``split -> ((file path, rows), ...)``): per split, in order, each file's content digest and
    the number of rows taken from it. File names and folders do not enter (moving the data keeps
    the digest); a file's bytes, a file moving to another split or a different row count do."""
    if not isinstance(split_files, Mapping):
        raise ValueError(f"splits_digest: expected a mapping split -> ((path, rows), ...), got {type(split_files).__name__}")
    desc = {}
    for split, files in split_files.items():
        entries = []
        for f in files:
            if not (isinstance(f, (tuple, list)) and len(f) == 2):
                raise ValueError(f"splits_digest: split {split!r}: expected (path, rows) pairs, got {f!r}")
            entries.append([file_digest(f[0]), int(f[1])])
        desc[str(split)] = entries
    return json_digest(desc)


def array_digest(*arrays) -> str:
    """Digest of in-memory arrays (a simulated arm's facts, limits, a model's parameters):
    sha256 over each array's dtype, shape and C-order bytes, in the order given (so ``(a, b)``
    and ``(b, a)`` differ, as do equal bytes of another dtype or shape). Anything
    ``numpy.asarray`` takes is accepted; object arrays are refused (``ValueError``): their bytes
    are pointers."""
    import numpy as np

    h = hashlib.sha256()
    h.update(f"{len(arrays)}\n".encode())
    for i, a in enumerate(arrays):
        x = np.asarray(a)
        if x.dtype.hasobject:
            raise ValueError(f"array_digest: argument {i} has dtype object (no stable bytes); convert it first")
        h.update(f"{x.dtype.str}{x.shape}\n".encode())
        h.update(np.ascontiguousarray(x).tobytes())
    return h.hexdigest()


def json_digest(obj) -> str:
    """Digest of a JSON-able object (a configuration, a list of facts): sha256 of its canonical
    JSON (sorted keys, no spaces), so equal content gives equal digests whatever the key order.
    Tuples count as lists. Raises ``ValueError`` for what JSON cannot hold (NaN included, which
    would not compare equal to itself)."""
    try:
        text = json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as e:
        raise ValueError(f"json_digest: not JSON-able: {e}") from None
    return hashlib.sha256(text.encode()).hexdigest()


__all__ = ["array_digest", "file_digest", "files_digest", "json_digest", "splits_digest"]
