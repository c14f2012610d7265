#!/usr/bin/env python3
"""Compare a `lewam-infer --dump-stages DIR` dump (and its ACTIONS.json) against a parity case's expected outputs.

usage: compare.py CASE_DIR DUMP_DIR [--actions ACTIONS.json] [--mode f32|bf16] [--expected expected]

Standard library only (no numpy, no torch): it runs with any python3, e.g. next to a cross-built binary.

Stages (raw little-endian float32, row-major; names are the contract with lewam-infer --dump-stages):
  encoder_input [3][S][S]  encoder_layers [L][P][E]  fused [P][E]  vision_tokens [P][D]
  first_velocity [H][A]    normalized_actions [H][A] actions [H][A]
encoder_layers holds the captured block outputs with the last replaced by the final-LN output (last_hidden_state).
--future also compares the world model's outputs (lewam-infer --dump-future): observed [P][E] (observed_features)
and future_k{K} [P][E] (predict_future(K)) for every K of the case's future_offsets, with the same bounds.
With fusion off a dump may hold only that last entry ([1][P][E]); it is then compared with the last expected layer.

Bounds, per stage, with scale = max(1, max|expected|):
  --mode f32 : max|got - expected| <= 1e-4 * scale                       (1e-4 relative to the output scale)
  --mode bf16: max|got - expected| <= 5e-2 * scale against the fp32-weight expected/ (measured bf16-weight effect
               in the oracle is 1e-3..5e-3, tests/parity/README.md); the error against <expected>_bf16w/ (the oracle
               run with the same bf16-rounded matrices) is printed as well, for information.
Exit status 0 = every stage within its bound; 1 = a stage failed (the first diverging stage is named); 2 = bad input.
"""

import argparse
import array
import json
import math
import os
import sys

STAGES = ["encoder_input", "encoder_layers", "fused", "vision_tokens", "first_velocity", "normalized_actions",
          "actions"]
BOUND = {"f32": 1e-4, "bf16": 5e-2, "int8": 3e-3, "int8_bf16attn": 5e-2}
# int8 files are compared with <expected>_int8/, the oracle computing the same fake-quantized arithmetic (same scales,
# same rounding, same per-row activation scales); the error against the fp32 <expected>/ is printed for information.
# The one difference allowed is a one-LSB flip: an activation that lands within float rounding of a rounding boundary
# (x * 127 / amax near k + 1/2) may round the other way on one side. Such a flip moves the rows of the GEMMs after it
# by up to ~1/127 of one term (on the tiny configs up to ~1e-2 of a stage's scale). In the action rows, which attend
# causally, a flip in row r moves every later row of every later step, so the fraction rule below cannot see it: the
# bound covers it (measured up to 2.0e-3 on the H = 32 config; exact arithmetic sits at 1e-6, and the encoder stages,
# int8 too, are 1e-2 from the fp32 oracle, so arithmetic that is not the oracle's still fails). A stage over the bound
# still passes when the bulk agrees to float rounding: at least 90 % of its elements within the f32 bound (1e-4) and
# none beyond the bf16 bound (5e-2). Arithmetic that is not the oracle's (no quantization, a wrong scale, a wrong rounding)
# moves nearly every element by 1e-3..1e-2 and fails both (tests/parity/README.md). int8_bf16attn: an int8 run with
# the bf16 attention against <expected>_int8_bf16attn/ within the bf16 bound (run_case.py says why).
FLIP_BULK, FLIP_FRACTION, FLIP_MAX = 1e-4, 0.9, 5e-2
# The world model's future stages (--future) in int8: the query grid attends to itself in both directions, so a
# one-LSB flip inside it reaches every patch within a block and the element-fraction rule above cannot see it
# (measured: a 3e-6 relative nudge of Z0 moves the oracle's own b_uneven_3x3 future_k3 by 6.8e-3 of its scale). Such a
# stage still passes when it is within FLIP_MAX and more than half of the case's future stages meet the int8 bound
# (or the flip rule): the graph wiring they share is then the oracle's, and only one stage's roundings landed apart.
# A case deep enough that flips cascade (the full-size one: thousands per encoder pass, each spread by the attention
# to every token) also has <expected>_int8_alt/: the same oracle with its fp32 products summed in another order
# (make_case.py, lewam_ref.FAST_FLOAT). There each int8 stage's bound is max(the int8 bound, SPREAD_X x how far that
# second oracle lands from the first): the runtime's order is one more valid order, so it may land as far (measured:
# at most 1.15x). This only shows that nothing grows beyond flip noise; the exactness check at that size is
# int8_blocks.py, block by block from the runtime's own inputs.
SPREAD_X = 2.0


