#!/usr/bin/python3
"""Check a .lwm written by lewam-export against the oracle, tensor by tensor, without running the runtime:
every weight (unpacked from PANEL16; bit-exact, bf16 = round-to-nearest-even of the checkpoint value), and every
precomputed table (fuse.weights, time.emb, rope.cos/sin, sched.*, action.mean/std) against the oracle's own
computation. This separates exporter bugs from runtime bugs.

usage: /usr/bin/python3 lwm_check.py CASE_DIR MODEL.lwm [--steps N --shift S]
       /usr/bin/python3 lwm_check.py CASE_DIR MODEL.lwm --export LEWAM_EXPORT [--dtype f32|bf16] [--emulator CMD]
                                                     (runs the export into MODEL.lwm first, with the same overrides)

The byte layout read here is runtime/format/include/lewam/format/file_layout.h (header 128 B, directory entries of
128 B: name[64], dtype u32, layout u32, ndim u32, crc u32, shape u64[4], offset u64, nbytes u64).
"""

import argparse
import json
import os
import struct
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import lewam_ref as ref  # noqa: E402


def read_lwm(path):
    with open(path, "rb") as f:
        data = f.read()
    if data[:8] != b"LEWAMLWM":
        raise ValueError(f"{path}: bad magic {data[:8]!r}")
    dir_off, dir_bytes = struct.unpack_from("<QQ", data, 32)
    (count,) = struct.unpack_from("<I", data, 48)
    assert dir_bytes == 128 * count, "directory size"
    out = {}
    for i in range(count):
        e = dir_off + 128 * i
        name = data[e:e + 64].split(b"\0", 1)[0].decode()
        dtype, layout, ndim, _crc = struct.unpack_from("<IIII", data, e + 64)
        shape = struct.unpack_from("<4Q", data, e + 80)[:ndim]
        off, nb = struct.unpack_from("<QQ", data, e + 112)
        raw = data[off:off + nb]
        if dtype == 0:
            vals = np.frombuffer(raw, dtype="<f4").astype(np.float32)
        elif dtype == 1:
            vals = ref.bf16_bits_to_f32(np.frombuffer(raw, dtype="<u2"))
        else:
            raise ValueError(f"{name}: dtype {dtype}")
        if layout == 1:  # PANEL16
            n, k = shape
            np_, kp = -(-n // 16) * 16, k + (k % 2)
            if dtype == 0:
                w = vals.reshape(np_ // 16, kp, 16).transpose(0, 2, 1).reshape(np_, kp)
            else:
                w = vals.reshape(np_ // 16, kp // 2, 16, 2).transpose(0, 2, 1, 3).reshape(np_, kp)
            pad = float(np.abs(w[n:, :]).max(initial=0.0)) + float(np.abs(w[:, k:]).max(initial=0.0))
            out[name] = (w[:n, :k].copy(), dtype, pad)
        else:
            out[name] = (vals.reshape(shape), dtype, 0.0)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("case_dir")
    ap.add_argument("model")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--shift", type=float, default=None)
    ap.add_argument("--export", default=None)
    ap.add_argument("--dtype", default="f32")
    ap.add_argument("--emulator", default="")
    args = ap.parse_args()
    if args.export:
        import shlex
        import subprocess
        cmd = shlex.split(args.emulator) + [args.export, os.path.join(args.case_dir, "ckpt"), "-o", args.model,
                                            "--dtype", args.dtype]
        if args.steps is not None:
            cmd += ["--steps", str(args.steps)]
        if args.shift is not None:
            cmd += ["--shift", repr(args.shift)]
        print("+ " + " ".join(cmd), flush=True)
        if subprocess.run(cmd).returncode != 0:
            print("FAIL: lewam-export failed")
            return 1
    if args.shift is None:
        args.shift = 1.0
    ck = ref.load_checkpoint(os.path.join(args.case_dir, "ckpt"))
    lwm = read_lwm(args.model)
    steps = ck.steps if args.steps is None else args.steps
    e, p = ck.enc, ck.pred
    want = {}  # name -> (array, is_matrix)
    E = ck.E
    want["enc.patch.w"] = (e["embeddings.patch_embeddings.projection.weight"].reshape(E, -1), True)
    want["enc.patch.b"] = (e["embeddings.patch_embeddings.projection.bias"], False)
    want["enc.pos"] = (e["embeddings.position_embeddings"][0], False)
    for l in range(ck.L):
        s = f"encoder.layer.{l}."
        a = f"attention.attention."
        want[f"enc.{l}.ln1.w"] = (e[s + "layernorm_before.weight"], False)
        want[f"enc.{l}.ln1.b"] = (e[s + "layernorm_before.bias"], False)
        want[f"enc.{l}.qkv.w"] = (np.concatenate([e[s + a + n + ".weight"] for n in ("query", "key", "value")]), True)
        want[f"enc.{l}.qkv.b"] = (np.concatenate([e[s + a + n + ".bias"] for n in ("query", "key", "value")]), False)
        want[f"enc.{l}.proj.w"] = (e[s + "attention.output.dense.weight"], True)
        want[f"enc.{l}.proj.b"] = (e[s + "attention.output.dense.bias"], False)
        want[f"enc.{l}.ln2.w"] = (e[s + "layernorm_after.weight"], False)
        want[f"enc.{l}.ln2.b"] = (e[s + "layernorm_after.bias"], False)
        want[f"enc.{l}.fc1.w"] = (e[s + "intermediate.dense.weight"], True)
        want[f"enc.{l}.fc1.b"] = (e[s + "intermediate.dense.bias"], False)
        want[f"enc.{l}.fc2.w"] = (e[s + "output.dense.weight"], True)
        want[f"enc.{l}.fc2.b"] = (e[s + "output.dense.bias"], False)
    want["enc.ln.w"] = (e["layernorm.weight"], False)
    want["enc.ln.b"] = (e["layernorm.bias"], False)
    if ck.fusion:
        want["fuse.weights"] = (torch.softmax(torch.from_numpy(p["vision_fuser.layer_logits"]), 0).numpy(), False)
        want["fuse.post.w"] = (p["vision_fuser.post_fusion_norm.weight"], False)
        want["fuse.post.b"] = (p["vision_fuser.post_fusion_norm.bias"], False)
    for short, up in (("vproj", "vision_proj"), ("aproj", "action_proj"), ("ahead", "action_head")):
        want[f"{short}.fc1.w"] = (p[up + ".net.0.weight"], True)
        want[f"{short}.fc1.b"] = (p[up + ".net.0.bias"], False)
        want[f"{short}.fc2.w"] = (p[up + ".net.3.weight"], True)
        want[f"{short}.fc2.b"] = (p[up + ".net.3.bias"], False)
    want["task_embed"] = (p["task_embed.weight"], False)
    sc = ref.flow_match_schedule(steps, args.shift)
    tp = {k: torch.from_numpy(v) for k, v in p.items() if k.startswith("time_embedder.")}
    rows = [ref.time_embed(tp, 0.0, torch.float32)] + [ref.time_embed(tp, float(t), torch.float32)
                                                       for t in sc.timesteps]
    want["time.emb"] = (torch.stack(rows).numpy(), False)
    for i in range(ck.depth):
        s = f"transformer.layers.{i}."
        want[f"pred.{i}.ada.w"] = (p[s + "adaLN_modulation.1.weight"], True)
        want[f"pred.{i}.ada.b"] = (p[s + "adaLN_modulation.1.bias"], False)
        want[f"pred.{i}.attn_ln.w"] = (p[s + "attn.norm.weight"], False)
        want[f"pred.{i}.attn_ln.b"] = (p[s + "attn.norm.bias"], False)
        want[f"pred.{i}.qkv.w"] = (p[s + "attn.to_qkv.weight"], True)
        want[f"pred.{i}.q_norm.w"] = (p[s + "attn.norm_q.weight"], False)
        want[f"pred.{i}.k_norm.w"] = (p[s + "attn.norm_k.weight"], False)
        want[f"pred.{i}.out.w"] = (p[s + "attn.to_out.0.weight"], True)
        want[f"pred.{i}.out.b"] = (p[s + "attn.to_out.0.bias"], False)
        want[f"pred.{i}.fc1.w"] = (p[s + "mlp.net.0.weight"], True)
        want[f"pred.{i}.fc1.b"] = (p[s + "mlp.net.0.bias"], False)
        want[f"pred.{i}.fc2.w"] = (p[s + "mlp.net.3.weight"], True)
        want[f"pred.{i}.fc2.b"] = (p[s + "mlp.net.3.bias"], False)
    want["pred.norm.w"] = (p["transformer.norm.weight"], False)
    want["pred.norm.b"] = (p["transformer.norm.bias"], False)
    pos = ref.position_ids(ck.P, ck.grid_w, ck.H)
    cos, sin = [], []
    for axis, d in enumerate(ck.split):  # one column per rotation pair: t pairs, then h, then w
        ang = torch.outer(pos[:, axis].to(torch.float32), ref.rope_inv_freq(d, ck.theta))
        cos.append(ang.cos())
        sin.append(ang.sin())
    want["rope.cos"] = (torch.cat(cos, 1).numpy(), False)
    want["rope.sin"] = (torch.cat(sin, 1).numpy(), False)
    want["sched.sigmas"] = (sc.sigmas.numpy(), False)
    want["sched.dt"] = (sc.dt.numpy(), False)
    want["sched.t"] = (sc.timesteps.numpy(), False)
    want["action.mean"] = (ck.mean, False)
    want["action.std"] = (ck.std, False)
    # the world model's tensors (the case checkpoints carry the upstream head and query tokens)
    want["future.mask_token"] = (p["mask_token"].reshape(-1), False)
    want["future.query_pos"] = (p["query_pos_embed"].reshape(ck.P, -1), False)
    want["future.head.fc1.w"] = (p["next_feature_head.net.0.weight"], True)
    want["future.head.fc1.b"] = (p["next_feature_head.net.0.bias"], False)
    want["future.head.fc2.w"] = (p["next_feature_head.net.3.weight"], True)
    want["future.head.fc2.b"] = (p["next_feature_head.net.3.bias"], False)
    gpos = torch.cat([ref.future_position_ids(ck.P, ck.grid_w, k) for k in range(1, ck.H + 1)], 0)
    cos, sin = [], []
    for axis, d in enumerate(ck.split):
        ang = torch.outer(gpos[:, axis].to(torch.float32), ref.rope_inv_freq(d, ck.theta))
        cos.append(ang.cos())
        sin.append(ang.sin())
    want["future.rope.cos"] = (torch.cat(cos, 1).numpy(), False)
    want["future.rope.sin"] = (torch.cat(sin, 1).numpy(), False)

    # tables computed (not copied) by the exporter get a float tolerance; copied tensors must be bit-exact
    computed_tol = {"fuse.weights": 1e-6, "time.emb": 1e-5, "rope.cos": 1e-6, "rope.sin": 1e-6,
                    "future.rope.cos": 1e-6, "future.rope.sin": 1e-6,
                    "sched.sigmas": 0.0, "sched.dt": 0.0, "sched.t": 0.0}
    failures = []
    worst_table = {}
    for name, (w, is_mat) in sorted(want.items()):
        if name not in lwm:
            failures.append(f"{name}: missing from the file")
            continue
        got, dtype, pad = lwm[name]
        w = np.asarray(w, dtype=np.float32)
        if tuple(got.shape) != tuple(w.shape):
            failures.append(f"{name}: shape {tuple(got.shape)} != expected {tuple(w.shape)}")
            continue
        if is_mat and dtype == 1:
            w = ref.round_bf16(w)
        elif dtype != 0:
            failures.append(f"{name}: stored as dtype {dtype}, expected f32 (only packed matrices may be bf16)")
            continue
        err = float(np.abs(got - w).max()) if w.size else 0.0
        tol = computed_tol.get(name, 0.0) * max(1.0, float(np.abs(w).max()))
        if name in computed_tol:
            worst_table[name] = err
        if err > tol:
            idx = np.unravel_index(int(np.abs(got - w).argmax()), w.shape)
            failures.append(f"{name}: max|err| {err:.3e} > {tol:.1e} at {list(idx)}: got {got[idx]:.8g} "
                            f"want {w[idx]:.8g}")
        if pad:
            failures.append(f"{name}: PANEL16 padding is not zero")
    extra = sorted(set(lwm) - set(want))
    print(f"lwm_check {os.path.basename(args.model)}: {len(want)} tensors compared, extra in file: {extra or 'none'}")
    print("  computed tables max|err|: " + ", ".join(f"{k} {v:.1e}" for k, v in sorted(worst_table.items())))
    for f in failures:
        print("FAIL:", f)
    if not failures:
        print("  every weight bit-exact (bf16 = RNE of the checkpoint value), every table within tolerance")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
