"""The reproduction of Jiang et al. (2011), Acta Phys. Sin. 60, 090206: FO-SSPH for transient heat conduction.

The study as data, beside its own report:

* ``study.toml``: the groups of runs (problem, solvers, resolutions, parameters, the
  ``quick`` overrides), and the study's name, default output folder and report writer;
* ``published.csv``: the paper's Tables 1-3 as data;
* :mod:`.tables`: pure functions, the results -> one DataFrame per table of the paper;
* :mod:`.checks`: the tables and tolerances -> the list of :class:`~comparison.checks.Check`;
* :mod:`.figures`: the paper's figures (2-7), the 2D fields and the convergence grid;
* :mod:`.report`: ``report.md``, registered as the report writer ``"jiang2011"``, with its
  prose in ``text.md``.

Importing this package is light (no pandas, no matplotlib): it only says where the study file is.
"""

from pathlib import Path

#: The study file of the reproduction.
STUDY_FILE = Path(__file__).with_name("study.toml")
