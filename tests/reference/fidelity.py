#!/usr/bin/env python3
"""int8 (and bf16) fidelity against the f32 model of the same weights, stage by stage.

usage: fidelity.py --export LEWAM_EXPORT --infer LEWAM_INFER --work DIR [--synthetic full|tiny] [--seed N]
                   [--outliers GAIN] [--smooth] [--threads N]

Exports the synthetic model as f32, bf16 and int8 (int8 with `--smooth` too when asked), runs lewam-infer on the
same three camera images, task and noise with --dump-stages, and prints for each stage the relative RMS error
||x - x_f32|| / ||x_f32|| and the max error over max|x_f32|, plus the int8/bf16 ratio of the action error (the
fidelity gate of docs/performance.md: int8 within 4x of bf16 on the plain model). Exit 1 when that gate fails
(plain model only; with --outliers it reports). Needs numpy and PIL (Debian python3-numpy, python3-pil).
"""
import argparse
import os
import subprocess
import sys

import numpy as np
from PIL import Image

STAGES = ["encoder_layers", "fused", "vision_tokens", "first_velocity", "normalized_actions", "actions"]


def run(cmd):
    p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    if p.returncode != 0:
        sys.exit(f"fidelity: {' '.join(cmd)} failed:\n{p.stdout.decode(errors='replace')[-2000:]}")


def load(d, s):
    return np.fromfile(os.path.join(d, s + ".f32"), dtype="<f4").astype(np.float64)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--export", required=True)
    ap.add_argument("--infer", required=True)
    ap.add_argument("--work", required=True)
    ap.add_argument("--synthetic", default="full", choices=("full", "tiny"))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--outliers", type=float, default=1.0)
    ap.add_argument("--smooth", action="store_true", help="also an int8 export with --smooth")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    os.makedirs(a.work, exist_ok=True)
    rng = np.random.default_rng(a.seed)
    imgs = []
    for name, (h, w) in (("head", (240, 320)), ("left", (240, 320)), ("right", (240, 320))):
        # smooth blobs plus texture: images whose features are not all alike
        y, x = np.mgrid[0:h, 0:w]
        base = np.stack([128 + 100 * np.sin(x / (17 + 9 * c) + y / (23 + 5 * c) + rng.uniform(0, 6)) for c in range(3)], -1)
        img = np.clip(base + rng.normal(0, 20, (h, w, 3)), 0, 255).astype(np.uint8)
        p = os.path.join(a.work, name + ".png")
        Image.fromarray(img, "RGB").save(p)
        imgs.append(p)
    variants = [("f32", ["--dtype", "f32"]), ("bf16", ["--dtype", "bf16"]), ("int8", ["--dtype", "int8"])]
    if a.smooth:
        variants.append(("int8_smooth", ["--dtype", "int8", "--smooth"]))
    out = {}
    for tag, args in variants:
        model = os.path.join(a.work, f"{tag}.lwm")
        cmd = [a.export, "--synthetic", a.synthetic, "--seed", str(a.seed), "-o", model] + args
        if a.outliers > 1:
            cmd += ["--synthetic-outliers", repr(a.outliers)]
        run(cmd)
        dump = os.path.join(a.work, "dump_" + tag)
        os.makedirs(dump, exist_ok=True)
        noise = os.path.join(a.work, "noise.f32")
        if not os.path.exists(noise):
            rng.standard_normal(32 * 14).astype("<f4").tofile(noise)  # both synthetic sizes: horizon 32, 14 joints
        run([a.infer, "--weights", model, "--head", imgs[0], "--left", imgs[1], "--right", imgs[2], "--task", "1",
             "--noise", noise, "--dump-stages", dump, "--threads", str(a.threads), "--backend", "cpu"])
        out[tag] = {s: load(dump, s) for s in STAGES}
        os.remove(model)
    ref = out["f32"]
    print(f"fidelity vs f32 ({a.synthetic} synthetic, seed {a.seed}, outlier gain {a.outliers:g}): "
          f"relative RMS error (max error / max|f32|)")
    tags = [t for t, _ in variants if t != "f32"]
    print(f"  {'stage':20s}" + "".join(f"{t:>26s}" for t in tags))
    res = {}
    for s in STAGES:
        r = ref[s]
        row = []
        for t in tags:
            d = out[t][s] - r
            rms = np.linalg.norm(d) / max(np.linalg.norm(r), 1e-30)
            mx = np.abs(d).max() / max(np.abs(r).max(), 1e-30)
            res[(t, s)] = rms
            row.append(f"{rms:12.3e} ({mx:9.2e})")
        print(f"  {s:20s}" + "".join(f"{c:>26s}" for c in row))
    ratio = res[("int8", "actions")] / max(res[("bf16", "actions")], 1e-30)
    print(f"int8 / bf16 action error: {ratio:.2f}x (gate on the plain model: <= 4x)")
    if a.smooth:
        print(f"smoothing: int8 action error {res[('int8', 'actions')]:.3e} -> {res[('int8_smooth', 'actions')]:.3e}")
    return 1 if a.outliers <= 1 and ratio > 4 else 0


if __name__ == "__main__":
    sys.exit(main())
