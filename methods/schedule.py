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


def rannacher_steps(
    steps: Iterator[tuple[float, float, int | None]], n: int, theta: float
) -> Iterator[tuple[float, float, float, int | None]]:
    """The theta scheme's march with Rannacher start-up: the first ``n`` of ``steps`` are each
    replaced by two backward Euler half steps.

    Yields ``(t_new, h, theta_of_the_step, output_index | None)``: 1 for the half steps,
    ``theta`` for the others. Damps the stiff modes that Crank-Nicolson leaves undamped after
    non-smooth initial data (Rannacher, Numer. Math. 43 (1984) 309-327).
    """
    for k, (t, h, out) in enumerate(steps):
        if k < n:
            yield t - 0.5 * h, 0.5 * h, 1.0, None
            yield t, 0.5 * h, 1.0, out
        else:
            yield t, h, theta, out
