"""What every benchmark shares: growth exponents with a target and a verdict, and a history of
runs kept as small JSON files under ``benchmarks/results/`` (one file per run, with the
machine, the versions and the commit), each new run printed as ratios against the last one.

A benchmark collects its figures (a flat ``{name: number}``), prints them as it goes, and ends
with :func:`keep`, which prints the ratio of every figure to the same figure of the last saved
run of that benchmark (a regression shows as a number) and then saves this run.

The growth exponent of a cost ``y`` against the number of unknowns ``n`` is the slope of the
least-squares line through ``(log n, log y)`` (:func:`growth_exponent`): 1 for a cost linear in
``n``, 1.5 for ``n^{3/2}``. :func:`growth_line` prints it with its target (linear: within 0.15
of 1 unless the method's complexity says otherwise) and a verdict.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import resource
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path(__file__).resolve().parent / "results"

#: growth exponents within this of their target pass (issue 15: "within 0.15 of 1")
EXPONENT_TOLERANCE = 0.15


def best_time(run: Any, repeats: int = 3) -> float:
    """Best wall time of ``repeats`` calls of ``run()`` (the least disturbed by the rest of the machine)."""
    best = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - t)
    return best


def growth_exponent(sizes: Sequence[float], values: Sequence[float]) -> float:
    """Slope ``p`` of the least-squares fit ``log y = p log n + b`` over at least two sizes.

    Raises
    ------
    ValueError
        For fewer than two sizes, sizes and values of different lengths, all sizes equal, or a
        size or value that is not positive (their logarithms are needed).
    """
    if len(sizes) != len(values):
        raise ValueError(f"{len(sizes)} sizes and {len(values)} values: one value per size")
    if len(sizes) < 2:
        raise ValueError(f"sizes={list(sizes)!r}: a growth exponent needs at least two sizes")
    bad = [v for v in (*sizes, *values) if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0)]
    if bad:
        raise ValueError(f"{bad[0]!r} is not a positive number: the fit is in logarithms")
    x = [math.log(s) for s in sizes]
    y = [math.log(v) for v in values]
    mx, my = sum(x) / len(x), sum(y) / len(y)
    sxx = sum((a - mx) ** 2 for a in x)
    if sxx == 0.0:
        raise ValueError(f"sizes={list(sizes)!r} are all equal: no growth to fit")
    return sum((a - mx) * (b - my) for a, b in zip(x, y)) / sxx


def n_log_n_exponent(sizes: Sequence[float]) -> float:
    """The growth exponent (:func:`growth_exponent`) of ``n log n`` itself over ``sizes``: the target
    of a cost known to grow like ``n log n`` (above 1 by about ``1 / ln n``; 1.10 over 1e4..4e4)."""
    return growth_exponent(sizes, [n * math.log(n) for n in sizes])


def extrapolate(sizes: Sequence[float], values: Sequence[float], n: float) -> float:
    """The fitted power law of :func:`growth_exponent` evaluated at ``n``."""
    p = growth_exponent(sizes, values)
    x = [math.log(s) for s in sizes]
    y = [math.log(v) for v in values]
    b = sum(y) / len(y) - p * sum(x) / len(x)
    return math.exp(b + p * math.log(n))


def verdict(value: float, *, target: float | None = None, tolerance: float = EXPONENT_TOLERANCE,
            at_most: float | None = None) -> str:
    """``"meets"`` or ``"misses"``: ``value`` within ``tolerance`` of ``target``, or at most ``at_most``."""
    if (target is None) == (at_most is None):
        raise ValueError("give exactly one of target= and at_most=")
    ok = abs(value - target) <= tolerance if target is not None else value <= at_most  # type: ignore[operator]
    return "meets" if ok else "MISSES"


def growth_line(label: str, sizes: Sequence[float], values: Sequence[float], target: float = 1.0,
                tolerance: float = EXPONENT_TOLERANCE, why: str = "linear",
                at_most: float | None = None, reference: bool = False) -> tuple[float, str]:
    """Print ``label: exponent p over n = ... (target t +- tol, why): verdict``; returns ``(p, verdict)``.
    With ``at_most``, the target is an upper bound instead (a cost known to grow more slowly);
    ``reference``: a line printed beside a target's for comparison, without a target of its own."""
    p = growth_exponent(sizes, values)
    if reference:
        span = f"{min(sizes):.3g}..{max(sizes):.3g}"
        print(f"   growth {label:46s} exponent {p:5.2f} over n = {span} ({len(sizes)} sizes; {why}): reference")
        return p, "reference"
    if at_most is None:
        v, goal = verdict(p, target=target, tolerance=tolerance), f"{target:g} +- {tolerance:g}"
    else:
        v, goal = verdict(p, at_most=at_most), f"<= {at_most:g}"
    span = f"{min(sizes):.3g}..{max(sizes):.3g}"
    print(f"   growth {label:46s} exponent {p:5.2f} over n = {span} ({len(sizes)} sizes; "
          f"target {goal}, {why}): {v}")
    return p, v


#: the L3 the benchmarks' notes assume where the kernel does not say (the largest these hosts had), MiB
L3_FALLBACK_MIB = 32.0


