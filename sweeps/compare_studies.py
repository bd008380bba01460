"""Compare the rows of two simulated studies (``data_efficiency.py`` results.json files): the
largest difference of each row's avg RRMSE (mean over seeds) against the seed spread, e.g. to
show that an execution change (``--group``, ``--chunk``) or an option (``--teacher-batch``)
leaves the results where float noise puts them.

    python sweeps/compare_studies.py A/results.json B/results.json [--json OUT.json]

Prints per teacher and row: max |mean_A - mean_B| over T^s, and at that T^s the two means and
the seeds' standard deviations. Rows present in only one file are listed, not compared.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pkd_jax.core.files import read_json
from pkd_jax.experiment.cli import UserError, run_cli


def _load(p: str) -> dict:
    r = read_json(p, "results.json")
    if not isinstance(r, dict) or "teachers" not in r:
        raise UserError(f"{p}: no 'teachers' key: not a data_efficiency.py results.json")
    return r


def compare(a: dict, b: dict) -> dict:
    out = {}
    for t in sorted(set(a["teachers"]) & set(b["teachers"])):
        ra, rb = a["teachers"][t], b["teachers"][t]
        if ra["T_s"] != rb["T_s"]:
            raise UserError(f"teacher {t}: T^s differ ({ra['T_s']} vs {rb['T_s']})")
        rows = {}
        for name in sorted(k for k in set(ra) & set(rb) if isinstance(ra[k], dict) and "avg_mean" in ra[k]):
            ma, mb = ra[name]["avg_mean"], rb[name]["avg_mean"]
            d = [abs(x - y) for x, y in zip(ma, mb)]
            j = max(range(len(d)), key=d.__getitem__)
            rows[name] = {"max_abs_diff": d[j], "at_T_s": ra["T_s"][j], "mean_a": ma[j], "mean_b": mb[j],
                          "std_a": ra[name]["avg_std"][j], "std_b": rb[name]["avg_std"][j]}
        only = sorted((set(ra) ^ set(rb)) - {"selection", "teacher", "T_s"})
        out[t] = {"rows": rows, "only_in_one": only}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--json", help="also write the comparison here")
    args = ap.parse_args(argv)
    res = compare(_load(args.a), _load(args.b))
    for t, r in res.items():
        print(f"teacher {t}:  row: max |avg A - avg B| over T^s (at T^s: A +- std, B +- std), RRMSE %")
        for name, x in r["rows"].items():
            print(f"  {name:<24} {x['max_abs_diff']:6.2f}  (T^s {x['at_T_s']}: {x['mean_a']:.2f} +- {x['std_a']:.2f}, "
                  f"{x['mean_b']:.2f} +- {x['std_b']:.2f})")
        if r["only_in_one"]:
            print(f"  only in one file: {', '.join(r['only_in_one'])}")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
