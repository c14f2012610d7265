#!/usr/bin/python3
"""int8 parity block by block, for a case deep enough that int8 roundings flip (the full-size case).

usage: /usr/bin/python3 int8_blocks.py CASE_DIR DUMP_DIR [--bf16-attention] [--threads N]

Why: an int8 file quantizes every activation row on the fly. An fp32 sum taken in another order moves a value by
1e-7 relative, and where that value sits within that distance of a rounding boundary its int8 code flips by one.
Over 32 encoder blocks of 256 x 1280 tokens thousands of values do, and each flip spreads through the attention to
every token. At full size two oracles that differ only in the order of their fp32 sums (make_case.py full_size:
expected_int8/ and the FAST_FLOAT = False variant) then land as far apart, stage for stage, as the runtime lands
from either, so the end-to-end comparison (compare.py) cannot tell exact arithmetic from merely close arithmetic.

What this checks instead: each encoder block alone, started from the runtime's own input to it (DUMP_DIR's
encoder_layers, lewam_ref.ijepa_encoder(forced=...)), and vision_proj from the runtime's fused tokens. Within one
block only the flips of that block remain. For every block it computes, from the same input,
  run  = the runtime's output against the oracle's (max|err| / max(1, max|oracle|), and the RMS relative error);
  f32  = the same block without any quantization against the oracle: the distance of arithmetic that does not
         quantize.
A block passes when rms(run) <= 0.5 x rms(f32). Flips move a block by a small fraction of that (measured on the
full-size case: at most 0.24, and 1e-7, fp32 rounding, in the blocks where nothing flipped); no quantization moves
it by 1.0 x, and int8 codes rounded toward zero instead of to nearest by 3.2-3.7 x (tests/parity/README.md,
"Full size"). The oracle itself, with its fp32 products reordered (reference BLAS instead of oneDNN), lands up to
3.4e-3 (max) from itself in single blocks.
Exit status 0 = every block passes; 1 = a block fails; 2 = bad input.
"""

import argparse
import json
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "reference"))
import lewam_ref as ref  # noqa: E402

RATIO = 0.5


def load(path, shape):
    if not os.path.exists(path):
        sys.exit(print(f"int8_blocks: missing {path}") or 2)
    a = np.fromfile(path, dtype="<f4")
    if a.size != int(np.prod(shape)):
        sys.exit(print(f"int8_blocks: {path} holds {a.size} values, want {shape}") or 2)
    return torch.from_numpy(a.reshape(shape).copy())


def errs(got, want):
    scale = max(1.0, float(want.abs().max()))
    d = (got.double() - want.double())
    return float(d.abs().max()) / scale, float(d.norm() / want.double().norm())


def run_oracle(ck, pix, forced, fused, int8, bf16_attention):
    ref.INT8, ref.BF16_ATTENTION = int8, bf16_attention and int8
    ref._i8_weights.clear()
    try:
        layers, _ = ref.ijepa_encoder(ck, pix, torch.float32, forced=forced)
        z0 = ref.mlp(fused, ref._t(ck.pred, torch.float32), "vision_proj", ref.qlinear)
    finally:
        ref.INT8, ref.BF16_ATTENTION = False, False
    return layers, z0


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("case")
    ap.add_argument("dump")
    ap.add_argument("--bf16-attention", action="store_true",
                    help="the dump ran its attention in bf16 (int8 files on avx512bf16 / neonbf16 without "
                         "--f32-attention): the oracle does too")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    with open(os.path.join(a.case, "case.json")) as f:
        c = json.load(f)
    L, P, E, D = c["L"], c["P"], c["E"], c["D"]
    torch.set_num_threads(a.threads)
    ref.FAST_MATMUL = True
    ck = ref.load_checkpoint(os.path.join(a.case, "ckpt"))
    imgs = [ref.load_png(os.path.join(a.case, n + ".png")) for n in ("head", "left", "right")]
    pix = ref.preprocess(ref.build_canvas(*imgs), ck.image_size)
    got_layers = load(os.path.join(a.dump, "encoder_layers.f32"), (L, P, E))
    got_fused = load(os.path.join(a.dump, "fused.f32"), (P, E))
    got_z0 = load(os.path.join(a.dump, "vision_tokens.f32"), (P, D))

    o_layers, o_z0 = run_oracle(ck, pix, got_layers, got_fused, True, a.bf16_attention)
    f_layers, f_z0 = run_oracle(ck, pix, got_layers, got_fused, False, a.bf16_attention)
    rows = [(f"block {i}", got_layers[i], o_layers[i], f_layers[i]) for i in range(L)]
    rows.append(("vision_proj", got_z0, o_z0, f_z0))

    attn = "bf16" if a.bf16_attention else "fp32"
    print(f"int8 block by block: {a.dump} against the oracle from the same inputs ({attn} attention); "
          f"pass: rms(run) <= {RATIO:g} x rms(f32)")
    print(f"  {'':16s} {'max run':>9s} {'max f32':>9s}   {'rms run':>9s} {'rms f32':>9s}   {'run/f32':>7s}")
    failed, worst = [], 0.0
    for name, got, want, f32 in rows:
        (mr, rr), (mf, rf) = errs(got, want), errs(f32, want)
        ok = rr <= RATIO * rf
        worst = max(worst, rr / rf)
        if not ok:
            failed.append(name)
        print(f"  {'ok  ' if ok else 'FAIL'} {name:11s} {mr:9.2e} {mf:9.2e}   {rr:9.2e} {rf:9.2e}   {rr / rf:7.3f}")
    if failed:
        print(f"INT8 BLOCKS FAILED: {', '.join(failed)}")
        return 1
    print(f"int8 blocks OK: {len(rows)} of {len(rows)}, worst rms(run) / rms(f32) {worst:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
