#!/usr/bin/env python3
"""Export -> infer -> compare for one parity case (the body of the ctest parity tests).

usage: run_case.py --case CASE_DIR --export LEWAM_EXPORT --infer LEWAM_INFER --dtype f32|bf16 --work DIR
                   [--emulator "qemu-aarch64 -L /usr/aarch64-linux-gnu"] [--threads N] [--model M.lwm]
                   [--extra NAME]   (export with case.json extra_runs[NAME] overrides, compare with expected_NAME/)
                   [--guided NAME]  (RTC-guided inference of case.json guided_runs[NAME]: its noise and target,
                                     lewam-infer --guide-*, compare with expected_NAME/)
                   [--isa NAME|all] (lewam-infer --isa: one CPU kernel path, or every path this CPU has, each
                                     compared with the oracle; default: the path lewam-infer picks)
                   [--backend NAME] (lewam-infer --backend cpu|gles|auto; default cpu)
                   [--future]       (also the world model: lewam-infer --dump-future with the case's offsets,
                                     compare.py --future; plain runs only, not with --extra / --guided)
                   [--timeout S]    (per program run, default 300 s; the full-size case's portable path needs more)

--model skips the export and uses an existing .lwm (e.g. one exported on the host, for a cross-built lewam-infer).
Standard library only.
"""

import argparse
import os
import shlex
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))


TIMEOUT_S = 300


