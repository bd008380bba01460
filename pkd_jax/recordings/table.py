"""Recordings of any arm as one plain table: CSV with a header, or ``.npz`` with the same columns.

Format (one row per static measurement; docs/interchange.md):

| column | what |
|---|---|
| ``q1`` .. ``qn`` | joint positions, rad (m for a prismatic joint) |
| ``u1`` .. ``un`` | direction of each joint's last motion, 1 positive / 0 negative (paper eq. 5) |
| ``tau1`` .. ``taun`` | holding torques, N*m (N for a prismatic joint) |
| ``split`` | the set the row belongs to: ``train`` / ``valid`` / ``test`` or any non-empty name (``random/N160``) |

Exactly these 3n + 1 columns, in any order; n is read off the header (or given). CSV: a header
line, then one line per row; lines starting with ``#`` before the header are comments, blank
lines are skipped; numbers in any form Python's ``float`` reads. ``.npz``
(``np.load(allow_pickle=False)``): one 1-D array per column, all of one length, numeric
arrays for q / u / tau and a unicode string array for ``split``.

:func:`read_recordings` gives the same :class:`~pkd_jax.recordings.dfnn4gcc.ArmData` as the
DFNN4GCC ``.mat`` loader (float32 Samples, mask 1, splits in order of first appearance, rows in
file order), so any arm's recordings enter the studies the same way; :func:`write_recordings`
writes an ArmData (e.g. a DFNN4GCC arm) in this format, and reading it back gives identical
Samples. Every problem is one ValueError line naming the file, the row and the column.
"""
from __future__ import annotations

import csv
import io
import re
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from pkd_jax.core.files import atomic_write_bytes
from pkd_jax.core.sampling import make_limits
from pkd_jax.core.types import JointLimits, Samples
from pkd_jax.recordings.dfnn4gcc import ArmData

SPLIT = "split"
KINDS = ("q", "u", "tau")
LIMIT_TOL_DEG = 3.0
"""Slack of the joint-limit check: recordings sit on the limits up to the controller's tracking
error (the DFNN4GCC loader allows the same)."""
INFER_PAD_DEG = 1.0
"""Margin around the recorded range when no limits are given (as the DFNN4GCC loader)."""

_NAME = re.compile(r"(q|u|tau)([1-9][0-9]*)")


def columns(n: int) -> list[str]:
    """The header of an n-joint table: q1..qn, u1..un, tau1..taun, split."""
    return [f"{k}{j}" for k in KINDS for j in range(1, n + 1)] + [SPLIT]


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _header(names: list[str], where: str, n_joints: int | None) -> int:
    """n from the column names; ValueError for a missing, unknown or repeated column."""
    seen, n = set(), 0
    for c in names:
        if c in seen:
            raise ValueError(f"{where}: column '{c}' appears twice")
        seen.add(c)
        m = _NAME.fullmatch(c)
        if m:
            n = max(n, int(m.group(2)))
        elif c != SPLIT:
            hint = " (is the header line missing?)" if _is_number(c) else ""
            raise ValueError(f"{where}: unknown column '{c}'{hint}; the columns are q1..qn, u1..un, tau1..taun, "
                             f"{SPLIT}")
    if n_joints is not None and n not in (0, n_joints):
        raise ValueError(f"{where}: the header's joint columns run to joint {n}, expected {n_joints} joints "
                         "(n_joints or the limits)")
    n = n_joints or n
    if n == 0:
        raise ValueError(f"{where}: no joint columns (q1, u1, tau1, ...)")
    for c in columns(n):
        if c not in seen:
            raise ValueError(f"{where}: missing column '{c}' (a table of {n} joints needs {', '.join(columns(n))})")
    return n


class _Table:
    """Parsed columns and how to name a row in messages."""

    def __init__(self, path: Path, cols: dict, lines: np.ndarray | None):
        self.path, self.cols, self.lines = path, cols, lines

    def at(self, i: int, col: str) -> str:
        where = f"data row {i + 1} (line {int(self.lines[i])})" if self.lines is not None else f"row {i + 1}"
        return f"{self.path}: {where}, column '{col}'"


