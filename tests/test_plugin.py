"""A plugin distribution adds a solver and a problem through entry points."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd

PLUGIN = Path(__file__).parent / "plugin"


def make_site(tmp: Path) -> Path:
    """What `pip install tests/plugin` leaves in site-packages: the module and its .dist-info."""
    site = tmp / "site"
    info = site / "heatbench_toyplugin-0.1.0.dist-info"
    info.mkdir(parents=True)
    shutil.copy(PLUGIN / "heatbench_toyplugin.py", site)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: heatbench-toyplugin\nVersion: 0.1.0\n")
    (info / "entry_points.txt").write_text(
        "[heatbench.solvers]\ntoy-fd = heatbench_toyplugin:ToyFD\n\n"
        "[heatbench.problems]\ntoy-decay = heatbench_toyplugin:toy_decay\n"
    )
    return site


def test_plugin_solver_runs_through_the_command_line(tmp_path):
    site = make_site(tmp_path)
    env = {**os.environ, "PYTHONPATH": str(site)}
    cli = [sys.executable, "-m", "comparison.cli"]
    listed = subprocess.run([*cli, "list"], capture_output=True, text=True, env=env, timeout=120)
    assert "toy-fd" in listed.stdout and "toy-decay" in listed.stdout, listed.stdout + listed.stderr
    out = tmp_path / "out"
    r = subprocess.run([*cli, "run", "toy-decay", "--solver", "toy-fd", "-n", "11", "-n", "21", "--out", str(out),
                        "--no-progress"], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    runs = pd.read_csv(out / "runs.csv")
    assert list(runs["status"]) == ["ok", "ok"]
    e = runs.sort_values("resolution")["max_error"].to_numpy()
    assert 3.0 < e[0] / e[1] < 5.0  # second-order differences: about 4 per halving
    # without the plugin on the path the same names are unknown
    plain = subprocess.run([*cli, "run", "toy-decay", "--solver", "toy-fd"], capture_output=True, text=True,
                           timeout=120, env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"})
    assert plain.returncode == 2 and "unknown problem 'toy-decay'" in plain.stderr
