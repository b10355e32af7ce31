"""Time-step schedules, shared by every solver that marches in time.

A march to the output times :math:`t_1 < t_2 < \\dots` takes steps of ``dt`` from each output
time to the next, the last one shortened to land on the output time exactly; a last step
within ``SNAP`` (relative) of ``dt`` is taken as ``dt`` itself, so that it can reuse a
factorised system or join the full steps of a compiled loop.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

#: relative distance from ``dt`` within which a shortened last step counts as ``dt``
SNAP = 1e-9


def intervals(output_times: Sequence[float], dt: float, t0: float = 0.0) -> list[tuple[float, int, float]]:
    """Per output time ``(start, full, last)``: ``full`` steps of ``dt`` from ``start``, then one
    step of ``last`` in ``(0, dt]`` that lands exactly on the output time (``last == dt`` when
    within ``SNAP`` of it)."""
    out = []
    t = float(t0)
    for T in output_times:
        span = float(T) - t
        k = max(1, math.ceil(span / dt - SNAP))
        last = span - (k - 1) * dt
        out.append((t, k - 1, dt if abs(last - dt) <= SNAP * dt else last))
        t = float(T)
    return out


def time_steps(output_times: Sequence[float], dt: float) -> Iterator[tuple[float, float, int | None]]:
    """Yield ``(t_new, h, output_index | None)`` for each step of the march (see
    :func:`intervals`); ``output_index`` is set on the step that lands on an output time."""
    for i, (start, full, last) in enumerate(intervals(output_times, dt)):
        for j in range(1, full + 1):
            yield start + j * dt, dt, None
        yield float(output_times[i]), last, i
