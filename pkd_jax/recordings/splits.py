"""The roles of a real arm's recorded splits: which one trains, which one validates, which
ones test (the DFNN4GCC layout, docs/real-arms.md)."""
from __future__ import annotations


def pick_splits(splits: dict) -> tuple[str, list[str]]:
    """(validation split, test splits) of an arm folder."""
    if "random/N160" in splits:
        valid = "random/N160"
    else:
        rnd = sorted((k for k in splits if k.startswith("random/")), key=lambda k: splits[k].q.shape[0])
        if len(rnd) < 2:
            raise ValueError(f"need a validation and a test split under random/, found {rnd}")
        valid = rnd[0]
    tests = [k for k in ("random/N40", "random/N400") if k in splits]
    if not tests:
        tests = [k for k in splits if k.startswith("random/") and k != valid]
    return valid, tests


__all__ = ["pick_splits"]
