"""Which json of a recording folder is the one the dVRK tool identified from it.

The tool writes ``gc-<ARM>-<SN>.json`` beside the recordings (``mlse.m``, ``identify_params.py``);
some sites rename it after the tool's own test with its verdict (``gc-<ARM>-<SN>-Trust.json``,
``-notTrust.json``, ``-not-trusted.json``), and a folder may hold several. :func:`choose_tool_json`
takes the json a caller names, else ``gc-<ARM>-<SN>.json``, else one variant of that name by the
rule below, and says in one line which it took and why whenever it was not the plain name.
"""
from __future__ import annotations

import re
from pathlib import Path

_TRUSTED = re.compile(r"-trust(ed)?$", re.IGNORECASE)
_DISTRUSTED = re.compile(r"-not-?trust(ed)?$", re.IGNORECASE)


def choose_tool_json(folder: Path, arm: str, sn: str, tool_json: str | Path | None = None
                     ) -> tuple[Path | None, str | None]:
    """(the json, a one-line note or None). ``tool_json``: a path (absolute, or relative to
    ``folder``) the caller names; FileNotFoundError if it is not a file. Otherwise
    ``gc-<arm>-<sn>.json`` (no note); else among ``gc-<arm>-<sn>-<verdict>.json``: the one whose
    verdict says trusted, else the only one left (its verdict in the note); several of one kind:
    the first by name (the note lists the others); none: (None, note naming the gc jsons of
    other arms or serial numbers, if any)."""
    folder = Path(folder)
    if tool_json is not None:
        p = Path(tool_json)
        p = p if p.is_absolute() or p.is_file() else folder / p
        if not p.is_file():
            raise FileNotFoundError(f"{tool_json}: the tool json named (tool_json / --tool-json) is not a file")
        return p, f"tool json: {p.name} (named by tool_json)"
    plain = folder / f"gc-{arm}-{sn}.json"
    if plain.is_file():
        return plain, None
    stem = f"gc-{arm}-{sn}"
    variants = sorted(p for p in folder.glob(f"{stem}-*.json") if p.is_file())
    trusted = [p for p in variants if _TRUSTED.search(p.stem[len(stem):]) and not _DISTRUSTED.search(p.stem[len(stem):])]
    distrusted = [p for p in variants if _DISTRUSTED.search(p.stem[len(stem):])]
    other = [p for p in variants if p not in trusted and p not in distrusted]
    for group, why in ((trusted, "its name says the tool's test trusted it"),
                       (other, "a variant of the name without a verdict"), (distrusted, "WARNING: its name says the tool's "
                                                                 "test did NOT trust it, the only json of the arm")):
        if group:
            rest = [p.name for p in variants if p != group[0]]
            return group[0], (f"tool json: {group[0].name}, no {plain.name} ({why}"
                              + (f"; also present, not used: {', '.join(rest)})" if rest else ")"))
    others = sorted(p.name for p in folder.glob("gc-*.json"))
    return None, (f"tool json: none of {arm} {sn} in {folder}" + (f" (other gc jsons: {', '.join(others)})"
                                                                    if others else ""))


__all__ = ["choose_tool_json"]
