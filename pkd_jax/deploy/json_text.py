"""The text of a json file edited in place: the byte-preserving editor that writes new numbers
into a dVRK console json (:func:`pkd_jax.deploy.dvrk_json.write_dvrk_json`) so that every other
byte of the template stays as the dVRK tool wrote it (fields, key order, number spellings,
indentation, line endings). Pure text and ``json``: no numerics beyond formatting a float.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

WS = " \t\r\n"
DECODER = json.JSONDecoder()


def skip(text: str, i: int) -> int:
    while i < len(text) and text[i] in WS:
        i += 1
    return i


def members(text: str, i: int, where: str) -> tuple[list[tuple[str, int, int, int]], int]:
    """Members of the JSON object starting at text[i] ('{'), as (key, key start, value start,
    value end) in file order, and the index of its closing '}'. The text is valid JSON (it
    was parsed before); duplicate keys are refused, so that one edit is never shadowed."""
    members, seen = [], set()
    i = skip(text, skip(text, i) + 1)
    while text[i] != "}":
        k0 = i
        key, i = DECODER.raw_decode(text, i)
        if key in seen:
            raise ValueError(f"{where}: field {key!r} appears twice")
        seen.add(key)
        v0 = skip(text, skip(text, i) + 1)          # past ':'
        _, v1 = DECODER.raw_decode(text, v0)
        members.append((key, k0, v0, v1))
        i = skip(text, v1)
        if text[i] == ",":
            i = skip(text, i + 1)
    return members, i


def span(members, key: str):
    return next(((v0, v1) for k, _, v0, v1 in members if k == key), None)


def number(x: float) -> str:
    """Full precision (the shortest repr that reads back to the same double); exact zeros as
    ``0``, as the dVRK tool writes the unused coefficients of a 1POL joint."""
    return "0" if x == 0 else repr(float(x))


def list_text(old: str, values: np.ndarray) -> str:
    """``values`` as a JSON list in the layout of the list ``old`` (its text after '[', between
    elements and before ']': inline, spaced or one per line)."""
    starts, ends, i = [], [], skip(old, 1)
    while old[i] != "]":
        _, j = DECODER.raw_decode(old, i)
        starts.append(i)
        ends.append(j)
        i = skip(old, j)
        if old[i] == ",":
            i = skip(old, i + 1)
    head, tail = old[1:starts[0]], old[ends[-1]:-1]
    sep = old[ends[0]:starts[1]] if len(starts) > 1 else ", "
    return "[" + head + sep.join(number(x) for x in values) + tail + "]"


def origin_layout(text: str, top: list) -> tuple[str, str, str | None]:
    """(text between a member's value and the next key, the ':' with its spacing, the
    indentation unit or None for a one-line file) of the template's top-level object."""
    k0, v0 = top[0][1], top[0][2]
    colon = text[DECODER.raw_decode(text, k0)[1]:v0]                       # e.g. ": " or ":"
    if len(top) > 1:
        between = text[top[0][3]:top[1][1]]                                  # e.g. ",\n  " or ","
    else:
        between = "," + text[text.rfind("{", 0, k0) + 1:k0]
    between = between[between.index(","):]
    ws = between[1:]
    indent = ws.rsplit("\n", 1)[1] if "\n" in ws else None
    return between, colon, indent


def origin_value(record: dict, between: str, colon: str, indent: str | None) -> str:
    """The origin record as JSON in the template's layout (its indentation and line ending)."""
    if indent is None:
        return json.dumps(record, separators=(between, colon), allow_nan=False)
    newline = "\r\n" if "\r\n" in between else "\n"
    value = json.dumps(record, indent=indent, separators=(",", colon), allow_nan=False)
    return value.replace("\n", newline + indent)

def load_text(path: Path) -> tuple[str, dict]:
    """(text, parsed object) of a json template; the text exactly as stored (line endings too)."""
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"dVRK json template not found: {path}") from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(d, dict):
        raise ValueError(f"{path}: the top level is not a JSON object")
    return text, d


__all__ = ["DECODER", "WS", "list_text", "load_text", "members", "number", "origin_layout", "origin_value", "skip", "span"]
