#!/usr/bin/python3
"""End-to-end proof that the C++ parity check can fail: mutate one tensor of a case's checkpoint, export + infer it,
and require compare.py to FAIL at the right first stage (or to pass, for a tensor that cannot matter).

usage: /usr/bin/python3 mutation.py --case CASE_DIR --export LEWAM_EXPORT --infer LEWAM_INFER --work DIR [--emulator CMD]

Mutations (each against the unmodified case's expected/):
  predictor gate_msa of the last block (+0.2)      -> must fail, first diverging stage first_velocity
  encoder layer 0 query bias (+0.3)                -> must fail, first diverging stage encoder_layers
  AdaFuse post-norm bias (+0.2) (fusion cases)     -> must fail, first diverging stage fused
  encoder layer 0 key bias (+1.0)                  -> must pass: softmax is invariant to it (docs/model.md section 10.3)
"""

import argparse
import json
import os
import re
import shutil
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "reference"))
import lewam_ref as ref  # noqa: E402

ENC = ("vision_encoder", "model.safetensors")
PRED = ("predictor", "diffusion_pytorch_model.safetensors")


def st_dtype(path):
    with open(path, "rb") as f:
        n = int.from_bytes(f.read(8), "little")
        h = json.loads(f.read(n))
    return next(v["dtype"] for k, v in h.items() if k != "__metadata__")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", required=True)
    ap.add_argument("--export", required=True)
    ap.add_argument("--infer", required=True)
    ap.add_argument("--work", required=True)
    ap.add_argument("--emulator", default="")
    args = ap.parse_args()
    with open(os.path.join(args.case, "case.json")) as f:
        case = json.load(f)
    D = case["D"]
    ck = ref.load_checkpoint(os.path.join(args.case, "ckpt"))
    last = ck.depth - 1
    muts = [("gate_msa, last block", PRED, f"transformer.layers.{last}.adaLN_modulation.1.bias",
             slice(2 * D, 3 * D), 0.2, "first_velocity"),
            ("encoder layer 0 query bias", ENC, "encoder.layer.0.attention.attention.query.bias",
             slice(None), 0.3, "encoder_layers"),
            ("encoder layer 0 key bias", ENC, "encoder.layer.0.attention.attention.key.bias",
             slice(None), 1.0, None)]
    if case["fusion"]:
        muts.insert(2, ("AdaFuse post-norm bias", PRED, "vision_fuser.post_fusion_norm.bias", slice(None), 0.2,
                        "fused"))
    work_root = os.path.realpath(args.work)

    def skip(directory, names):  # never copy the work tree into itself (it may live inside the case dir)
        return [n for n in names if n in ("run", "mutation") or n.startswith("expected_")
                or os.path.realpath(os.path.join(directory, n)) == work_root]

    failures = []
    for label, (sub, fname), key, sl, delta, want_first in muts:
        work = os.path.join(args.work, re.sub(r"[^a-z0-9]+", "_", label.lower()))
        mut_case = os.path.join(work, "case")
        if os.path.exists(mut_case):
            shutil.rmtree(mut_case)
        shutil.copytree(args.case, mut_case, ignore=skip)
        path = os.path.join(mut_case, "ckpt", sub, fname)
        tensors = ref.read_safetensors(path)
        tensors[key] = tensors[key].copy()
        tensors[key][sl] += delta
        ref.write_safetensors(path, tensors, st_dtype(path))
        # the mutant's expected/ stays the ORIGINAL case's: compare must notice the difference
        p = subprocess.run([sys.executable, os.path.join(HERE, "run_case.py"), "--case", mut_case, "--export",
                            args.export, "--infer", args.infer, "--dtype", "f32", "--work", os.path.join(work, "run")]
                           + ([f"--emulator={args.emulator}"] if args.emulator else []),
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        out = p.stdout.decode("utf-8", "replace")
        m = re.search(r"first diverging stage: (\w+)", out)
        first = m.group(1) if m else None
        if want_first is None:
            ok = p.returncode == 0
            verdict = "passes as it must (no stage can change)" if ok else f"FAILED unexpectedly (first {first})"
        else:
            ok = p.returncode == 1 and first == want_first
            verdict = (f"detected, first diverging stage {first}" if ok else
                       f"NOT detected as expected (rc {p.returncode}, first diverging stage {first}, "
                       f"want {want_first})")
        print(f"  {'ok  ' if ok else 'FAIL'} mutation {label} ({key} += {delta}): {verdict}")
        if not ok:
            failures.append(label)
            print("\n".join("    | " + line for line in out.rstrip().splitlines()[-25:]))
    if failures:
        print(f"mutation test FAILED for {case['name']}: {failures}")
        return 1
    print(f"mutation test OK for {case['name']}: {len(muts)} mutations behave as required")
    return 0


if __name__ == "__main__":
    sys.exit(main())
