#!/usr/bin/python3
"""Parity at the real model's sizes: the oracle against the runtime on a full-size random checkpoint.

usage: /usr/bin/python3 full_size.py --case DIR --export LEWAM_EXPORT --infer LEWAM_INFER
                                     [--dtypes f32,bf16,int8] [--isa all|NAME] [--no-gles] [--regenerate]

The tiny parity cases (ctest -L parity) check every op; this one checks that nothing changes at scale: 32 encoder
layers of 1280, AdaFuse over all of them, 12 predictor blocks, K up to 5120, 256 patches, H = 32, and the world
model's future pass for offsets 1, 8, 16, 24 and 32. It writes the case with make_case.py
(tests/reference/configs/full_size.json: a 4.1 GB f32 checkpoint in the upstream layout and the oracle's expected
sets; about 10 minutes on two cores) unless DIR already holds one, then runs run_case.py for each dtype on every CPU
kernel path this machine has (--isa all) and, unless --no-gles, through the GLES backend (f32 and bf16; GLES refuses
int8 files), each with the world model (--future), and prints one line per run. The bounds are those of the tiny
cases (compare.py), except int8's: at this depth int8 roundings flip and cascade, so compare.py bounds each int8
stage by the spread of a second oracle (expected_int8_alt/) and int8_blocks.py checks every encoder block alone
from each run's own inputs. Exit status: 0 when every run passes, 1 otherwise, 2 on a usage error.

Not part of ctest: it needs about 15 GB of disk, 10 GB of memory and 30-60 minutes. Run it with
`cmake --build build/release --target parity-full` (docs/performance.md, "Parity at full size").
"""

import argparse
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
REF = os.path.normpath(os.path.join(HERE, "..", "reference"))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", required=True)
    ap.add_argument("--export", required=True)
    ap.add_argument("--infer", required=True)
    ap.add_argument("--dtypes", default="f32,bf16,int8")
    ap.add_argument("--isa", default="all")
    ap.add_argument("--no-gles", action="store_true")
    ap.add_argument("--regenerate", action="store_true", help="write the case again even if DIR holds one")
    ap.add_argument("--timeout", type=float, default=3600, help="seconds per program run (default 3600)")
    a = ap.parse_args()
    dtypes = [d for d in a.dtypes.split(",") if d]
    if not dtypes or any(d not in ("f32", "bf16", "int8") for d in dtypes):
        print(f"full_size: --dtypes takes f32, bf16, int8, got {a.dtypes!r}")
        return 2
    for prog in (a.export, a.infer):
        if not os.access(prog, os.X_OK):
            print(f"full_size: {prog} is not an executable program")
            return 2
    rows = []

    def step(name, cmd):
        t0 = time.monotonic()
        print(f"=== {name}: {' '.join(cmd)}", flush=True)
        rc = subprocess.run(cmd).returncode
        rows.append((name, rc, time.monotonic() - t0))
        return rc == 0

    if a.regenerate or not os.path.exists(os.path.join(a.case, "case.json")):
        if not step("oracle (make_case.py full_size)",
                    [sys.executable, os.path.join(REF, "make_case.py"), os.path.join(REF, "configs", "full_size.json"),
                     a.case]):
            return report(rows)
    common = ["--case", a.case, "--export", a.export, "--infer", a.infer, "--future", "--timeout", str(a.timeout)]
    for d in dtypes:
        step(f"cpu {d} (--isa {a.isa})", [sys.executable, os.path.join(HERE, "run_case.py"), *common, "--dtype", d,
                                        "--work", os.path.join(a.case, "run"), "--isa", a.isa])
        if d == "int8":  # exactness at this depth: block by block from each run's own inputs (int8_blocks.py)
            run_dir = os.path.join(a.case, "run")
            # (run_case.py leaves an empty dump folder for a path this CPU lacks)
            for dump in sorted(x for x in os.listdir(run_dir) if x.startswith("dump_int8_")
                               and os.path.exists(os.path.join(run_dir, x, "encoder_layers.f32"))):
                bf16 = dump.endswith("_bf16attn")
                step(f"int8 blocks {dump[len('dump_int8_'):]}",
                     [sys.executable, os.path.join(HERE, "int8_blocks.py"), a.case, os.path.join(run_dir, dump)]
                     + (["--bf16-attention"] if bf16 else []))
        # The exported model is 1-4 GB: remove it once its runs are compared.
        model = os.path.join(a.case, "run", f"model_{d}.lwm")
        if os.path.exists(model):
            os.remove(model)
    if not a.no_gles:
        for d in (d for d in dtypes if d != "int8"):
            step(f"gles {d}", [sys.executable, os.path.join(HERE, "run_case.py"), *common, "--dtype", d,
                               "--work", os.path.join(a.case, "run_gles"), "--backend", "gles"])
            model = os.path.join(a.case, "run_gles", f"model_{d}.lwm")
            if os.path.exists(model):
                os.remove(model)
    return report(rows)


def report(rows) -> int:
    print("\nfull-size parity:")
    for name, rc, secs in rows:
        print(f"  {'ok  ' if rc == 0 else 'FAIL'} {name:40s} {secs:7.0f} s")
    failed = [n for n, rc, _ in rows if rc != 0]
    print(f"{len(rows) - len(failed)} of {len(rows)} passed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
