"""The direction gap of a dVRK tool recording's sweeps by pose index (docs/dvrk-tool.md): the
mean tau(pos sweep) - tau(neg sweep) of the swept joint at the same commanded and held angles,
at the first, second, third, middle and last pose of a sweep and over the poses the tool keeps.

    python sweeps/direction_gap.py ../shared/data/dvrk-gc/MTMR_28002/February-12-2019-20_25_04

The numerics: :mod:`pkd_jax.recordings.dvrk_tool.gap`.
"""
from __future__ import annotations

import argparse
import sys

from pkd_jax.experiment.cli import run_cli
from pkd_jax.recordings.dvrk_tool.gap import gap_markdown, gap_table
from pkd_jax.recordings.dvrk_tool.sweeps import read_sweeps


def main(argv=None) -> str:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folder", help="a recording folder of the dVRK gravity-compensation tool (either layout)")
    args = ap.parse_args(argv)
    text = gap_markdown(gap_table(read_sweeps(args.folder)[1]))
    print(text)
    return text


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