def _read_csv(path: Path, n_joints: int | None) -> tuple[_Table, int]:
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except FileNotFoundError:
        raise FileNotFoundError(f"recordings not found: {path}") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not a UTF-8 text file ({e})") from None
    reader = csv.reader(io.StringIO(text, newline=""))
    header, rows, lines = None, [], []
    for row in reader:
        if not row or not "".join(row).strip():
            continue
        if header is None:
            if row[0].lstrip().startswith("#"):
                continue
            header, head_line = [c.strip() for c in row], reader.line_num
            n = _header(header, f"{path}: line {head_line} (header)", n_joints)
            continue
        if len(row) != len(header):
            col = f"'{header[len(row)]}' (missing)" if len(row) < len(header) else f"{len(header) + 1} (no header)"
            raise ValueError(f"{path}: data row {len(rows) + 1} (line {reader.line_num}), column {col}: "
                             f"{len(row)} fields, the header has {len(header)} columns")
        rows.append([c.strip() for c in row])
        lines.append(reader.line_num)
    if header is None:
        raise ValueError(f"{path}: no header line (expected {', '.join(columns(n_joints or 1))}, ...)")
    table = _Table(path, {}, np.asarray(lines, np.int64))
    cells = list(zip(*rows)) if rows else [()] * len(header)
    for c, vals in zip(header, cells):
        if c == SPLIT:
            table.cols[c] = np.asarray(vals, dtype=str)
            continue
        try:
            table.cols[c] = np.asarray(vals, dtype=np.float64).reshape(-1)
        except ValueError:
            table.cols[c] = np.asarray([_float(v, table, i, c) for i, v in enumerate(vals)], np.float64)
    return table, n


def _float(v: str, table: _Table, i: int, c: str) -> float:
    try:
        return float(v)
    except ValueError:
        raise ValueError(f"{table.at(i, c)}: {v!r} is not a number") from None


def _read_npz(path: Path, n_joints: int | None) -> tuple[_Table, int]:
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise FileNotFoundError(f"recordings not found: {path}") from None
    except Exception as e:  # numpy raises several types for a broken or pickled file
        raise ValueError(f"{path}: cannot be read as a plain .npz ({e})") from None
    n = _header(list(arrays), f"{path}: arrays", n_joints)
    lengths = {k: a.shape for k, a in arrays.items()}
    n_rows = arrays[SPLIT].shape[0] if arrays[SPLIT].ndim == 1 else -1
    for k, a in arrays.items():
        if a.ndim != 1 or a.shape[0] != n_rows:
            raise ValueError(f"{path}: column '{k}' has shape {a.shape}; every column must be 1-D of one "
                             f"length (shapes: {lengths})")
        if k == SPLIT:
            if a.dtype.kind != "U":
                raise ValueError(f"{path}: column '{SPLIT}' must be unicode strings, has dtype {a.dtype}")
        elif a.dtype.kind not in "biuf":
            raise ValueError(f"{path}: column '{k}' must be numeric, has dtype {a.dtype}")
    cols = {k: (np.char.strip(a) if k == SPLIT else a.astype(np.float64)) for k, a in arrays.items()}
    return _Table(path, cols, None), n


def _first(bad: np.ndarray) -> int:
    return int(np.argmax(bad))


def _check_values(t: _Table, n: int) -> None:
    """NaN / inf anywhere, u not in {0, 1}, an empty split name: the first offending cell."""
    for c in columns(n)[:-1]:
        bad = ~np.isfinite(t.cols[c])
        if bad.any():
            i = _first(bad)
            raise ValueError(f"{t.at(i, c)}: value {t.cols[c][i]} is NaN or inf")
    for j in range(1, n + 1):
        u = t.cols[f"u{j}"]
        bad = (u != 0) & (u != 1)
        if bad.any():
            i = _first(bad)
            raise ValueError(f"{t.at(i, f'u{j}')}: direction {u[i]:g} is not 0 or 1 (1 = last motion positive)")
    bad = np.char.str_len(t.cols[SPLIT]) == 0 if t.cols[SPLIT].size else np.zeros(0, bool)
    if bad.any():
        raise ValueError(f"{t.at(_first(bad), SPLIT)}: empty split name (every row needs one, e.g. 'train')")