def l3_mib(path: str | Path = "/sys/devices/system/cpu/cpu0/cache/index3/size") -> float | None:
    """The last-level (L3) cache of this machine in MiB, from the kernel's ``"16384K"``-style entry; None where
    it cannot be read (not Linux, no L3)."""
    try:
        text = Path(path).read_text().strip().upper()
    except OSError:
        return None
    scale = {"K": 2.0**-10, "M": 1.0, "G": 2.0**10}
    if text[-1:] in scale and text[:-1].isdigit():
        return int(text[:-1]) * scale[text[-1]]
    return int(text) / 2**20 if text.isdigit() else None


def machine() -> dict[str, Any]:
    """The machine a run was measured on."""
    model = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        pages = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        pages = 0
    return {"host": platform.node(), "system": platform.platform(), "cpu": model, "cores": os.cpu_count(),
            "memory_gib": round(pages / 2**30, 1), "l3_mib": l3_mib(), "load_average": round(os.getloadavg()[0], 2)}


def versions() -> dict[str, str]:
    """Python and the versions of the libraries the benchmarks time (those importable)."""
    from importlib import metadata

    out = {"python": platform.python_version()}
    for name in ("numpy", "scipy", "numba", "fenics-dolfinx", "petsc4py", "heatbench"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


def commit() -> str:
    """The git commit of the working tree (``+dirty`` when tracked files differ from it)."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD"], cwd=ROOT).returncode != 0
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def last_run(benchmark: str, directory: Path = RESULTS) -> dict[str, Any] | None:
    """The most recent saved run of ``benchmark`` (by its recorded time), or None."""
    runs = []
    for path in directory.glob(f"{benchmark}-*.json"):
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if data.get("benchmark") == benchmark:
            runs.append((data.get("time", ""), path.name, data))
    return max(runs, key=lambda r: (r[0], r[1]))[2] if runs else None


def ratios(figures: Mapping[str, Any], previous: Mapping[str, Any]) -> dict[str, float]:
    """``figures[k] / previous[k]`` for every numeric figure in both (a zero previous value left out)."""
    out = {}
    for key, value in figures.items():
        old = previous.get(key)
        if isinstance(value, (int, float)) and isinstance(old, (int, float)) and old != 0 \
                and not isinstance(value, bool) and math.isfinite(value) and math.isfinite(old):
            out[key] = value / old
    return out


def save(benchmark: str, figures: Mapping[str, Any], directory: Path = RESULTS,
         now: _dt.datetime | None = None) -> Path:
    """Write this run (figures, machine, versions, commit, time) as ``<benchmark>-<time>.json``."""
    now = now or _dt.datetime.now(_dt.UTC)
    directory.mkdir(parents=True, exist_ok=True)
    data = {"benchmark": benchmark, "time": now.strftime("%Y-%m-%dT%H:%M:%S.%fZ"), "commit": commit(),
            "machine": machine(), "versions": versions(),
            "figures": {k: (round(v, 6 - int(math.floor(math.log10(abs(v))))) if isinstance(v, float) and v
                            and math.isfinite(v) else v) for k, v in figures.items()}}
    path = directory / f"{benchmark}-{now.strftime('%Y%m%dT%H%M%S%f')}.json"
    path.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    return path


def keep(benchmark: str, figures: Mapping[str, Any], directory: Path = RESULTS) -> Path:
    """Print every figure's ratio to the last saved run of ``benchmark``, then save this run."""
    before = last_run(benchmark, directory)
    print(f"\n== {benchmark}: this run against the last saved one")
    if before is None:
        print("   (no saved run yet)")
    else:
        r = ratios(figures, before.get("figures", {}))
        print(f"   last run {before.get('time', '?')} at commit {str(before.get('commit', '?'))[:12]} "
              f"(load average then {before.get('machine', {}).get('load_average', '?')}, now {os.getloadavg()[0]:.2f})")
        for key in sorted(r):
            print(f"   {key:60s} {figures[key]:12.4g}  x{r[key]:6.2f}")
    path = save(benchmark, figures, directory)
    print(f"   saved {path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}")
    return path


def isolated(script: str | Path, *args: str, timeout: float = 600.0) -> dict[str, Any]:
    """Run ``python script *args`` in a fresh process and return the JSON object on its last
    line of output (so that a measurement's peak memory is its own)."""
    res = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=timeout,
                         cwd=ROOT)
    if res.returncode != 0:
        raise RuntimeError(f"{script} {' '.join(args)} failed: {res.stderr.strip().splitlines()[-1:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def rss_mib() -> float:
    """Resident memory of this process now (MiB), from ``/proc/self/statm``."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return float("nan")


def reset_peak() -> None:
    """Reset this process's peak resident memory (Linux: ``5`` into ``/proc/self/clear_refs``
    resets ``VmHWM``), so that :func:`peak_rss_mib` sees only what follows."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass


def peak_rss_mib() -> float:
    """Peak resident memory of this process (MiB): ``VmHWM`` of ``/proc/self/status`` (reset by
    :func:`reset_peak`), else ``ru_maxrss`` (KiB on Linux: the peak since the start)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except (OSError, ValueError, IndexError):
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
