"""The results store: SQLite in WAL mode, one row per finished run.

A run is keyed by problem (a fingerprint of its data), solver, resolution, parameters
and a hash of the solver's code (:func:`comparison.fingerprint.run_key`). Each run is
committed as soon as it ends, so a study that is killed loses nothing that had finished
and, started again, resumes where it stopped. Runs whose status is ``error``,
``timeout`` or ``unavailable`` are not reused: they may succeed next time.
"""

from __future__ import annotations

import io
import json
import sqlite3
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .records import EXTRA_RUN_COLUMNS, EXTRA_VALUE_COLUMNS, REUSED_STATUSES, RUN_COLUMNS, VALUE_COLUMNS, RunResult

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    key TEXT PRIMARY KEY,
    created REAL,
    row TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS run_values (
    key TEXT NOT NULL REFERENCES runs(key) ON DELETE CASCADE,
    rows TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS run_values_key ON run_values(key);
CREATE TABLE IF NOT EXISTS fields (
    key TEXT PRIMARY KEY REFERENCES runs(key) ON DELETE CASCADE,
    data BLOB NOT NULL
);
"""


class Store:
    """A SQLite file of finished runs (``results.sqlite``)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.path, timeout=60, check_same_thread=False)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA foreign_keys=ON")
        self._db.executescript(_SCHEMA)
        self._db.commit()

    def close(self) -> None:
        """Close the connection."""
        self._db.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- one run --------------------------------------------------------------------
    def save(self, key: str, result: RunResult) -> None:
        """Write a run, its values and its fields in one transaction."""
        buf = io.BytesIO()
        if result.fields:
            np.savez_compressed(buf, **{k: np.asarray(v) for k, v in result.fields.items()})  # type: ignore[arg-type]
        with self._db:
            self._db.execute("DELETE FROM runs WHERE key = ?", (key,))
            self._db.execute("INSERT INTO runs VALUES (?, ?, ?)", (key, time.time(), json.dumps(result.run, default=str)))
            self._db.execute("INSERT INTO run_values VALUES (?, ?)", (key, json.dumps(result.values)))
            if result.fields:
                self._db.execute("INSERT INTO fields VALUES (?, ?)", (key, buf.getvalue()))

    def load(self, key: str, reuse: tuple[str, ...] = REUSED_STATUSES) -> RunResult | None:
        """The stored run under ``key`` if its status is one that is reused, else None."""
        hit = self._db.execute("SELECT row FROM runs WHERE key = ?", (key,)).fetchone()
        if hit is None:
            return None
        row = json.loads(hit[0])
        if row.get("status") not in reuse:
            return None
        vals = self._db.execute("SELECT rows FROM run_values WHERE key = ?", (key,)).fetchone()
        return RunResult(row, json.loads(vals[0]) if vals else [], {})

    def fields(self, key: str) -> dict[str, np.ndarray] | None:
        """The stored fields of a run: ``points``, ``times``, ``values`` and ``exact``."""
        hit = self._db.execute("SELECT data FROM fields WHERE key = ?", (key,)).fetchone()
        if hit is None:
            return None
        with np.load(io.BytesIO(hit[0])) as z:
            return {k: z[k] for k in z.files}

    # -- everything -----------------------------------------------------------------
    def runs(self) -> pd.DataFrame:
        """All stored runs, the newest row per key."""
        rows = [json.loads(r) for (r,) in self._db.execute("SELECT row FROM runs ORDER BY created")]
        return pd.DataFrame(rows, columns=RUN_COLUMNS + EXTRA_RUN_COLUMNS)

    def values(self) -> pd.DataFrame:
        """All stored probe and line values."""
        rows = [v for (r,) in self._db.execute("SELECT rows FROM run_values") for v in json.loads(r)]
        return pd.DataFrame(rows, columns=VALUE_COLUMNS + EXTRA_VALUE_COLUMNS)

    def __len__(self) -> int:
        return int(self._db.execute("SELECT COUNT(*) FROM runs").fetchone()[0])
