#!/usr/bin/python3
"""Cross-checks of the oracle's pieces against independent references, and its internal consistency.

usage: /usr/bin/python3 selftest.py              pieces: resize, norms, GELU, attention, schedule, RoPE, fusion, I/O
       /usr/bin/python3 selftest.py --case DIR   one case: cached vs full-sequence path, fp32 vs fp64 noise floor
"""

import argparse
import math
import os
import sys
import tempfile

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import lewam_ref as ref  # noqa: E402

failures = []


def check(label: str, err: float, tol: float) -> None:
    status = "ok  " if err <= tol else "FAIL"
    print(f"  {status} {label:60s} err {err:.2e} (tol {tol:.0e})")
    if err > tol:
        failures.append(label)


def maxabs(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64))))


def pieces() -> None:
    g = torch.Generator().manual_seed(7)
    print("antialiased bilinear resize: hand-written triangle filter vs torch F.interpolate(antialias=True)")
    for (h, w, oh, ow) in [(240, 320, 256, 320), (240, 320, 128, 160), (120, 160, 256, 320), (96, 128, 128, 160),
                           (300, 400, 256, 320), (384, 320, 224, 224), (384, 320, 56, 56), (384, 320, 42, 42),
                           (384, 320, 28, 28), (7, 5, 11, 3)]:
        x = torch.rand(3, h, w, generator=g)
        check(f"resize {h}x{w} -> {oh}x{ow}", maxabs(ref.resize_aa_manual(x, oh, ow), ref.resize_aa(x, oh, ow)), 1e-5)
    for n_in, n_out in [(240, 256), (240, 128), (384, 56), (320, 42)]:
        s = ref._aa_weights(n_in, n_out).sum(axis=1)
        check(f"triangle weights sum to 1 ({n_in} -> {n_out})", float(np.abs(s - 1).max()), 1e-12)

    print("norms and activations vs torch.nn.functional")
    x = torch.randn(5, 37, generator=g) * 3 + 1
    w, b = torch.randn(37, generator=g), torch.randn(37, generator=g)
    for eps in (1e-5, 1e-6, 1e-12):
        check(f"layer_norm affine eps {eps:g}", maxabs(ref.layer_norm(x, eps, w, b), F.layer_norm(x, (37,), w, b, eps)),
              1e-5)
        check(f"layer_norm no affine eps {eps:g}", maxabs(ref.layer_norm(x, eps), F.layer_norm(x, (37,), eps=eps)), 1e-5)
    xd = x.double().numpy()
    want = xd / np.sqrt((xd ** 2).mean(-1, keepdims=True) + 1e-6) * w.double().numpy()
    check("rms_norm vs float64 formula", maxabs(ref.rms_norm(x, w, 1e-6), want), 1e-5)
    check("exact GELU vs F.gelu(approximate='none')", maxabs(ref.gelu(x), F.gelu(x)), 1e-6)
    check("SiLU vs F.silu", maxabs(ref.silu(x), F.silu(x)), 1e-6)

    print("masked attention vs a float64 per-row loop")
    q, k, v = (torch.randn(2, 6, 8, generator=g) for _ in range(3))
    m = torch.tril(torch.ones(6, 6, dtype=torch.bool))
    m[:, :2] = True
    got = ref.attention(q, k, v, m).double().numpy()
    qd, kd, vd = q.double().numpy(), k.double().numpy(), v.double().numpy()
    want = np.zeros_like(got)
    for hh in range(2):
        for i in range(6):
            idx = [j for j in range(6) if m[i, j]]
            s = np.array([qd[hh, i] @ kd[hh, j] / math.sqrt(8) for j in idx])
            p = np.exp(s - s.max())
            p /= p.sum()
            want[hh, i] = sum(pj * vd[hh, j] for pj, j in zip(p, idx))
    check("attention with boolean mask", maxabs(got, want), 1e-5)

    print("FlowMatchEuler schedule, shift 1, 10 steps vs docs/model.md sections 8.1 / 8.2")
    sc = ref.flow_match_schedule(10, 1.0)
    spec_sigmas = [1.0, 0.889, 0.778, 0.667, 0.556, 0.445, 0.334, 0.223, 0.112, 0.001, 0.0]
    spec_t = [1000, 889, 778, 667, 556, 445, 334, 223, 112, 1]
    check("sigmas", maxabs(sc.sigmas.numpy(), np.float32(spec_sigmas)), 1.2e-7)
    check("timesteps sigma*1000", maxabs(sc.timesteps.numpy(), spec_t), 1e-4)
    check("dt[0..8] = -0.111, dt[9] = -0.001", maxabs(sc.dt.numpy(), [-0.111] * 9 + [-0.001]), 2e-7)
    check("dt[6] is -0.11099999 in fp32", abs(float(sc.dt[6]) - (-0.11099999)), 5e-9)
    bf = ref.round_bf16(sc.timesteps.numpy().astype(np.float32))
    check("bf16-rounded timesteps = 1000,888,776,668,556,444,334,223,112,1",
          maxabs(bf, [1000, 888, 776, 668, 556, 444, 334, 223, 112, 1]), 0)
    check("upstream fp32 (t/1000)*1000 == sigma*1000 (fp32)", maxabs(sc.upstream_model_t, sc.timesteps), 1e-4)
    sc4 = ref.flow_match_schedule(4, 1.0)
    check("4 steps: sigmas 1, 0.667, 0.334, 0.001, 0", maxabs(sc4.sigmas.numpy(), [1, 0.667, 0.334, 0.001, 0]), 1.2e-7)
    sc3 = ref.flow_match_schedule(3, 3.0)
    # shift 3: sigma_min on the training grid is 3*0.001/(1+2*0.001); both ends are shifted twice
    # (docs/model.md section 8.1)
    smin = 3 * np.float32(0.001) / (1 + 2 * np.float32(0.001))
    mid = (1.0 + smin) / 2
    check("shift 3, 3 steps: middle sigma = s*m/(1+(s-1)*m)", abs(float(sc3.sigmas[1]) - 3 * mid / (1 + 2 * mid)),
          1e-6)

    print("3D RoPE")
    for dh, want in [(64, (20, 22, 22)), (80, (26, 26, 28)), (96, (32, 32, 32)), (128, (42, 42, 44)),
                     (48, (16, 16, 16)), (20, (6, 6, 8)), (16, (4, 6, 6)), (26, (8, 8, 10)), (12, (4, 4, 4))]:
        check(f"split table dim_head {dh} -> {want}", 0.0 if ref.rope_split(dh) == want else 1.0, 0)
    try:
        ref.rope_split(21)
        check("odd dim_head rejected", 1.0, 0)
    except ValueError:
        check("odd dim_head rejected", 0.0, 0)
    split, theta = (6, 6, 8), 500.0
    pos = ref.position_ids(9, 3, 4)
    check("positions: patch 7 -> (0,2,1), action 2 -> (2,-1,-1)",
          0.0 if pos[7].tolist() == [0, 2, 1] and pos[11].tolist() == [2, -1, -1] else 1.0, 0)
    cos, sin = ref.rope_tables(pos, split, theta, torch.float32)
    x = torch.randn(2, 13, 20, generator=g)
    got = ref.rope_apply(x, cos, sin, split).double().numpy()
    want = np.zeros_like(got)
    xd = x.double().numpy()
    off = 0
    for axis, d in enumerate(split):
        half = d // 2
        inv = 1.0 / (theta ** (np.arange(0, d, 2) / d))
        for tkn in range(13):
            p = float(pos[tkn, axis])
            for j in range(half):
                a = p * inv[j]
                x0, x1 = xd[:, tkn, off + j], xd[:, tkn, off + j + half]
                want[:, tkn, off + j] = x0 * math.cos(a) - x1 * math.sin(a)
                want[:, tkn, off + j + half] = x1 * math.cos(a) + x0 * math.sin(a)
        off += d
    check("rotate-half per chunk vs per-pair float64 formula", maxabs(got, want), 1e-5)

    print("timestep embedding and AdaFuse")
    e0 = ref.timestep_embedding(0.0, torch.float32)
    check("TimeEmb sinusoid at t=0 is [1]*128 ++ [0]*128", maxabs(e0, [1.0] * 128 + [0.0] * 128), 0)
    e = ref.timestep_embedding(889.0, torch.float32).double().numpy()
    fr = np.exp(-math.log(10000) * np.arange(128) / 128)
    check("TimeEmb sinusoid at t=889, cos first", maxabs(e, np.concatenate([np.cos(889 * fr), np.sin(889 * fr)])),
          2e-4)
    L, E = 32, 24
    feats = [torch.randn(5, E, generator=g) for _ in range(L)]

    class _C:  # minimal checkpoint stand-in for fuse()
        fusion = True
        pred = {"vision_fuser.layer_logits": np.zeros((L, E), np.float32),
                "vision_fuser.post_fusion_norm.weight": np.ones(E, np.float32),
                "vision_fuser.post_fusion_norm.bias": np.zeros(E, np.float32)}
    _C.pred["vision_fuser.layer_logits"][-1] = math.log(0.8 * 31 / 0.2)
    got = ref.fuse(_C, feats, feats[-1], torch.float32)
    n = [ref.layer_norm(f, 1e-5) for f in feats]
    want = F.layer_norm(0.8 * n[-1] + sum(n[:-1]) / 155.0, (E,), eps=1e-5)
    check("initial logits: post-LN(0.8 n_last + sum n_l / 155)", maxabs(got, want), 1e-5)

    print("RTC guidance (Black et al. 2025): soft mask, guidance weight, one guided step")
    H, d, s = 12, 2, 7
    w = ref.rtc_prefix_weights(H, 10, d, s).double().numpy()
    want = np.zeros(H)
    want[:d] = 1.0
    for i in range(d, s):  # paper eq. 5 with the overlap ending at s: c_i = (s - i) / (s - d + 1)
        c_i = (s - i) / (s - d + 1)
        want[i] = c_i * (math.exp(c_i) - 1.0) / (math.e - 1.0)
    check("soft mask vs c_i (e^c_i - 1)/(e - 1), 1 before d, 0 from s", maxabs(w, want), 1e-7)
    check("soft mask is 0 past the target rows", maxabs(ref.rtc_prefix_weights(H, 4, 2, 9).numpy()[4:], 0), 0)
    check("soft mask with d = s: hard prefix", maxabs(ref.rtc_prefix_weights(H, H, 3, 3).numpy(),
                                                      [1.0] * 3 + [0.0] * 9), 0)
    err = 0.0
    for sig in (0.999, 0.889, 0.5, 0.223, 0.112, 0.01):
        # LeWAM sigma = 1 - tau; the closed form in sigma is (sigma^2 + (1-sigma)^2) / (sigma (1-sigma))
        closed = min(10.0, (sig * sig + (1 - sig) ** 2) / (sig * (1 - sig)))
        err = max(err, abs(ref.rtc_guidance_weight(1.0 - sig, 10.0) - closed))
    check("guidance weight min(beta, (1-tau)/tau / r^2) vs its closed form in sigma", err, 1e-9)
    check("guidance weight at tau = 0 and tau = 1 is beta (no NaN/Inf)",
          abs(ref.rtc_guidance_weight(0.0, 7.0) - 7.0) + abs(ref.rtc_guidance_weight(1.0, 7.0) - 7.0), 0)
    check("guidance weight minimum 2 at tau = 1/2", abs(ref.rtc_guidance_weight(0.5, 10.0) - 2.0), 1e-12)
    # One guided step from a state whose clean estimate misses the target: the estimate moves toward it by
    # dtau * g * W (velocity field held fixed), i.e. the correction has the right sign and size.
    y = torch.randn(H, 3, generator=g)
    a_tau = torch.randn(H, 3, generator=g)
    u = torch.randn(H, 3, generator=g)
    tau, dtau = 0.3, 0.1
    ww = ref.rtc_prefix_weights(H, H, d, s)
    u2 = ref.guided_velocity(u, a_tau, tau, y, ww, 10.0)
    a1_before = a_tau + (1 - tau) * u
    a1_after = (a_tau + dtau * u2) + (1 - tau - dtau) * u
    gw = ref.rtc_guidance_weight(tau, 10.0)
    check("guided step moves the clean estimate by dtau*g*W*(Y - A1)",
          maxabs(a1_after - a1_before, dtau * gw * ww[:, None] * (y - a1_before)), 1e-6)

    print("fast products (FAST_MATMUL: oneDNN, for the full-size case) vs the reference BLAS")
    g = torch.Generator().manual_seed(5)
    a = torch.randn(37, 300, generator=g)
    b = torch.randn(70, 300, generator=g)
    qa = torch.randint(-127, 128, (33, 5120), generator=g).to(torch.float32)
    qb = torch.randint(-127, 128, (40, 5120), generator=g).to(torch.float32)
    qa[0], qb[0] = 127.0, 127.0          # the largest sum an int8 product can reach: 127 * 127 * K
    qa[1], qb[1] = -127.0, 127.0
    # same-sign rows of unstructured values: sums far beyond 2^24 that fp32 rounds (off by 4 with K ranges of 2048)
    qa[2:6] = torch.randint(100, 128, (4, 5120), generator=g).to(torch.float32)
    qb[2:5] = torch.randint(100, 128, (3, 5120), generator=g).to(torch.float32)
    ha, hb = torch.randn(2, 9, 80, generator=g), torch.randn(2, 11, 80, generator=g)
    want_f32, want_i8, want_h = a @ b.t(), (qa.double() @ qb.double().t()).float(), ha @ hb.transpose(-1, -2)
    ref.FAST_MATMUL = True
    try:
        got_f32, got_i8, got_h = ref.mm_t(a, b), ref.mm_t_int(qa, qb), ref.mm_t(ha, hb)
    finally:
        ref.FAST_MATMUL = False
    check("fp32 product, oneDNN vs reference BLAS (rel)", maxabs(got_f32, want_f32) / float(want_f32.abs().max()), 1e-6)
    check("batched fp32 product (attention heads), oneDNN (rel)", maxabs(got_h, want_h) / float(want_h.abs().max()),
          1e-6)
    check("int8 product over K = 5120, oneDNN in K ranges vs fp64: exact", maxabs(got_i8, want_i8), 0)
    check("int8 product: the all-127 row reaches 127 * 127 * 5120", abs(float(got_i8[0, 0]) - 127 * 127 * 5120), 0)

    print("safetensors writer/reader and bf16 rounding")
    vals = np.array([1.0, 1.00390625, 1.01171875, -2.5, 3.14159265, 65504.0], dtype=np.float32)
    check("bf16 round-to-nearest-even (ties to even, carry into exponent)",
          maxabs(ref.round_bf16(vals), [1.0, 1.0, 1.015625, -2.5, 3.140625, 65536.0]), 0)
    with tempfile.TemporaryDirectory() as d:
        t = {"a.weight": np.random.default_rng(1).normal(size=(3, 5)).astype(np.float32), "b": vals[:4]}
        for dt, conv in (("F32", lambda a: a), ("BF16", ref.round_bf16), ("F16", lambda a: a.astype(np.float16))):
            p = os.path.join(d, f"x_{dt}.safetensors")
            ref.write_safetensors(p, t, dt)
            back = ref.read_safetensors(p)
            err = max(maxabs(back[k], np.asarray(conv(v), dtype=np.float32)) for k, v in t.items())
            check(f"safetensors round trip {dt}", err, 0)
            with open(p, "rb") as f:
                hl = int.from_bytes(f.read(8), "little")
            check(f"safetensors {dt} header length is a multiple of 8", float(hl % 8), 0)


