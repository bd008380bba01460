"""The names the dVRK gravity-compensation tool gives its sweep files, and the time stamps in them.

The tool's versions name a sweep file differently (jhu-dvrk/dvrk-gravity-compensation):

- MATLAB, ``collect_mtm_one_joint.m``: ``theta<T>-<mmmm-dd-yyyy-HH-MM-SS>.mat``
  (``datestr(now, 'mmmm-dd-yyyy-HH-MM-SS')``, e.g. ``theta-10-February-05-2019-21-11-44.mat``);
  its ``current_date_time`` key holds the same string;
- MATLAB versions that append the arm: ``theta0-November-14-2018-14-15-01MTML.mat``;
- copies with underscores in the time (``theta0-February-12-2019-20_25_04.mat``) and a
  ``current_date_time`` with colons (``February-12-2019-21:11:44``);
- Python / ROS 2, ``collect_data.py``: ``theta<T>-<NNN>.npz`` (NNN counts the files of that theta
  in the folder) with ``current_date_time`` = the file's stem: no time at all in the name.

:func:`parse_time` finds ``<Month>-<day>-<year>-<H>-<M>-<S>`` (month full or three letters, any
of ``-``, ``_``, ``:`` between the time's fields, anything after) or ``<yyyy>-<mm>-<dd>_<H>-<M>-<S>``
in a text; :func:`parse_name` the theta and the time of a file name. A name that fits neither
gives None for what it lacks; it never stops a read (:mod:`.sweeps` falls back to the file's
keys).
"""
from __future__ import annotations

import re
from datetime import datetime

MONTHS = ("January", "February", "March", "April", "May", "June", "July", "August", "September",
          "October", "November", "December")
_SEP = r"[-_:]"
_MDY = re.compile(rf"(?P<month>[A-Za-z]+)[-_ ](?P<day>\d{{1,2}})[-_ ,]+(?P<year>\d{{4}})[-_ T]+"
                  rf"(?P<H>\d{{1,2}}){_SEP}(?P<M>\d{{1,2}}){_SEP}(?P<S>\d{{1,2}})")
_YMD = re.compile(rf"(?P<year>\d{{4}})-(?P<month>\d{{1,2}})-(?P<day>\d{{1,2}})[-_ T]+"
                  rf"(?P<H>\d{{1,2}}){_SEP}(?P<M>\d{{1,2}}){_SEP}(?P<S>\d{{1,2}})")
_THETA = re.compile(r"^theta(?P<theta>[-+]?\d+(?:\.\d+)?)(?:-|$)", re.IGNORECASE)


def _month(word: str) -> int | None:
    w = word.lower()
    for i, m in enumerate(MONTHS):
        if w == m.lower() or w == m[:3].lower():
            return i + 1
    return None


def parse_time(text: str) -> datetime | None:
    """The first date-time of ``text`` in one of the tool's formats, or None."""
    for pattern in (_MDY, _YMD):
        for m in pattern.finditer(text):
            g = m.groupdict()
            month = _month(g["month"]) if pattern is _MDY else int(g["month"])
            if month is None:
                continue
            try:
                return datetime(int(g["year"]), month, int(g["day"]), int(g["H"]), int(g["M"]), int(g["S"]))
            except ValueError:
                continue
    return None


def parse_name(name: str) -> tuple[float | None, datetime | None]:
    """(theta deg, time) of a sweep file's name (the stem after ``theta<T>-``); None for what
    does not parse."""
    stem = name.rsplit(".", 1)[0]
    m = _THETA.match(stem)
    theta = float(m.group("theta")) if m else None
    return theta, parse_time(stem[m.end():] if m else stem)


__all__ = ["MONTHS", "parse_name", "parse_time"]
