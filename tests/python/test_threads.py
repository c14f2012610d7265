"""The GIL is released inside infer(): Python code runs meanwhile, and a second caller of the same Policy gets
lewam.Error instead of racing it."""
import threading

import numpy as np

import lewam
from conftest import images


def test_python_runs_while_infer_works_and_concurrent_use_raises(demo):
    p = lewam.Policy(demo, backend="cpu", threads=1)
    imgs = images(3)
    done = threading.Event()
    failures = []

    def worker():
        try:
            for _ in range(200):
                p.infer(*imgs, 0)
        except Exception as e:  # noqa: BLE001 - reported below
            failures.append(e)
        finally:
            done.set()

    t = threading.Thread(target=worker)
    t.start()
    refused, ticks = 0, 0
    while not done.is_set():
        ticks += 1
        try:
            p.infer(*imgs, 0)
        except lewam.Error as e:
            # Only observable while the worker is inside infer() without the GIL: the flag is set and cleared around
            # the released section, so a GIL held throughout would never show it to this thread.
            assert "another thread is inside infer()" in str(e)
            refused += 1
    t.join()
    assert not failures, failures
    assert refused > 0, f"{ticks} calls from the main thread, none overlapped the worker's infer()"


def test_two_policies_run_in_parallel_threads(demo):
    imgs = images(4)
    ref = lewam.Policy(demo, backend="cpu", noise_seed=1).infer(*imgs, 1)
    out = {}

    def run(k):
        p = lewam.Policy(demo, backend="cpu", threads=1, noise_seed=1)
        out[k] = [p.infer(*imgs, 1) for _ in range(1)][0]
        for _ in range(20):
            p.infer(*imgs, 1)

    ts = [threading.Thread(target=run, args=(k,)) for k in range(2)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert np.array_equal(out[0], ref) and np.array_equal(out[1], ref)