def case(dir_: str) -> None:
    import json
    with open(os.path.join(dir_, "case.json")) as f:
        c = json.load(f)
    print(f"case {c['name']}: oracle self-consistency")
    ck = ref.load_checkpoint(os.path.join(dir_, "ckpt"))
    imgs = [ref.load_png(os.path.join(dir_, n + ".png")) for n in ("head", "left", "right")]
    noise = np.fromfile(os.path.join(dir_, "noise.f32"), dtype="<f4")
    a = ref.run_pipeline(ck, *imgs, c["task"], noise, path="cached")
    b = ref.run_pipeline(ck, *imgs, c["task"], noise, path="full")
    d64 = ref.run_pipeline(ck, *imgs, c["task"], noise, path="cached", dtype=torch.float64)
    for s in ("vision_tokens", "first_velocity", "normalized_actions", "actions"):
        scale = max(1.0, float(a[s].abs().max()))
        check(f"cached (5.4) vs full-sequence (4.5) {s}", float((a[s] - b[s]).abs().max()) / scale, 1e-5)
    for s in ref.STAGES:
        scale = max(1.0, float(d64[s].abs().max()))
        check(f"oracle fp32 vs fp64 {s} (noise floor)", float((a[s].double() - d64[s]).abs().max()) / scale, 1e-5)
    ref.FAST_MATMUL = True   # the products of the full-size case: oneDNN's fp32, the same rounding class
    try:
        fast = ref.run_pipeline(ck, *imgs, c["task"], noise, path="cached")
    finally:
        ref.FAST_MATMUL = False
    for s in ref.STAGES:
        scale = max(1.0, float(a[s].abs().max()))
        check(f"oracle fp32 with oneDNN products vs reference BLAS {s}", float((a[s] - fast[s]).abs().max()) / scale,
              1e-5)
    for s in ref.STAGES:  # the files on disk are this run
        exp = np.fromfile(os.path.join(dir_, "expected", s + ".f32"), dtype="<f4")
        check(f"expected/{s}.f32 reproduces", maxabs(exp, a[s].numpy().ravel()), 0)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default=None)
    args = ap.parse_args()
    if args.case:
        case(args.case)
    else:
        pieces()
    if failures:
        print(f"{len(failures)} check(s) FAILED: {failures}")
        return 1
    print("all checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
