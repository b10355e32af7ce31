import sys
from pathlib import Path

# the toy plugin module doubles as a source of small solvers for the harness tests
sys.path.insert(0, str(Path(__file__).parent / "plugin"))
