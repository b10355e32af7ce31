"""The shared step schedule (methods/schedule.py): FEM, EFG and the particle integrators march by it."""

from __future__ import annotations

import pytest

from methods.schedule import SNAP, intervals, time_steps


def test_intervals_land_on_the_output_times():
    # 0.1 = 3 x 0.03 + 0.01; 0.25 - 0.1 = 5 x 0.03 up to round-off, which must not add a step
    (s0, f0, l0), (s1, f1, l1) = intervals((0.1, 0.25), 0.03)
    assert (s0, f0) == (0.0, 3) and l0 == pytest.approx(0.01, rel=1e-12)
    assert (s1, f1, l1) == (0.1, 4, 0.03)  # the last step is dt itself (snapped), not 0.03 - 1e-17
    assert s1 + f1 * 0.03 + l1 == pytest.approx(0.25, rel=1e-15)


def test_a_last_step_just_outside_the_snap_is_kept():
    dt = 0.01
    (_, full, last), = intervals((3 * dt * (1 + 10 * SNAP),), dt)
    assert full == 3 and 0 < last < 1e-9  # 3 dt and a sliver: the sliver is a step of its own


def test_time_steps_are_the_intervals_step_by_step():
    times = (0.05, 0.125, 0.13)
    steps = list(time_steps(times, 0.02))
    assert sum(f + 1 for _, f, _ in intervals(times, 0.02)) == len(steps)
    assert [t for t, _, i in steps if i is not None] == list(times)
    assert all(0 < h <= 0.02 for _, h, _ in steps)