def within_fraction(got, exp, tol):
    n = sum(1 for g, e in zip(got, exp) if math.isfinite(g) and abs(g - e) <= tol)
    return n / max(1, len(exp))


def verdict(got, exp, mode, bound, err, scale, bad):
    """(passes, note): the bound, or for int8 the one-LSB-flip rule above."""
    if bad == 0 and err <= bound * scale:
        return True, ""
    if mode == "int8" and bad == 0 and err <= FLIP_MAX * scale:
        frac = within_fraction(got, exp, FLIP_BULK * scale)
        if frac >= FLIP_FRACTION:
            return True, f"  [one-LSB flip: {100 * frac:.1f} % of the elements within {FLIP_BULK:g}]"
    return False, ""


def stage_bound(args, int8_suffix, stage, exp, bound):
    """(bound, note): the mode's bound, or for int8 where the case has <expected>_int8_alt/ the spread rule above."""
    if args.mode != "int8":
        return bound, ""
    p = os.path.join(args.case_dir, args.expected + int8_suffix + "_alt", stage + ".f32")
    if not os.path.exists(p):
        return bound, ""
    e2, sc2, _, _ = stats(read_f32(p), exp)
    spread = e2 / sc2
    return max(bound, SPREAD_X * spread), f"  [second oracle {spread:.2e}]"


def read_f32(path):
    a = array.array("f")
    with open(path, "rb") as f:
        data = f.read()
    if len(data) % 4:
        raise ValueError(f"{path}: size {len(data)} is not a multiple of 4")
    a.frombytes(data)
    if sys.byteorder != "little":
        a.byteswap()
    return a


def stats(got, exp):
    """(max abs error, scale, index of the worst element, non-finite count)."""
    worst, wi, bad = 0.0, -1, 0
    scale = 1.0
    for i, (g, e) in enumerate(zip(got, exp)):
        scale = max(scale, abs(e))
        if not math.isfinite(g):
            bad += 1
            continue
        d = abs(g - e)
        if d > worst:
            worst, wi = d, i
    return worst, scale, wi, bad


