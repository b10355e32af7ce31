import sys
from pathlib import Path

HERE = Path(__file__).parent
# the shared helpers (``from support import run, sine_problem, convergence``), whatever pytest's import mode
sys.path.insert(0, str(HERE))
# the toy plugin module doubles as a source of small solvers for the harness tests
sys.path.insert(0, str(HERE / "plugin"))