def _check_limits(t: _Table, q: np.ndarray, limits: JointLimits, tol: float) -> None:
    """The first angle outside the limits (+- ``tol`` rad), with a hint when it is one in degrees."""
    lo, hi = np.asarray(limits.lower, np.float64), np.asarray(limits.upper, np.float64)
    bad = (q < lo - tol) | (q > hi + tol)
    if bad.any():
        i, j = np.unravel_index(_first(bad.reshape(-1)), bad.shape)
        v = q[i, j]
        as_deg = lo[j] - tol <= np.radians(v) <= hi[j] + tol
        hint = ("; read as degrees it lies inside them: the angles look like degrees, q must be in radians"
                if as_deg else ("; |q| > 2 pi: degrees instead of radians?" if abs(v) > 2 * np.pi else ""))
        raise ValueError(f"{t.at(i, f'q{j + 1}')}: {v:g} is outside the joint limits [{lo[j]:.4f}, {hi[j]:.4f}] "
                         f"rad (+- {np.degrees(tol):g} deg){hint}")
    if limits.coupling is not None:
        a, b = limits.coupling
        s = q[:, a] + q[:, b]
        bad = (s < limits.coupling_lower - tol) | (s > limits.coupling_upper + tol)
        if bad.any():
            i = _first(bad)
            raise ValueError(f"{t.at(i, f'q{a + 1}+q{b + 1}')}: q{a + 1} + q{b + 1} = {s[i]:g} is outside the "
                             f"coupling limit [{limits.coupling_lower:.4f}, {limits.coupling_upper:.4f}] rad "
                             f"(+- {np.degrees(tol):g} deg)")


def read_recordings(path: str | Path, *, limits: JointLimits | None = None, n_joints: int | None = None,
                    arm_name: str | None = None, tol_deg: float = LIMIT_TOL_DEG) -> ArmData:
    """One table (``.csv``, or ``.npz`` by suffix) -> :class:`ArmData` with one Samples per split.

    ``limits`` (radians): every q must lie inside them (and their coupling limit) up to
    ``tol_deg``; None reads them off the data (min / max of all rows +- ``INFER_PAD_DEG``, no
    coupling; ``limits_source`` "inferred from data"). ``n_joints``: the n the header must have
    (None: read off the header). ``arm_name`` defaults to the file's stem. Samples are float32
    (q, u, tau parsed as float64 first, as the ``.mat`` loader), mask 1; ``split_files`` names
    this file for each split, ``gc_json`` / ``gc_controller`` are None.

    Raises ValueError, naming file, row and column, for a missing, unknown or repeated column,
    a header whose n differs from ``n_joints`` or ``limits``, a row with another field count, a
    cell that is not a number or is NaN / inf, u not 0 / 1, an empty split name, an angle
    outside the limits (saying so where it looks like degrees), and a table without rows.
    """
    path = Path(path)
    if limits is not None:
        n_lim = int(np.size(limits.lower))
        if n_joints is not None and n_joints != n_lim:
            raise ValueError(f"{path}: n_joints={n_joints} but the limits have {n_lim} joints")
        n_joints = n_lim
    suffix = path.suffix.lower()
    if suffix == ".npz":
        t, n = _read_npz(path, n_joints)
    elif suffix == ".csv":
        t, n = _read_csv(path, n_joints)
    else:
        raise ValueError(f"{path}: unknown recordings format '{path.suffix}' (use .csv or .npz)")
    n_rows = t.cols[SPLIT].shape[0]
    if n_rows == 0:
        raise ValueError(f"{path}: no data rows; at least one split with rows is required")
    _check_values(t, n)
    q, u, tau = (np.stack([t.cols[f"{k}{j}"] for j in range(1, n + 1)], 1) for k in KINDS)
    if limits is not None:
        _check_limits(t, q, limits, np.radians(tol_deg))
        source = "given"
    else:
        pad = np.radians(INFER_PAD_DEG)
        limits = make_limits(q.min(0) - pad, q.max(0) + pad, degrees=False)
        source = "inferred from data"
    names = list(dict.fromkeys(t.cols[SPLIT].tolist()))
    f = lambda a: jnp.asarray(a, jnp.float32)  # as pkd_jax.recordings.dfnn4gcc.read_mat
    splits, split_files = {}, {}
    for s in names:
        idx = np.nonzero(t.cols[SPLIT] == s)[0]
        splits[s] = Samples(f(q[idx]), f(u[idx]), f(tau[idx]), jnp.ones((idx.size,), jnp.float32))
        split_files[s] = ((str(path), int(idx.size)),)
    return ArmData(arm_name or path.stem, splits, limits, source, None, None, split_files)


