"""One record per measurement: repeated runs of one measurement are one JSON file.

A script run with ``--append`` adds its run to the record at its output path instead of
replacing it. The file then holds ``{"runs": [run, ...], "median": {...}}``: the runs
oldest first, each exactly as the script writes a single run, and ``median`` the median
over the runs of the record's headline quantities (``headline(run) -> {name: number}``).
Without ``--append`` the file is the run alone; :func:`runs` reads both forms.

No heavy imports (bench/whole_process.py and bench/summary.py use it without JAX).
"""

from __future__ import annotations

import json
import platform
import statistics
import subprocess
from pathlib import Path


def cpu_model() -> str:
    """The processor's name (``lscpu``'s model name): the VM's host changes between
    records."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def versions() -> dict:
    """The installed versions of the packages whose import a whole process waits for (a
    bare ``import jax`` depends on ml_dtypes': pyproject.toml), read without importing
    them."""
    from importlib import metadata
    out = {}
    for d in ("jax", "jaxlib", "ml_dtypes", "numpy", "scipy", "slycot"):
        try:
            out[d] = metadata.version(d)
        except metadata.PackageNotFoundError:
            out[d] = None
    return out


def runs(rec) -> list:
    """The runs of a record (a record of one run is its only run)."""
    if rec is None:
        return []
    return list(rec["runs"]) if isinstance(rec, dict) and "runs" in rec else [rec]


def merged(run_list: list, headline) -> dict:
    """``{"runs": run_list, "median": {quantity: median over the runs that have it}}``."""
    vals: dict = {}
    for r in run_list:
        for k, v in headline(r).items():
            if v is not None:
                vals.setdefault(k, []).append(float(v))
    return {"runs": run_list,
            "median": {k: statistics.median(v) for k, v in vals.items()},
            "runs_per_quantity": {k: len(v) for k, v in vals.items()}}


def write(path, run: dict, headline, append: bool = False) -> Path:
    """Write ``run`` to ``path``: alone, or (``append``) as the newest run of the record
    already there."""
    path = Path(path)
    prev = runs(json.loads(path.read_text())) if append and path.exists() else []
    rec = merged(prev + [run], headline) if prev else run
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rec, indent=2, default=_jsonable) + "\n")
    return path


def _jsonable(o):
    if hasattr(o, "item"):          # NumPy scalars
        return o.item()
    if hasattr(o, "tolist"):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o))


# -- the headline quantities of each repeated measurement ---------------------------------

def throughput(r: dict) -> dict:
    """bench/throughput.py: the rates and ratios of one run."""
    bk = r.get("by_kernel_mode", {})
    return {"jax_agent_steps_per_s": r["jax_agent_steps_per_s"],
            "jax_step_alone_agent_steps_per_s": bk.get("jax", {}).get("agent_steps_per_s"),
            "dense_outputs_agent_steps_per_s": (r.get("dense_outputs") or {}).get(
                "agent_steps_per_s"),
            "numpy_agent_steps_per_s": r["numpy_agent_steps_per_s"],
            "ratio_jax_over_numpy": r["ratio_jax_over_numpy"],
            "ratio_paired_median": r.get("ratio_paired_median")}


def roofline_key(p: dict) -> str:
    return f"N{p['N']}_{p['dtype']}_{p.get('kernel', 'jax')}"


def roofline(r: dict) -> dict:
    """bench/roofline.py: per point (N, dtype, step) its rate, the dense matmul roof and the
    fractions of it."""
    out = {}
    for p in r["points"]:
        k = roofline_key(p)
        for q in ("agent_steps_per_s", "dense_matmul_roof_gflops", "fraction_of_dense_matmul",
                  "fraction_of_dense_matmul_paired_median"):
            out[f"{k}.{q}"] = p.get(q)
    return out


def whole_process(r: dict) -> dict:
    """bench/whole_process.py: every row's seconds (extrapolated where the row was) and
    every within-run ratio, except rows a run marks ``superseded_rows`` and the ratios
    that use them."""
    gone = r.get("superseded_rows", [])
    out = {f"{k}.s": v.get("extrapolated_s", v.get("median_s"))
           for k, v in r["rows"].items() if k not in gone}
    out.update({f"ratio.{k}": v for k, v in r.get("ratios", {}).items()
                if not any(g in k for g in gone)})
    return out
