#!/usr/bin/env python3
"""Compare `af-server graph optimize` with GTSAM's LevenbergMarquardtOptimizer on the same g2o files.

Run through gtsam_compare.sh, which creates the virtual environment, builds the binary and pins both solvers
to one CPU. For every graph this prints our optimisation time (the `time_ms` the CLI reports: ordering,
symbolic analysis and all iterations, without file I/O), GTSAM's (optimizer construction and optimize(),
without readG2o), their ratio, the same for CPU time (ours: the optimising thread's, `cpu_ms`; GTSAM: the
process's, time.process_time), which a shared machine disturbs less than wall time, the error GTSAM computes
for our output poses on the input's factors (graph.error of the between factors read from the input file),
GTSAM's own final error, and the relative difference of the two errors. Times are the minimum over --repeats
runs.
"""

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time

import gtsam

GRAPHS = [
    ("sphere2500", True),
    ("parking-garage", True),
    ("M3500", False),
    ("intel", False),
    ("smallGrid3D", True),
]


def gtsam_solve(path, is3d, repeats):
    graph, initial = gtsam.readG2o(path, is3d)
    anchored = gtsam.NonlinearFactorGraph(graph)
    # The same gauge as ours: the first (smallest) key held at its initial pose. The prior is only a gauge;
    # its error is zero at both solutions and the reported errors exclude it.
    k0 = min(initial.keys())
    if is3d:
        noise = gtsam.noiseModel.Diagonal.Variances([1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 1e-4])
        anchored.add(gtsam.PriorFactorPose3(k0, initial.atPose3(k0), noise))
    else:
        noise = gtsam.noiseModel.Diagonal.Variances([1e-6, 1e-6, 1e-8])
        anchored.add(gtsam.PriorFactorPose2(k0, initial.atPose2(k0), noise))
    params = gtsam.LevenbergMarquardtParams()
    wall, cpu, result, iterations = [], [], None, None
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        optimizer = gtsam.LevenbergMarquardtOptimizer(anchored, initial, params)
        result = optimizer.optimize()
        cpu.append((time.process_time() - c0) * 1e3)
        wall.append((time.perf_counter() - w0) * 1e3)
        iterations = optimizer.iterations()
    return graph, result, min(wall), min(cpu), iterations


def ours_solve(binary, path, out, repeats, extra):
    wall, cpu, fields = [], [], None
    for _ in range(repeats):
        run = subprocess.run(
            [binary, "graph", "optimize", "--in", path, "--out", out, "--threads", "1", *extra],
            capture_output=True,
            text=True,
        )
        if run.returncode != 0:
            sys.exit(f"af-server failed on {path}:\n{run.stderr}")
        fields = {}
        for line in run.stdout.splitlines():
            if line.startswith(("graph ", "objective ")):
                fields.update(re.findall(r"(\w+)=(\S+)", line))
        wall.append(float(fields["time_ms"]))
        cpu.append(float(fields["cpu_ms"]) if fields.get("cpu_ms", "unknown") != "unknown" else float("nan"))
    return min(wall), min(cpu), fields


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", required=True, help="af-server binary")
    ap.add_argument("--data", required=True, help="folder holding the benchmark .g2o files")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--graphs", nargs="*", help="subset of graph names")
    ap.add_argument("--ours-args", default="", help="extra arguments for af-server graph optimize")
    args = ap.parse_args()

    print(f"gtsam {getattr(gtsam, '__version__', '?')}, repeats={args.repeats}, "
          f"cpus allowed={len(os.sched_getaffinity(0))}")
    header = (f"{'graph':<15} {'ours_ms':>8} {'gtsam_ms':>8} {'ratio':>6} {'ours_cpu':>8} {'gtsam_cpu':>9} "
              f"{'cpu_ratio':>9} {'ours_error':>14} {'gtsam_error':>14} {'rel_diff':>10} {'it_ours':>7} {'it_gtsam':>8}")
    print(header)
    print("-" * len(header))
    worst = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for name, is3d in GRAPHS:
            if args.graphs and name not in args.graphs:
                continue
            path = os.path.join(args.data, f"{name}.g2o")
            if not os.path.exists(path):
                print(f"{name:<15} skipped: {path} not found (set AF_DATA)")
                continue
            out = os.path.join(tmp, f"{name}.out.g2o")
            # Alternate the solvers so that both see the same machine load.
            ours_ms, ours_cpu, fields = ours_solve(args.bin, path, out, args.repeats, args.ours_args.split())
            graph, result, gtsam_ms, gtsam_cpu, gtsam_iters = gtsam_solve(path, is3d, args.repeats)
            _, ours_values = gtsam.readG2o(out, is3d)
            ours_error = graph.error(ours_values)
            gtsam_error = graph.error(result)
            rel = (ours_error - gtsam_error) / gtsam_error
            worst = max(worst, rel)
            print(f"{name:<15} {ours_ms:>8.1f} {gtsam_ms:>8.1f} {ours_ms / gtsam_ms:>6.3f} {ours_cpu:>8.1f} "
                  f"{gtsam_cpu:>9.1f} {ours_cpu / gtsam_cpu:>9.3f} {ours_error:>14.6f} {gtsam_error:>14.6f} "
                  f"{rel:>+10.2e} {fields['iterations']:>7} {gtsam_iters:>8}")
    print(f"largest relative error excess over GTSAM: {worst:+.2e} (target <= +1e-3)")


if __name__ == "__main__":
    main()