def run(cmd, what):
    print("+ " + " ".join(shlex.quote(c) for c in cmd), flush=True)
    try:
        p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=TIMEOUT_S)
    except OSError as e:
        print(f"{what}: cannot run: {e}")
        return False
    except subprocess.TimeoutExpired:
        print(f"{what}: timed out after {TIMEOUT_S} s")
        return False
    out = p.stdout.decode("utf-8", "replace")
    if out.strip():
        print("\n".join("  | " + line for line in out.rstrip().splitlines()[-40:]))
    if p.returncode != 0:
        print(f"{what} FAILED with exit status {p.returncode}")
        return False
    return True


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", required=True)
    ap.add_argument("--export", default=None)
    ap.add_argument("--infer", required=True)
    ap.add_argument("--dtype", choices=("f32", "bf16", "int8"), default="f32")
    ap.add_argument("--work", required=True)
    ap.add_argument("--emulator", default="")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--model", default=None)
    ap.add_argument("--extra", default=None,
                    help="an extra_runs entry of case.json: export with its overrides, compare with expected_<extra>")
    ap.add_argument("--guided", default=None,
                    help="a guided_runs entry of case.json: RTC-guided inference, compare with expected_<guided>")
    ap.add_argument("--isa", default=None, help="portable|avx2|avx512f|avx512bf16|neon|neonbf16, or all")
    ap.add_argument("--backend", default="cpu", help="cpu|gles|auto")
    ap.add_argument("--future", action="store_true", help="also compare the world model's outputs")
    ap.add_argument("--timeout", type=float, default=300, help="seconds per program run (default 300)")
    args = ap.parse_args()
    global TIMEOUT_S
    TIMEOUT_S = args.timeout
    if args.future and (args.extra or args.guided):
        print("run_case: --future goes with plain runs only")
        return 2
    if args.extra and args.guided:
        print("run_case: --extra and --guided are exclusive")
        return 2
    emu = shlex.split(args.emulator) if args.emulator else []
    os.makedirs(args.work, exist_ok=True)
    case = os.path.abspath(args.case)
    with open(os.path.join(case, "task.txt")) as f:
        task = f.read().strip()
    import json
    with open(os.path.join(case, "case.json")) as f:
        case_info = json.load(f)
    run_name = args.extra or args.guided
    tag = args.dtype + (f"_{run_name}" if run_name else "")
    export_extra = case_info["extra_runs"][args.extra]["export_args"] if args.extra else []
    expected = f"expected_{run_name}" if run_name else "expected"
    noise = os.path.join(case, "noise.f32")
    guide_args = []
    if args.guided:
        g = case_info["guided_runs"][args.guided]
        noise = os.path.join(case, g["noise"])
        guide_args = ["--guide-target", os.path.join(case, g["target"]), "--guide-delay", str(g["delay"]),
                      "--guide-horizon", str(g["execution_horizon"])]
        if g["max_guidance_weight"] is not None:  # null: lewam-infer's (the runtime's) default cap
            guide_args += ["--guide-max-weight", repr(float(g["max_guidance_weight"]))]
    model = args.model or os.path.join(args.work, f"model_{tag}.lwm")
    if not args.model:
        if not args.export:
            print("run_case: need --export or --model")
            return 2
        if os.path.exists(model):
            os.remove(model)
        if not run(emu + [args.export, os.path.join(case, "ckpt"), "-o", model, "--dtype", args.dtype] + export_extra,
                   "lewam-export"):
            return 1
    isas = [args.isa] if args.isa and args.isa != "all" else [None]
    if args.isa == "all":
        isas = ["portable", "avx2", "avx512f", "avx512bf16", "neon", "neonbf16"]
    compared = 0
    for isa in isas:
        sub = tag + (f"_{isa}" if isa else "") + (f"_{args.backend}" if args.backend != "cpu" else "")
        dump = os.path.join(args.work, f"dump_{sub}")
        os.makedirs(dump, exist_ok=True)
        for f in os.listdir(dump):
            os.remove(os.path.join(dump, f))
        actions = os.path.join(args.work, f"ACTIONS_{sub}.json")
        if os.path.exists(actions):
            os.remove(actions)
        cmd = emu + [args.infer, "--weights", model, "--head", os.path.join(case, "head.png"),
                     "--left", os.path.join(case, "left.png"), "--right", os.path.join(case, "right.png"),
                     "--task", task, "--noise", noise, "--output", actions,
                     "--dump-stages", dump, "--backend", args.backend] + guide_args
        if args.threads:
            cmd += ["--threads", str(args.threads)]
        if isa:
            cmd += ["--isa", isa]
        if args.dtype == "int8":
            cmd += ["--f32-attention"]
        future_args = ["--future"] if args.future else []
        if args.future:
            cmd += ["--dump-future", ",".join(str(k) for k in case_info["future_offsets"])]
        if isa and args.isa == "all":
            # a path this CPU lacks is skipped (lewam-infer says so and exits 1 before loading anything)
            probe = subprocess.run(emu + [args.infer, "--isa", isa, "--help"], stdout=subprocess.PIPE,
                                   stderr=subprocess.STDOUT)
            if b"does not support" in probe.stdout:
                print(f"--isa {isa}: not supported by this CPU, skipped")
                continue
        print(f"=== {sub}", flush=True)
        if not run(cmd, "lewam-infer"):
            return 1
        r = subprocess.run([sys.executable, os.path.join(HERE, "compare.py"), case, dump, "--actions", actions,
                            "--mode", args.dtype, "--expected", expected] + future_args)
        if r.returncode != 0:
            print(f"compare FAILED for {sub}")
            return r.returncode
        compared += 1
        # int8 files run their attention in bf16 where the kernels multiply bf16 natively (cpu_plan.cpp). The run above
        # (--f32-attention) checked the int8 arithmetic against the same-arithmetic oracle; this one checks the bf16
        # attention against the oracle with that attention (expected_*_int8_bf16attn/), within the bf16 bound: its
        # bf16 roundings land the other way at more places than the int8 flips the tight bound allows.
        if args.dtype == "int8" and isa in ("avx512bf16", "neonbf16"):
            bcmd = [c for c in cmd if c != "--f32-attention"]
            bdump = dump + "_bf16attn"
            bcmd[bcmd.index("--dump-stages") + 1] = bdump
            bcmd[bcmd.index("--output") + 1] = actions + ".bf16attn.json"
            os.makedirs(bdump, exist_ok=True)
            print(f"=== {sub} (bf16 attention)", flush=True)
            if not run(bcmd, "lewam-infer"):
                return 1
            r = subprocess.run([sys.executable, os.path.join(HERE, "compare.py"), case, bdump, "--actions",
                                actions + ".bf16attn.json", "--mode", "int8_bf16attn", "--expected", expected]
                               + future_args)
            if r.returncode != 0:
                print(f"compare FAILED for {sub} (bf16 attention)")
                return r.returncode
    if compared == 0:
        print("run_case: no kernel path was compared")
        return 1
    return 0

if __name__ == "__main__":
    sys.exit(main())
