"""Checks: one number of ours against a reference value, with the tolerance that decides.

A study's report states what it reproduces as a list of :class:`Check`: a published
value, a closed form or a printed digit against what the runs gave, and whether the
difference lies within the stated tolerance. :func:`checks_frame` is the table of them
(``checks.csv``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import pandas as pd

#: The columns of :func:`checks_frame`, in order.
CHECK_COLUMNS = ["section", "check", "ours", "reference", "difference", "relative", "tolerance", "passed", "expected",
                 "why_not"]


@dataclass(frozen=True)
class Check:
    """One number of ours against a reference.

    The difference is ``|ours - reference|`` (divided by ``|reference|`` when ``relative``);
    the check passes when it is finite and at most ``tolerance``.
    """

    section: str  # where the report discusses it ("Table 2")
    what: str  # the sentence naming the quantity
    ours: float
    reference: float
    tolerance: float
    relative: bool = False
    expected: bool = True  # whether it should pass (False: a known difference, said in ``why``)
    why: str = ""  # why it is not expected to pass
    short: str = ""  # how a summary names it in a list of failures

    @property
    def difference(self) -> float:
        d = abs(self.ours - self.reference)
        return d / abs(self.reference) if self.relative and self.reference else d

    @property
    def passed(self) -> bool:
        return bool(math.isfinite(self.difference) and self.difference <= self.tolerance)


def checks_frame(checks: Sequence[Check]) -> pd.DataFrame:
    """One row per check: :data:`CHECK_COLUMNS`."""
    return pd.DataFrame([{"section": c.section, "check": c.what, "ours": c.ours, "reference": c.reference,
                          "difference": c.difference, "relative": c.relative, "tolerance": c.tolerance,
                          "passed": c.passed, "expected": c.expected, "why_not": c.why} for c in checks],
                        columns=CHECK_COLUMNS)
