#!/usr/bin/python3
"""Prove a parity case is sensitive: every tensor the inference path uses, every adaLN chunk, the stats, the task id
and the camera order must move some checked stage by at least 10x the fp32 parity tolerance, so a runtime that
ignores, swaps or mis-reads any of them fails parity. Tensors inference must NOT use (mask_token, query_pos_embed,
next_feature_head.*, and I-JEPA key biases, which softmax cancels) must leave every stage unchanged.

usage: /usr/bin/python3 sensitivity.py CASE_DIR
"""

import json
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import lewam_ref as ref  # noqa: E402

PARITY_TOL = 1e-4
NEED = 10 * PARITY_TOL


def rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max()) / max(1.0, float(b.abs().max()))


def stage_change(new: dict, base: dict) -> float:
    return max(rel(new[s], base[s]) for s in ref.STAGES if s in new)


def unused(name: str) -> bool:
    return (name in ("mask_token", "query_pos_embed") or name.startswith("next_feature_head.")
            or name.endswith("attention.attention.key.bias"))


def main() -> int:
    case_dir = sys.argv[1]
    with open(os.path.join(case_dir, "case.json")) as f:
        case = json.load(f)
    ck = ref.load_checkpoint(os.path.join(case_dir, "ckpt"))
    imgs = [ref.load_png(os.path.join(case_dir, n + ".png")) for n in ("head", "left", "right")]
    noise = np.fromfile(os.path.join(case_dir, "noise.f32"), dtype="<f4")
    task = case["task"]
    t0 = time.time()
    vis = ref.vision_stages(ck, *imgs)
    act = ref.action_stages(ck, vis["fused"], task, noise)
    base = {**vis, **act}
    g = np.random.default_rng(1234)
    failures, weakest = [], (1e9, "")

    def perturbed(a: np.ndarray) -> np.ndarray:
        rms = float(np.sqrt(np.mean(a.astype(np.float64) ** 2))) + 1e-3
        return (a + 0.25 * rms * g.standard_normal(a.shape)).astype(np.float32)

    def check(label: str, change: float, must_change: bool) -> None:
        nonlocal weakest
        if must_change:
            weakest = min(weakest, (change, label))
            if change < NEED:
                failures.append(f"{label}: changes the checked stages by only {change:.2e} (< {NEED:.0e})")
        elif change > 1e-5:
            failures.append(f"{label}: unused at inference but changes the output by {change:.2e}")

    pix = vis["encoder_input"]
    n_checked = 0
    for name in sorted(ck.enc):
        orig = ck.enc[name]
        ck.enc[name] = perturbed(orig)
        layers, last = ref.ijepa_encoder(ck, pix, torch.float32)
        new = {"encoder_layers": torch.stack(layers), "fused": ref.fuse(ck, layers, last, torch.float32)}
        ck.enc[name] = orig
        check("vision_encoder/" + name, stage_change(new, base), not unused(name))
        n_checked += 1
    for name in sorted(ck.pred):
        orig = ck.pred[name]
        ck.pred[name] = perturbed(orig)
        if name.startswith("vision_fuser."):
            layers = list(base["encoder_layers"].unbind(0))
            fused = ref.fuse(ck, layers, layers[-1], torch.float32)
            new = {"fused": fused, **ref.action_stages(ck, fused, task, noise)}
        else:
            new = ref.action_stages(ck, vis["fused"], task, noise)
        ck.pred[name] = orig
        check("predictor/" + name, stage_change(new, base), not unused(name))
        n_checked += 1
    D = ck.D
    for blk in sorted({0, ck.depth - 1}):
        key = f"transformer.layers.{blk}.adaLN_modulation.1.bias"
        for j, chunk in enumerate(("shift_msa", "scale_msa", "gate_msa", "shift_mlp", "scale_mlp", "gate_mlp")):
            orig = ck.pred[key]
            mod = orig.copy()
            mod[j * D:(j + 1) * D] += 0.2 * g.standard_normal(D).astype(np.float32)
            ck.pred[key] = mod
            new = ref.action_stages(ck, vis["fused"], task, noise)
            ck.pred[key] = orig
            check(f"block {blk} adaLN chunk {chunk}", stage_change(new, base), True)
    for what in ("mean", "std"):
        orig = getattr(ck, what)
        setattr(ck, what, orig + np.float32(0.1))
        new = ref.action_stages(ck, vis["fused"], task, noise)
        setattr(ck, what, orig)
        check(f"stats {what}", stage_change(new, base), True)
    nt = int(ck.pcfg["num_tasks"])
    new = ref.action_stages(ck, vis["fused"], (task + 1) % nt, noise)
    check(f"task id {task} -> {(task + 1) % nt}", stage_change(new, base), True)
    swapped = ref.vision_stages(ck, imgs[0], imgs[2], imgs[1])
    check("left/right cameras swapped", stage_change(swapped, base), True)
    swapped = ref.vision_stages(ck, imgs[1], imgs[0], imgs[2])
    check("head/left cameras swapped", stage_change(swapped, base), True)

    print(f"sensitivity of case {case['name']}: {n_checked} tensors + adaLN chunks + stats + task + cameras "
          f"in {time.time() - t0:.1f} s; weakest used item: {weakest[1]} ({weakest[0]:.2e})")
    for f in failures:
        print("FAIL:", f)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