def _number(x: float) -> str:
    """Full precision: float32 values become the float64 that equals them, so they read back
    bit for bit."""
    return repr(float(x))


def write_recordings(arm: ArmData, path: str | Path) -> Path:
    """Write every split of ``arm`` as one table (``.csv`` or ``.npz`` by suffix; atomic).

    Splits in their dict order, rows in order, padding rows (mask 0) left out. Raises
    ValueError for an empty arm, a split without real rows (it would vanish), an empty split
    name, splits with different numbers of joints, NaN / inf, or u not 0 / 1, so that what
    is written always reads back (:func:`read_recordings`) to identical Samples.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".npz"):
        raise ValueError(f"{path}: unknown recordings format '{path.suffix}' (use .csv or .npz)")
    if not arm.splits:
        raise ValueError(f"write_recordings: arm '{arm.name}' has no splits")
    parts, n = [], None
    for name, s in arm.splits.items():
        if not isinstance(name, str) or not name.strip() or name != name.strip():
            raise ValueError(f"write_recordings: split name {name!r} must be a non-empty name without "
                             "surrounding spaces")
        keep = np.asarray(s.mask) > 0
        q, u, tau = (np.asarray(a, np.float64)[keep] for a in (s.q, s.u, s.tau))
        if not keep.any():
            raise ValueError(f"write_recordings: split '{name}' has no rows")
        if n is None:
            n = q.shape[1]
        if q.shape[1] != n or u.shape != q.shape or tau.shape != q.shape:
            raise ValueError(f"write_recordings: split '{name}' has q, u, tau of shapes {q.shape}, {u.shape}, "
                             f"{tau.shape}; every split needs (N, {n})")
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(tau))):
            raise ValueError(f"write_recordings: split '{name}' contains NaN or inf")
        if np.any((u != 0) & (u != 1)):
            raise ValueError(f"write_recordings: split '{name}' has directions u other than 0 or 1")
        parts.append((name, q, u, tau))
    names = np.concatenate([np.full(len(q), name, dtype=object) for name, q, _, _ in parts])
    q, u, tau = (np.concatenate([p[k] for p in parts]) for k in (1, 2, 3))
    if suffix == ".npz":
        arrays = {f"q{j + 1}": q[:, j] for j in range(n)}
        arrays.update({f"u{j + 1}": u[:, j].astype(np.int8) for j in range(n)})
        arrays.update({f"tau{j + 1}": tau[:, j] for j in range(n)})
        arrays[SPLIT] = names.astype(str)
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        return atomic_write_bytes(path, buf.getvalue())
    buf = io.StringIO(newline="")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns(n))
    for i in range(len(q)):
        w.writerow([*map(_number, q[i]), *(str(int(x)) for x in u[i]), *map(_number, tau[i]), names[i]])
    return atomic_write_bytes(path, buf.getvalue().encode())


__all__ = ["INFER_PAD_DEG", "LIMIT_TOL_DEG", "SPLIT", "columns", "read_recordings", "write_recordings"]
