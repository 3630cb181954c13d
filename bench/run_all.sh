#!/usr/bin/env bash
# The CPU benchmark suite, in one go (about 75 minutes on 2 cores with the jaxsync-fine
# reference at N = 100 and RUNS = 3; the independent reference takes over an hour more).
# PYTHON=/path/to/venv/bin/python bash bench/run_all.sh
# The noisiest measurements run RUNS times (default 3) into one record each: the first
# run replaces the record, the others --append to it (bench/records.py: the runs and their
# median).
set -euo pipefail
cd "$(dirname "$0")/.."
export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1}   # tiny products: BLAS threads only spin
export JAXSYNC_THREADS=${JAXSYNC_THREADS:-1}   # the kernel: one thread per call, so each XLA device below is one core (its threads are measured explicitly)
PY=${PYTHON:-python}
RUNS=${RUNS:-3}
runs() {   # runs CMD...: CMD once, then RUNS - 1 times more with --append
    "$@"
    for _ in $(seq 2 "$RUNS"); do "$@" --append; done
}
$PY bench/throughput.py --N 2000             # one network vs the NumPy loop
runs taskset -c 1 $PY bench/throughput.py --N 2000 --out bench/results/throughput_N2000_pinned.json   # the same on one core
runs $PY bench/throughput.py --N 2000 --batch 2 --devices 2   # both cores
$PY bench/throughput.py --N 2000 --batch 2 --threads 2 --out bench/results/throughput_N2000_B2_threads2.json   # both cores, one device: the kernel's 2 threads
$PY bench/throughput.py --N 100000 --steps 100 --numpy-steps 10 --repeats 3
$PY bench/profile_step.py                    # the XLA CPU profile of one JAX step
# every contender on one core (jitcdde is single-threaded; unpinned, jaxsync's threads
# migrate between the 2 cores: docs/performance-notes.md)
taskset -c 1 $PY bench/accuracy.py --reference jaxsync-fine   # N = 100, T = 20: jaxsync vs jitcdde, NumPy, SciPy (the independent reference: drop the flag, ~1.5 h)
taskset -c 1 $PY bench/accuracy.py --N 10 --T 20          # small network, adds ddeint
$PY bench/arrival_order.py                   # the order with sub-step delays and arrivals inside steps vs on the grid
$PY bench/scaling.py                         # agent-steps/s vs N and vs batch size
$PY bench/roofline.py                        # FLOPs x rate vs matmul / bandwidth ceilings
runs $PY bench/roofline.py --devices 2 --dtypes float64 --out roofline_dev2.json   # 2 networks on 2 cores
runs $PY bench/roofline.py --pin 1 --dtypes float64 --kernels c --out roofline_pin1.json   # one network on CPU 1 against that core's own dense rate
runs $PY bench/roofline.py --pin 0 --dtypes float64 --kernels c --out roofline_pin0.json   # the same on CPU 0
$PY bench/montecarlo.py                      # batch of 1024 x N = 50 vs one at a time, study
$PY bench/montecarlo.py --devices 2 --no-study   # the same batch over 2 XLA CPU devices
$PY bench/montecarlo.py --threads 2 --no-study   # the same batch on one device, the kernel on 2 threads
taskset -c 1 $PY bench/varying_throughput.py --repeats 5   # time-varying delays, switching graphs
$PY bench/memory_estimate.py                 # the memory estimate vs the measured peak RSS
$PY bench/discrete_long_delay.py             # discrete designs, tau_bar = 50, 100, 1000, whole process
runs $PY bench/whole_process.py              # whole design / simulate processes, cold and warm
$PY bench/compile_options.py                 # XLA's classic vs MLIR fusion emitters: compile time, steps, bits
# the paper study as the command runs it, its steps timed (~7 min loaded, caches empty)
STUDY=$(mktemp -d)
$PY bench/study_breakdown.py jaxsync/scenarios/paper_study.toml --out "$STUDY/out" --record bench/results/study_breakdown.json --label suite
rm -rf "$STUDY"
$PY bench/plots.py
$PY bench/summary.py > bench/results/tables.md
