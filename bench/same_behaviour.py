"""Does a change of the code keep every output to the bit? The commands of this tree and of
an older checkout, each in fresh processes with a fresh cache folder, on the same
scenarios, their files compared byte for byte:

* ``jaxsync design --json`` (and the printed report, progress lines aside) of every
  scenario in ``jaxsync/scenarios/`` and ``bench/*.toml``, and of variants: Case 2 at other
  tau_bar, with rho or eps given, with sinusoidal or piecewise delays or switching graphs,
  and the tests' discrete problem (constant and sinusoidal delays);
* ``jaxsync simulate``'s result.json, trajectories.npz and model.json of Case 2 with the
  compiled kernel and with the JAX step, and of the variants;
* with ``--study``, the paper study's summary.json.

    git worktree add /tmp/old 1084d41
    python bench/same_behaviour.py --old /tmp/old [--study]
    # -> bench/results/same_behaviour.json
"""

from __future__ import annotations

import argparse
import filecmp
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT / "tests"))

from paper import DISCRETE_HEAD  # noqa: E402

RING = "[[4, 0, 1.0], [0, 1, 1.0], [1, 2, 1.0], [2, 3, 1.0], [3, 4, 1.0]]"
DELAYS = "delays = [0.1, 0.2, 0.3, 0.4, 0.5]"
DISCRETE_NET = """
[network]
agents = ["a1", "a2", "a2", "a1"]
edges = [[3, 0, 1.0], [0, 1, 1.0], [1, 2, 0.5], [2, 3, 1.0]]
{delays}
[simulation]
T = 200
"""


def scenarios(folder: Path) -> dict[str, Path]:
    """The scenario files of the comparison, written into ``folder``."""
    out = {}

    def put(name, text):
        out[name] = folder / f"{name}.toml"
        out[name].write_text(text)

    for f in sorted([*(ROOT / "jaxsync" / "scenarios").glob("*.toml"), *HERE.glob("*.toml")]):
        put(f.stem, f.read_text())
    c2 = (ROOT / "jaxsync" / "scenarios" / "paper_case2.toml").read_text()
    for tb in ("0.1", "0.2", "0.3", "0.9"):
        put(f"c2_tau{tb}", re.sub(r"tau_bar = [0-9.]+", f"tau_bar = {tb}", c2, count=1))
    put("c2_rho", c2.replace("[design]\n", "[design]\nrho = 1.5\n", 1))
    put("c2_eps", c2.replace("[design]\n", "[design]\neps = 0.02\n", 1))
    short = c2.replace("T = 100.0", "T = 40.0")
    put("c2_sin", short.replace(DELAYS, DELAYS + '\ndelay_variation = { kind = "sinusoid", '
                                "amplitude = 0.08, period = 4.0 }"))
    put("c2_pw", short.replace(DELAYS, 'delay_variation = { kind = "piecewise", period = 2.5, '
                               "delays = [[0.1, 0.5, 0.2, 0.3, 0.0], "
                               "[0.4, 0.1, 0.5, 0.2, 0.3]] }"))
    put("c2_sw", short.replace(f"edges = {RING}", f"graphs = [{RING}, [[0, 1, 1.0], "
                               "[1, 2, 1.0], [2, 3, 1.0], [3, 4, 1.0], [0, 4, 0.5], "
                               "[2, 0, 1.0]]]\nswitch_period = 5.0"))
    put("disc", DISCRETE_HEAD + DISCRETE_NET.format(delays="delays = [0, 1, 2, 3]"))
    put("disc_sin", DISCRETE_HEAD + DISCRETE_NET.format(
        delays='delays = [1, 1, 2, 1]\ndelay_variation = { kind = "sinusoid", '
               "amplitude = 1.0, period = 20.0 }"))
    return out


SIMULATED = ["paper_case2", "c2_sin", "c2_pw", "c2_sw", "disc", "disc_sin"]
_PROGRESS = re.compile(r"^(wrote |design: |certificate: )")


def run(tree: Path, args: list[str], cache: Path,
        env_extra=None) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(tree), JAXSYNC_CACHE=str(cache), **(env_extra or {}))
    # the working directory is the tree, so `python -m jaxsync` imports that tree's package
    return subprocess.run([sys.executable, "-m", "jaxsync", *args], cwd=tree, env=env,
                          capture_output=True, text=True, timeout=1800)


def outputs(tree: Path, scen: dict[str, Path], out: Path, study: bool) -> dict[str, int]:
    """Every command's files below ``out``; their exit codes."""
    cache = Path(tempfile.mkdtemp(prefix="same-cache-"))
    codes = {}
    for name, f in scen.items():
        r = run(tree, ["design", str(f), "--json", str(out / f"design_{name}.json")], cache)
        report = [line for line in r.stdout.splitlines() if not _PROGRESS.match(line)]
        (out / f"design_{name}.txt").write_text("\n".join(report))
        codes[f"design {name}"] = r.returncode
    runs = [(n, n, None) for n in SIMULATED] + [("paper_case2", "paper_case2_jax",
                                                  {"JAXSYNC_KERNEL": "jax"})]
    for name, label, env in runs:
        r = run(tree, ["simulate", str(scen[name]), "--out", str(out / label), "--no-plot"],
                cache, env)
        codes[f"simulate {label}"] = r.returncode
    if study:
        r = run(tree, ["study", str(scen["paper_study"]), "--out", str(out / "study"),
                       "--quiet"], cache)
        codes["study paper_study"] = r.returncode
    return codes


def compare(a: Path, b: Path) -> list[str]:
    """The files present in either folder that differ (or exist on one side only)."""
    names = sorted({str(p.relative_to(a)) for p in a.rglob("*") if p.suffix in
                    (".json", ".npz", ".txt")} | {str(p.relative_to(b)) for p in b.rglob("*")
                                                  if p.suffix in (".json", ".npz", ".txt")})
    return [n for n in names if not ((a / n).exists() and (b / n).exists()
                                      and filecmp.cmp(a / n, b / n, shallow=False))]


def main() -> None:
    ap = argparse.ArgumentParser(description="byte-compare the outputs of this tree and an "
                                 "older checkout")
    ap.add_argument("--old", type=Path, required=True, help="a checkout of the older code")
    ap.add_argument("--study", action="store_true", help="also the paper study (a minute)")
    ap.add_argument("--out", type=Path, default=HERE / "results" / "same_behaviour.json")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="same-behaviour-"))
    (work / "scenarios").mkdir()
    scen = scenarios(work / "scenarios")
    res = {}
    for side, tree in (("old", args.old.resolve()), ("new", ROOT)):
        (work / side).mkdir()
        res[side] = outputs(tree, scen, work / side, args.study)
        print(f"{side}: {len(res[side])} commands, exit codes "
              f"{sorted(set(res[side].values()))}", flush=True)
    differ = compare(work / "old", work / "new")
    git = ["git", "-C", str(args.old), "rev-parse", "--short", "HEAD"]
    rec = {"old": subprocess.run(git, capture_output=True, text=True).stdout.strip(),
           "new": subprocess.run(git[:2] + [str(ROOT)] + git[3:], capture_output=True,
                                 text=True).stdout.strip(),
           "scenarios": sorted(scen), "commands": len(res["new"]),
           "files_compared": sum(1 for p in (work / "new").rglob("*") if p.is_file()),
           "exit_codes_equal": res["old"] == res["new"], "differ": differ,
           "identical": not differ and res["old"] == res["new"]}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rec, indent=2) + "\n")
    print("identical" if rec["identical"] else f"DIFFERENT: {differ}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
