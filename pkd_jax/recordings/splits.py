"""The roles of a real arm's recorded splits (the DFNN4GCC layout, docs/real-arms.md).

Four roles, each with its own poses, so that no number is chosen on the poses it is judged on:

- training: ``uniform/N4`` (the grid; a table of recordings: its ``train`` split);
- early stopping: every run's stopping epoch, the choice among a learner's grid entries, and the
  least-squares PTM's order and ridge -- the even-numbered rows (0, 2, 4, ...) of the
  validation recording (``random/N160``; an arm in the older layout: its smallest random split);
- selection: the choice of the ``selected`` row among the learners -- the odd-numbered rows of
  the same recording, which no training run has seen; a run's validation score is biased low on
  the early-stopping rows by the choices made there, not on these;
- test: the other random splits (``random/N40``, ``random/N400``), never used to choose.

The rule is fixed (every other recorded configuration), so it needs no random seed and is the
same for every arm; the two halves of ``random/N160`` are 80 poses each (MTMR_28002: 5 + 5 of its
10, so its selection is a coarse one).
"""
from __future__ import annotations

import numpy as np

from pkd_jax.core.types import Samples

SELECTION_RULE = ("early stopping, grid and PTM order/ridge on the even rows of {valid}; "
                  "the selected row on its odd rows")


TRAIN_NAMES = ("uniform/N4", "train")
"""The training split of an arm: the DFNN4GCC grid, or a table's ``train`` split."""


def training_split(splits: dict) -> str:
    """The name of the training split (ValueError naming the splits present if there is none)."""
    for k in TRAIN_NAMES:
        if k in splits:
            return k
    raise ValueError(f"no training split ({' or '.join(TRAIN_NAMES)}) among {sorted(splits)}")


def pick_splits(splits: dict) -> tuple[str, list[str]]:
    """(validation split, test splits) of an arm: a table's ``valid`` and ``test*`` splits, or the
    DFNN4GCC ``random/N160`` (an arm in the older layout: its smallest random split) and the other
    random splits."""
    if "valid" in splits:
        tests = [k for k in splits if k.startswith("test")]
        if not tests:
            raise ValueError(f"a 'valid' split needs at least one 'test...' split, found {sorted(splits)}")
        return "valid", tests
    if "random/N160" in splits:
        valid = "random/N160"
    else:
        rnd = sorted((k for k in splits if k.startswith("random/")), key=lambda k: splits[k].q.shape[0])
        if len(rnd) < 2:
            raise ValueError(f"need a validation and a test split under random/ (or splits 'valid' and 'test'), "
                             f"found {sorted(splits)}")
        valid = rnd[0]
    tests = [k for k in ("random/N40", "random/N400") if k in splits]
    if not tests:
        tests = [k for k in splits if k.startswith("random/") and k != valid]
    return valid, tests


def validation_roles(valid: Samples) -> tuple[Samples, Samples]:
    """(early-stopping part, selection part) of a validation recording: its even and odd rows
    (the other rows get mask 0, so both keep the recording's shape and one compiled program
    serves both). ValueError if either part would be empty."""
    n = int(np.asarray(valid.mask).shape[0])
    even = (np.arange(n) % 2 == 0).astype(np.asarray(valid.mask).dtype)
    m = np.asarray(valid.mask)
    early, select = valid._replace(mask=m * even), valid._replace(mask=m * (1 - even))
    for name, part in (("early-stopping", early), ("selection", select)):
        if float(np.asarray(part.mask).sum()) < 1:
            raise ValueError(f"the validation split has {n} rows: its {name} part (every other row) is empty")
    return early, select


__all__ = ["SELECTION_RULE", "TRAIN_NAMES", "pick_splits", "training_split", "validation_roles"]
