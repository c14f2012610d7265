#!/usr/bin/python3
"""Calling overhead of lewam.Policy.infer over the C++ Policy::infer it wraps, on the demo model (docs/python.md).

Per call: the wall time of the Python call minus the runtime's own total_ns for it (StageTimings, measured inside
Policy::infer), so the difference is what the binding adds: argument checks, the output array, releasing and
retaking the GIL. Median and 90th percentile over N calls. A rough number on a shared machine.
Usage: PYTHONPATH=build/release/python overhead.py [MODEL.lwm] [--calls N] [--threads T]
"""
import argparse
import statistics
import time

import numpy as np

import lewam


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("model", nargs="?", default="build/release/share/lewam/demo.lwm")
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    p = lewam.Policy(a.model, backend="cpu", threads=a.threads)
    rng = np.random.default_rng(0)
    imgs = [rng.integers(0, 256, (240, 320, 3), dtype=np.uint8) for _ in range(3)]
    noise = p.draw_noise()
    out = np.empty((p.horizon, p.action_dim), np.float32)
    for label, kw in (("noise=None, new output array", {}), ("noise given, out= reused", {"noise": noise, "out": out})):
        for _ in range(50):
            p.infer(*imgs, 0, **kw)
        diffs, totals = [], []
        for _ in range(a.calls):
            t0 = time.perf_counter_ns()
            p.infer(*imgs, 0, **kw)
            t1 = time.perf_counter_ns()
            total = p.last_timings()["total_ms"] * 1e6
            diffs.append((t1 - t0) - total)
            totals.append(total)
        diffs.sort()
        print(f"{label}: overhead median {statistics.median(diffs) / 1e3:.1f} us, p90 "
              f"{diffs[int(0.9 * len(diffs))] / 1e3:.1f} us; C++ infer median {statistics.median(totals) / 1e6:.3f} ms "
              f"({p.backend}, {a.calls} calls)")


if __name__ == "__main__":
    main()