def unravel(i, shape):
    idx = []
    for n in reversed(shape):
        idx.append(i % n)
        i //= n
    return list(reversed(idx))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("case_dir")
    ap.add_argument("dump_dir")
    ap.add_argument("--actions", default=None, help="ACTIONS.json written by lewam-infer --output")
    ap.add_argument("--mode", choices=sorted(BOUND), default="f32")
    ap.add_argument("--future", action="store_true", help="also compare observed.f32 and future_k*.f32")
    ap.add_argument("--expected", default="expected",
                    help="expected set inside CASE_DIR (e.g. expected_steps3_shift2 for an export with overrides)")
    args = ap.parse_args()
    try:
        with open(os.path.join(args.case_dir, "case.json")) as f:
            case = json.load(f)
    except OSError as e:
        print(f"compare: cannot read the case: {e}", file=sys.stderr)
        return 2
    bound = BOUND[args.mode]
    int8_suffix = {"int8": "_int8", "int8_bf16attn": "_int8_bf16attn"}.get(args.mode, "")
    print(f"parity {case['name']} ({args.mode} weights, {args.expected}/): bound max|err| <= {bound:g} * max(1, max|expected|)")
    print(f"       {'stage':18s} {'shape':>14s} {'max|err|':>10s} {'scale':>8s} {'err/scale':>10s}   worst at")
    first_bad, failed = None, []
    grid_flips, future_ok, future_n = [], 0, 0
    stages = list(STAGES)
    shapes = dict(case["shapes"])
    if args.future:
        for name in ["observed"] + [f"future_k{k}" for k in case["future_offsets"]]:
            stages.append(name)
            shapes[name] = [case["P"], case["E"]]
    for s in stages:
        shape = list(shapes[s])
        exp_dir = args.expected + int8_suffix
        exp = read_f32(os.path.join(args.case_dir, exp_dir, s + ".f32"))
        path = os.path.join(args.dump_dir, s + ".f32")
        if not os.path.exists(path):
            print(f"  {s:20s} MISSING dump file {path}")
            failed.append(s)
            first_bad = first_bad or s
            continue
        got = read_f32(path)
        if s == "encoder_layers" and not case["fusion"] and len(got) * case["L"] == len(exp):
            per = len(got)
            exp = exp[len(exp) - per:]
            shape = [1] + shape[1:]
        if len(got) != len(exp):
            print(f"  {s:20s} SIZE MISMATCH: dump has {len(got)} floats, expected {len(exp)} ({shape})")
            failed.append(s)
            first_bad = first_bad or s
            continue
        err, scale, wi, bad = stats(got, exp)
        sbound, spread_note = stage_bound(args, int8_suffix, s, exp, bound)
        ok, flip = verdict(got, exp, args.mode, sbound, err, scale, bad)
        flip += spread_note
        where = f"{unravel(wi, shape)} got {got[wi]:.6g} want {exp[wi]:.6g}" if wi >= 0 else ""
        extra = ""
        if args.mode == "bf16":
            p = os.path.join(args.case_dir, args.expected + "_bf16w", s + ".f32")
            if os.path.exists(p):
                e2, sc2, _, _ = stats(got, read_f32(p))
                extra = f"  [vs bf16-weight oracle {e2 / sc2:.2e}]"
        if args.mode.startswith("int8"):
            p = os.path.join(args.case_dir, args.expected, s + ".f32")
            e2, sc2, _, _ = stats(got, read_f32(p))
            extra = f"  [vs fp32 oracle {e2 / sc2:.2e}]"
        is_future = s.startswith("future_k")
        future_n += is_future
        future_ok += is_future and ok
        suspect = is_future and not ok and args.mode == "int8" and bad == 0 and err <= FLIP_MAX * scale
        flag = "ok  " if ok else "FLIP?" if suspect else "FAIL"
        nf = f" NON-FINITE x{bad}" if bad else ""
        print(f"  {flag} {s:18s} {str(shape):>14s} {err:10.3e} {scale:8.3f} {err / scale:10.3e}   {where}{nf}{extra}{flip}")
        if suspect:
            grid_flips.append(s)
        elif not ok:
            failed.append(s)
            first_bad = first_bad or s
    if grid_flips:
        if 2 * future_ok > future_n:
            print(f"  ok   {', '.join(grid_flips)}: a flip inside the query grid ({future_ok} of {future_n} future "
                  f"stages within the int8 bound)")
        else:
            print(f"  FAIL {', '.join(grid_flips)}: only {future_ok} of {future_n} future stages within the int8 bound")
            failed.extend(grid_flips)
            first_bad = first_bad or grid_flips[0]
    if args.actions:
        try:
            with open(args.actions) as f:
                acts = json.load(f)["actions"]
            H, A = case["H"], case["A"]
            if len(acts) != H or any(len(r) != A for r in acts):
                raise ValueError(f"expected {H} rows of {A} values")
            flat = array.array("f", [float(v) for r in acts for v in r])
            exp = read_f32(os.path.join(args.case_dir, args.expected + int8_suffix, "actions.f32"))
            err, scale, wi, bad = stats(flat, exp)
            sbound, spread_note = stage_bound(args, int8_suffix, "actions", exp, bound)
            ok, flip = verdict(flat, exp, args.mode, sbound, err, scale, bad)
            flip += spread_note
            print(f"  {'ok  ' if ok else 'FAIL'} {'ACTIONS.json':18s} {str([H, A]):>14s} {err:10.3e} {scale:8.3f} "
                  f"{err / scale:10.3e}{flip}")
            if not ok:
                failed.append("ACTIONS.json")
        except (OSError, ValueError, KeyError, TypeError) as e:
            print(f"  FAIL ACTIONS.json unreadable or misshaped: {e}")
            failed.append("ACTIONS.json")
    if failed:
        print(f"PARITY FAILED for {case['name']} ({args.mode}); first diverging stage: {first_bad or failed[0]}; "
              f"failing: {', '.join(failed)}")
        return 1
    print(f"parity OK for {case['name']} ({args.mode})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
