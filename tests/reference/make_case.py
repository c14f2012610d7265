#!/usr/bin/python3
"""Write one parity case: a random tiny LeWAM checkpoint in the upstream layout, camera PNGs, noise, and the
oracle's expected per-stage outputs.

usage: /usr/bin/python3 make_case.py CONFIG.json OUTDIR [--seed N]

OUTDIR/
  ckpt/model_index.json                                   diffusers pipeline index (infer_steps, action_dim, ...)
  ckpt/predictor/config.json                              LeWAMModel config (diffusers ConfigMixin style)
  ckpt/predictor/diffusion_pytorch_model.safetensors      upstream key names (docs/format.md section 5)
  ckpt/vision_encoder/config.json                         HF IJepaConfig
  ckpt/vision_encoder/model.safetensors                   HF IJepaModel key names (docs/format.md section 5)
  ckpt/scheduler/scheduler_config.json                    FlowMatchEulerDiscreteScheduler
  ckpt/stats/dataset_stats.json                           ["action"]["default"]["global_mean" / "global_std"]
  head.png left.png right.png                             8-bit RGB, 4:3
  noise.f32                                               raw LE f32 [H][A]
  task.txt                                                task id
  case.json                                               shapes and settings (read by compare.py)
  expected/*.f32, expected/ACTIONS.json                   oracle (fp32 weights exactly as stored)
  expected_bf16w/*.f32                                    oracle with the matrix weights rounded to bf16, i.e. what a
                                                          bf16 export that widens weights to fp32 should reproduce
  expected_int8/*.f32                                     oracle with the int8 fake quantization of an int8 export
                                                          (lewam_ref.qlinear: same scales, rounding, per-row scales)
  guided/<run>/{noise,target}.f32, expected_<run>/        RTC-guided runs (config "guided_runs"): the target is the
                                                          unguided chunk above shifted by `delay` rows (what the
                                                          previous chunk commits), sampled from a fresh noise draw
"""

import argparse
import json
import math
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import lewam_ref as ref  # noqa: E402

# Matrix weights the exporter stores in the file's weight dtype (model_config.h "W" tensors); everything else
# (biases, norms, tables, embeddings, the time embedder which is precomputed in f32) stays f32.
BF16_MATRIX_SUFFIXES_ENC = (
    "embeddings.patch_embeddings.projection.weight", "attention.attention.query.weight",
    "attention.attention.key.weight", "attention.attention.value.weight", "attention.output.dense.weight",
    "intermediate.dense.weight", "output.dense.weight",
)
BF16_MATRIX_PRED = (
    "vision_proj.net.0.weight", "vision_proj.net.3.weight", "action_proj.net.0.weight", "action_proj.net.3.weight",
    "action_head.net.0.weight", "action_head.net.3.weight",
    "next_feature_head.net.0.weight", "next_feature_head.net.3.weight",
)
BF16_MATRIX_PRED_BLOCK = ("adaLN_modulation.1.weight", "attn.to_qkv.weight", "attn.to_out.0.weight",
                          "mlp.net.0.weight", "mlp.net.3.weight")


def is_packed_matrix_enc(name: str) -> bool:
    return name.endswith(BF16_MATRIX_SUFFIXES_ENC)


def is_packed_matrix_pred(name: str) -> bool:
    return name in BF16_MATRIX_PRED or (name.startswith("transformer.layers.") and
                                        name.endswith(BF16_MATRIX_PRED_BLOCK))


class Rand:
    def __init__(self, seed: int):
        self.g = np.random.default_rng(seed)

    def lin(self, out, inp, gain=1.0):
        return self.g.normal(0.0, gain / math.sqrt(inp), (out, inp)).astype(np.float32)

    def vec(self, n, std=0.2, mean=0.0):
        return self.g.normal(mean, std, n).astype(np.float32)

    def lnw(self, n, spread=0.2):
        return (1.0 + self.g.uniform(-spread, spread, n)).astype(np.float32)

    def normal(self, shape, std=1.0):
        return self.g.normal(0.0, std, shape).astype(np.float32)


def encoder_tensors(r: Rand, enc: dict) -> dict:
    E, Fe, L, ps, S = enc["hidden"], enc["mlp"], enc["layers"], enc["patch_size"], enc["image_size"]
    Pe = (S // ps) ** 2
    t = {
        "embeddings.patch_embeddings.projection.weight":
            r.normal((E, 3, ps, ps), 1.5 / math.sqrt(3 * ps * ps)),
        "embeddings.patch_embeddings.projection.bias": r.vec(E, 0.3),
        "embeddings.position_embeddings": r.normal((1, Pe, E), 0.5),
        "layernorm.weight": r.lnw(E),
        "layernorm.bias": r.vec(E, 0.1),
    }
    for i in range(L):
        p = f"encoder.layer.{i}."
        t[p + "layernorm_before.weight"] = r.lnw(E)
        t[p + "layernorm_before.bias"] = r.vec(E, 0.1)
        for n in ("query", "key", "value"):
            t[p + f"attention.attention.{n}.weight"] = r.lin(E, E, 1.2)
            t[p + f"attention.attention.{n}.bias"] = r.vec(E, 0.2)
        t[p + "attention.output.dense.weight"] = r.lin(E, E, 0.8)
        t[p + "attention.output.dense.bias"] = r.vec(E, 0.1)
        t[p + "layernorm_after.weight"] = r.lnw(E)
        t[p + "layernorm_after.bias"] = r.vec(E, 0.1)
        t[p + "intermediate.dense.weight"] = r.lin(Fe, E, 1.0)
        t[p + "intermediate.dense.bias"] = r.vec(Fe, 0.2)
        t[p + "output.dense.weight"] = r.lin(E, Fe, 0.8)
        t[p + "output.dense.bias"] = r.vec(E, 0.1)
    return t


def predictor_tensors(r: Rand, cfg: dict) -> dict:
    enc, pr = cfg["encoder"], cfg["predictor"]
    E = enc["hidden"]
    D = pr["token_dim"] if pr["token_dim"] is not None else E
    I = pr["heads"] * pr["dim_head"]
    Fm, A, NT = pr["mlp"], pr["action_dim"], pr["num_tasks"]
    P = pr["grid_h"] * pr["grid_w"]
    L = enc["layers"]

    def mlp_t(name, din, dh, dout, g0=1.0, g3=1.0):
        return {f"{name}.net.0.weight": r.lin(dh, din, g0), f"{name}.net.0.bias": r.vec(dh, 0.2),
                f"{name}.net.3.weight": r.lin(dout, dh, g3), f"{name}.net.3.bias": r.vec(dout, 0.2)}

    t = {
        "task_embed.weight": r.normal((NT, D), 0.6),
        "time_embedder.net.0.weight": r.lin(4 * D, 256, 1.5),
        "time_embedder.net.0.bias": r.vec(4 * D, 0.3),
        "time_embedder.net.2.weight": r.lin(D, 4 * D, 1.0),
        "time_embedder.net.2.bias": r.vec(D, 0.2),
        "mask_token": r.normal((1, 1, D), 1.0),             # the world model's query tokens
        "query_pos_embed": r.normal((1, P, D), 0.02),
        "transformer.norm.weight": r.lnw(D),
        "transformer.norm.bias": r.vec(D, 0.1),
    }
    t.update(mlp_t("action_proj", A, 4 * D, D))
    t.update(mlp_t("vision_proj", E, 4 * D, D))
    t.update(mlp_t("action_head", D, 4 * D, A, 1.0, 1.0))
    t.update(mlp_t("next_feature_head", D, 4 * D, E))       # the world model's head
    for i in range(pr["depth"]):
        p = f"transformer.layers.{i}."
        bias = r.vec(6 * D, 0.3)
        bias[2 * D:3 * D] += 0.5   # gate_msa: clearly non-zero (upstream zero-inits it; a trained model is not zero)
        bias[5 * D:6 * D] += 0.5   # gate_mlp
        t[p + "adaLN_modulation.1.weight"] = r.lin(6 * D, D, 0.6)
        t[p + "adaLN_modulation.1.bias"] = bias
        t[p + "attn.norm.weight"] = r.lnw(D)
        t[p + "attn.norm.bias"] = r.vec(D, 0.1)
        t[p + "attn.to_qkv.weight"] = r.lin(3 * I, D, 1.0)
        t[p + "attn.norm_q.weight"] = r.lnw(I, 0.3)
        t[p + "attn.norm_k.weight"] = r.lnw(I, 0.3)
        t[p + "attn.to_out.0.weight"] = r.lin(D, I, 0.8)
        t[p + "attn.to_out.0.bias"] = r.vec(D, 0.1)
        t[p + "mlp.net.0.weight"] = r.lin(Fm, D, 1.0)
        t[p + "mlp.net.0.bias"] = r.vec(Fm, 0.2)
        t[p + "mlp.net.3.weight"] = r.lin(D, Fm, 0.8)
        t[p + "mlp.net.3.bias"] = r.vec(D, 0.1)
    if pr["fusion"]:
        logits = r.normal((L, E), 1.0)
        logits[-1] += 1.0
        t["vision_fuser.layer_logits"] = logits
        t["vision_fuser.post_fusion_norm.weight"] = r.lnw(E)
        t["vision_fuser.post_fusion_norm.bias"] = r.vec(E, 0.1)
    return t


def camera_image(r: Rand, h: int, w: int, kind: int) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    y, x = yy / h, xx / w
    if kind == 0:
        R = 0.5 + 0.5 * np.sin(2 * np.pi * (3 * x + 1.5 * y))
        G = y
        B = ((xx // 8 + yy // 8) % 2).astype(np.float32) * 0.8 + 0.1
    elif kind == 1:
        R = ((xx // 5) % 2).astype(np.float32)
        G = 0.5 + 0.5 * np.cos(2 * np.pi * 5 * y)
        B = 1.0 - x
    else:
        R = np.clip(np.hypot(x - 0.4, y - 0.6) * 1.8, 0, 1)
        G = 0.5 + 0.5 * np.sin(2 * np.pi * 7 * x * y)
        B = ((yy // 3) % 2).astype(np.float32) * 0.7
    img = np.stack([R, G, B], axis=-1)
    for _ in range(6):  # a few solid rectangles with random colours
        y0, x0 = r.g.integers(0, h - 4), r.g.integers(0, w - 4)
        y1, x1 = min(h, y0 + r.g.integers(4, h // 3 + 5)), min(w, x0 + r.g.integers(4, w // 3 + 5))
        img[y0:y1, x0:x1] = r.g.uniform(0, 1, 3)
    img = img + r.g.normal(0, 0.03, img.shape)
    return np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)


def write_f32(path: str, t: torch.Tensor) -> None:
    np.ascontiguousarray(t.detach().to(torch.float32).numpy()).astype("<f4").tofile(path)


def write_expected(d: str, stages: dict, futures: bool = False) -> None:
    """The stages of ref.STAGES; with futures also the world model's: observed.f32 (the encoder's final LN output,
    what observed_features returns) and future_k{K}.f32 for each offset the oracle computed."""
    os.makedirs(d, exist_ok=True)
    for s in ref.STAGES:
        write_f32(os.path.join(d, s + ".f32"), stages[s])
    if futures:
        write_f32(os.path.join(d, "observed.f32"), stages["encoder_layers"][-1])
        for name, t in stages.items():
            if name.startswith("future_k"):
                write_f32(os.path.join(d, name + ".f32"), t)
    with open(os.path.join(d, "ACTIONS.json"), "w") as f:
        json.dump({"actions": stages["actions"].tolist()}, f)


def rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max()) / max(1.0, float(b.abs().max()))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("config")
    ap.add_argument("outdir")
    ap.add_argument("--seed", type=int, default=None)
    args = ap.parse_args()
    with open(args.config) as f:
        cfg = json.load(f)
    seed = cfg.get("seed", 1) if args.seed is None else args.seed
    r = Rand(seed)
    enc, pr = cfg["encoder"], cfg["predictor"]
    E = enc["hidden"]
    D = pr["token_dim"] if pr["token_dim"] is not None else E
    H = pr["action_block_size"] * pr["num_transition"]
    A = pr["action_dim"]
    P = pr["grid_h"] * pr["grid_w"]
    S, ps = enc["image_size"], enc["patch_size"]
    assert (S // ps) ** 2 == P and S % ps == 0, "encoder grid must give context_length tokens"
    assert pr["heads"] * pr["dim_head"] > 0 and enc["hidden"] % enc["heads"] == 0
    ref.rope_split(pr["dim_head"])  # rejects invalid head dims early

    out = args.outdir
    ck = os.path.join(out, "ckpt")
    # "full_size": the real model's sizes (configs/full_size.json, the parity-full target): the products go through
    # oneDNN on two threads (lewam_ref.FAST_MATMUL), and only the expected sets the full-size tests compare are
    # written (expected, expected_bf16w, expected_int8, expected_int8_bf16attn, expected_int8_alt); the oracle's
    # self-checks (cached vs full sequence, smoothing, the world model's mask and offset moves) are the tiny configs'.
    full_size = bool(cfg.get("full_size"))
    extra_sets = ("../expected_int8_alt",) if full_size else (
        "../expected_smooth", "../expected_smooth_int8", "../expected_smooth_int8_bf16attn")
    for sub in ("predictor", "vision_encoder", "scheduler", "stats", "../expected", "../expected_bf16w",
                "../expected_int8", "../expected_int8_bf16attn", "../run") + extra_sets:
        os.makedirs(os.path.normpath(os.path.join(ck, sub)), exist_ok=True)

    enc_t = encoder_tensors(r, enc)
    pred_t = predictor_tensors(r, cfg)
    ref.write_safetensors(os.path.join(ck, "vision_encoder", "model.safetensors"), enc_t,
                          cfg.get("encoder_dtype", "F32"))
    ref.write_safetensors(os.path.join(ck, "predictor", "diffusion_pytorch_model.safetensors"), pred_t,
                          cfg.get("predictor_dtype", "F32"))

    model_index = {
        "_class_name": "LeWAMPipeline", "_diffusers_version": "0.35.2",
        "action_dim": A, "action_horizon": H, "encoder_type": "ijepa", "infer_steps": cfg["steps"],
        "predictor": ["lewam", "LeWAMModel"],
        "scheduler": ["diffusers", "FlowMatchEulerDiscreteScheduler"],
        "vision_encoder": ["transformers", "IJepaModel"],
    }
    pcfg = {
        "_class_name": "LeWAMModel", "_diffusers_version": "0.35.2",
        "action_block_size": pr["action_block_size"], "num_transition": pr["num_transition"],
        "depth": pr["depth"], "heads": pr["heads"], "dim_head": pr["dim_head"], "input_dim": E,
        "token_dim": pr["token_dim"], "vision_hidden_dim": D, "action_hidden_dim": D,
        "vision_mlp_dim": pr["mlp"], "action_mlp_dim": pr["mlp"], "dropout": 0.0,
        "gradient_checkpointing": False, "num_tasks": pr["num_tasks"], "context_length": P,
        "grid_h": pr["grid_h"], "grid_w": pr["grid_w"], "rope_theta": pr["rope_theta"], "action_dim": A,
        "vision_feature_fusion_enabled": bool(pr["fusion"]),
        "vision_feature_fusion_num_layers": enc["layers"] if pr["fusion"] else 0,
        "vision_feature_fusion_initial_final_weight": 0.8,
    }
    vcfg = {
        "architectures": ["IJepaModel"], "attention_probs_dropout_prob": 0.0, "hidden_act": "gelu",
        "hidden_dropout_prob": 0.0, "hidden_size": E, "image_size": S, "initializer_range": 0.02,
        "intermediate_size": enc["mlp"], "model_type": "ijepa", "num_attention_heads": enc["heads"],
        "num_channels": 3, "num_hidden_layers": enc["layers"], "patch_size": ps, "pooler_act": "tanh",
        "pooler_output_size": E, "qkv_bias": True, "torch_dtype": "float32", "transformers_version": "4.57.6",
    }
    if enc.get("layer_norm_eps") is not None:   # absent -> HF default 1e-12 (exercised by one config)
        vcfg["layer_norm_eps"] = enc["layer_norm_eps"]
    scfg = {
        "_class_name": "FlowMatchEulerDiscreteScheduler", "_diffusers_version": "0.35.2",
        "base_image_seq_len": 256, "base_shift": 0.5, "invert_sigmas": False, "max_image_seq_len": 4096,
        "max_shift": 1.15, "num_train_timesteps": 1000, "shift": cfg.get("stored_shift", 1.0),
        "shift_terminal": None, "stochastic_sampling": False, "time_shift_type": "exponential",
        "use_beta_sigmas": False, "use_dynamic_shifting": False, "use_exponential_sigmas": False,
        "use_karras_sigmas": False,
    }
    mean = r.vec(A, 0.5)
    std = r.g.uniform(0.2, 1.5, A).astype(np.float32)
    if cfg.get("zero_std_index") is not None:
        std[cfg["zero_std_index"]] = 0.0      # must be clipped to 1e-6
    stats = {"action": {"default": {"global_mean": [float(v) for v in mean],
                                    "global_std": [float(v) for v in std]}}}
    for path, obj in ((os.path.join(ck, "model_index.json"), model_index),
                      (os.path.join(ck, "predictor", "config.json"), pcfg),
                      (os.path.join(ck, "vision_encoder", "config.json"), vcfg),
                      (os.path.join(ck, "scheduler", "scheduler_config.json"), scfg),
                      (os.path.join(ck, "stats", "dataset_stats.json"), stats)):
        with open(path, "w") as f:
            json.dump(obj, f, indent=2)

    from PIL import Image
    ih, iw = cfg["camera_hw"]
    for kind, name in enumerate(("head", "left", "right")):
        Image.fromarray(camera_image(r, ih, iw, kind), "RGB").save(os.path.join(out, name + ".png"))
    noise = r.g.standard_normal((H, A)).astype(np.float32)
    noise.astype("<f4").tofile(os.path.join(out, "noise.f32"))
    task = int(cfg["task"])
    with open(os.path.join(out, "task.txt"), "w") as f:
        f.write(f"{task}\n")

    # --- oracle, run from the files just written (the same bytes the exporter reads) ---
    if full_size:
        ref.FAST_MATMUL = True
        torch.set_num_threads(int(cfg.get("threads", 2)))
    ckpt = ref.load_checkpoint(ck)
    imgs = [ref.load_png(os.path.join(out, n + ".png")) for n in ("head", "left", "right")]
    st = ref.run_pipeline(ckpt, *imgs, task, noise, path="cached", world_model=True)
    full = None if full_size else ref.run_pipeline(ckpt, *imgs, task, noise, path="full")
    write_expected(os.path.join(out, "expected"), st, futures=True)

    bf = ref.load_checkpoint(ck)
    bf.enc = {k: (ref.round_bf16(v) if is_packed_matrix_enc(k) else v) for k, v in bf.enc.items()}
    bf.pred = {k: (ref.round_bf16(v) if is_packed_matrix_pred(k) else v) for k, v in bf.pred.items()}
    st_bf = ref.run_pipeline(bf, *imgs, task, noise, path="cached", world_model=True)
    write_expected(os.path.join(out, "expected_bf16w"), st_bf, futures=True)

    # int8 files: the oracle with the same fake quantization (lewam_ref.qlinear), expected_int8/; with the bf16
    # attention of the paths that multiply bf16 natively, expected_int8_bf16attn/; exported with --smooth, the oracle
    # smoothing the checkpoint as the exporter does, expected_smooth_int8{,_bf16attn}/ (expected_smooth/ is the fp32
    # oracle, which smoothing does not change beyond rounding)
    int8_sets = [("expected_int8", ckpt)]
    if not full_size:
        sm = ref.load_checkpoint(ck)
        ref.smooth_checkpoint(sm)
        write_expected(os.path.join(out, "expected_smooth"), st)
        int8_sets.append(("expected_smooth_int8", sm))
    for name, model in int8_sets:
        for suffix, bf16_attention in (("", False), ("_bf16attn", True)):
            ref.INT8, ref.BF16_ATTENTION = True, bf16_attention
            try:
                st_q = ref.run_pipeline(model, *imgs, task, noise, path="cached", world_model=model is ckpt)
            finally:
                ref.INT8, ref.BF16_ATTENTION = False, False
            write_expected(os.path.join(out, name + suffix), st_q, futures=model is ckpt)

    # Full size: a second int8 oracle whose fp32 products take another summation order (the reference BLAS instead of
    # oneDNN; its integer products are the same exact sums), expected_int8_alt/: how far two valid orders land apart
    # once int8 roundings flip and the flips cascade (compare.py's spread rule, tests/parity/int8_blocks.py).
    if full_size:
        ref.INT8, ref.FAST_FLOAT = True, False
        try:
            st_alt = ref.run_pipeline(ckpt, *imgs, task, noise, path="cached", world_model=True)
        finally:
            ref.INT8, ref.FAST_FLOAT = False, True
        write_expected(os.path.join(out, "expected_int8_alt"), st_alt, futures=True)

    # Extra expected sets for exporter overrides (lewam-export --steps N --shift S): expected_<name>/
    extras = {"smooth": {"export_args": ["--smooth"]}}  # int8 only (parity.C.int8_smooth)
    for ex in cfg.get("extra_runs", []):
        st_x = ref.action_stages(ckpt, st["fused"], task, noise, steps=ex["steps"], shift=ex["shift"])
        write_expected(os.path.join(out, "expected_" + ex["name"]), {**st, **st_x})
        extras[ex["name"]] = {"steps": ex["steps"], "shift": ex["shift"],
                              "export_args": ["--steps", str(ex["steps"]), "--shift", repr(float(ex["shift"]))]}

    # RTC-guided runs: the previous chunk is the unguided expected chunk; the next inference starts `delay` actions
    # later, so its row k should agree with the previous chunk's row k + delay (target rows = H - delay). Its noise
    # comes from a generator of its own so the files above do not depend on which runs a config asks for.
    guided, guided_report = {}, []
    for gi, gr in enumerate(cfg.get("guided_runs", [])):
        name, d, s_h = gr["name"], int(gr["delay"]), int(gr["execution_horizon"])
        beta = gr.get("max_guidance_weight")
        prev = st["actions"].detach().numpy().astype(np.float32)
        target = np.ascontiguousarray(prev[d:])
        assert target.shape[0] >= 1, f"guided run {name}: delay {d} leaves no target rows (H = {H})"
        g_noise = np.random.default_rng([seed, 7001 + gi]).standard_normal((H, A)).astype(np.float32)
        gdir = os.path.join(out, "guided", name)
        os.makedirs(gdir, exist_ok=True)
        g_noise.astype("<f4").tofile(os.path.join(gdir, "noise.f32"))
        target.astype("<f4").tofile(os.path.join(gdir, "target.f32"))
        gd = ref.Guidance(target, d, s_h, ref.MAX_GUIDANCE_WEIGHT_DEFAULT if beta is None else float(beta))
        st_g = ref.action_stages(ckpt, st["fused"], task, g_noise, guidance=gd)
        full_g = ref.action_stages(ckpt, st["fused"], task, g_noise, guidance=gd, path="full")
        plain = ref.action_stages(ckpt, st["fused"], task, g_noise)
        write_expected(os.path.join(out, "expected_" + name), {**st, **st_g})
        st_gbf = ref.action_stages(bf, st_bf["fused"], task, g_noise, guidance=gd)
        write_expected(os.path.join(out, "expected_" + name + "_bf16w"), {**st_bf, **st_gbf})
        guided[name] = {"delay": d, "execution_horizon": s_h, "max_guidance_weight": beta,
                        "target_rows": int(target.shape[0]), "noise": f"guided/{name}/noise.f32",
                        "target": f"guided/{name}/target.f32",
                        "weights": [float(v) for v in st_g["guidance_weights"]]}
        # The guidance must pull the committed rows toward the target: a self-check of the oracle's sign.
        tgt = torch.from_numpy(target)
        dg = float((st_g["actions"][:d] - tgt[:d]).abs().max())
        du = float((plain["actions"][:d] - tgt[:d]).abs().max())
        # ... and the parity test must notice a runtime that gets d, s or the cap slightly wrong: each variant must
        # move the chunk by >= 10x the f32 bound.
        variants = {"cap x0.9": ref.Guidance(target, d, s_h, gd.max_guidance_weight * 0.9)}
        if d > 0:
            variants["delay - 1"] = ref.Guidance(target, d - 1, s_h, gd.max_guidance_weight)
        if s_h - 1 >= d and min(s_h, target.shape[0]) > d:
            variants["horizon - 1"] = ref.Guidance(target, d, s_h - 1, gd.max_guidance_weight)
        moved = {k: rel(ref.action_stages(ckpt, st["fused"], task, g_noise, guidance=v)["normalized_actions"],
                        st_g["normalized_actions"]) for k, v in variants.items()}
        guided_report.append((name, rel(full_g["normalized_actions"], st_g["normalized_actions"]), dg, du, moved))

    sched = ref.flow_match_schedule(ckpt.steps, 1.0)
    case = {
        "name": cfg["name"], "seed": seed, "task": task, "steps": ckpt.steps, "shift": 1.0,
        "fusion": bool(pr["fusion"]), "L": enc["layers"], "Pe": P, "E": E, "P": P, "D": D, "H": H, "A": A,
        "S": S, "camera_hw": [ih, iw],
        "shapes": {"encoder_input": [3, S, S], "encoder_layers": [enc["layers"], P, E], "fused": [P, E],
                   "vision_tokens": [P, D], "first_velocity": [H, A], "normalized_actions": [H, A],
                   "actions": [H, A]},
        "sigmas": [float(v) for v in sched.sigmas], "timesteps": [float(v) for v in sched.timesteps],
        "rope_split": list(ckpt.split),
        "future_offsets": ref.future_offsets(H),
        "extra_runs": extras,
        "guided_runs": guided,
    }
    with open(os.path.join(out, "case.json"), "w") as f:
        json.dump(case, f, indent=2)

    # --- report: oracle self-consistency, scale of each stage, and the expected bf16 effect ---
    ok = True
    print(f"case {cfg['name']} -> {out}")
    print(f"  E={E} D={D} heads={pr['heads']}x{pr['dim_head']} split={ckpt.split} depth={pr['depth']} "
          f"P={P} grid={pr['grid_h']}x{pr['grid_w']} H={H} A={A} steps={ckpt.steps} fusion={pr['fusion']} "
          f"enc_eps={ckpt.enc_eps:g}")
    for s in ("first_velocity", "normalized_actions", "actions") if full is not None else ():
        e = rel(full[s], st[s])
        print(f"  cached vs full-sequence {s:20s} rel err {e:.2e}")
        ok &= e <= 1e-5
    for s in ref.STAGES:
        print(f"  {s:20s} max|x| {float(st[s].abs().max()):8.3f}  bf16-weight effect (rel) "
              f"{rel(st_bf[s], st[s]):.2e}")
    for name, e, dg, du, moved in guided_report:
        print(f"  guided {name}: cached vs full rel err {e:.2e}; rows < d: max|a - target| {dg:.3f} guided, "
              f"{du:.3f} unguided; a wrong " + ", ".join(f"{k} moves it by {m:.1e}" for k, m in moved.items()))
        ok &= e <= 1e-5
        for k, m in moved.items():
            if m < 1e-3:
                print(f"FAIL: guided run {name}: a runtime with {k} would pass parity (moves {m:.1e})",
                      file=sys.stderr)
                ok = False
        if not dg < 0.5 * du:
            print(f"FAIL: guided run {name} does not pull the committed rows toward the target", file=sys.stderr)
            ok = False
    # World model: the grid at offset k must not see clean actions >= k (the mask, exactly), and a runtime with the
    # grid's RoPE offset or its clean-action window off by one must fail parity (>= 10x the f32 bound).
    pred = ref.Predictor(ckpt)
    z0, xs = st["vision_tokens"], st["normalized_actions"]
    for k in ref.future_offsets(H) if not full_size else ():
        base = pred.predict_future(z0, xs, task, k)
        ok &= rel(base, st[f"future_k{k}"]) == 0.0
        msg = []
        if k < H:
            bumped = xs.clone()
            bumped[k:] += 1.0
            leak = rel(pred.predict_future(z0, bumped, task, k), base)
            msg.append(f"clean rows >= k change it by {leak:.1e}")
            ok &= leak == 0.0
        moves = {}
        for name, kw in (("rope offset - 1", {"rope_offset": k - 1}), ("rope offset + 1", {"rope_offset": k + 1}),
                         ("sees k - 1 actions", {"seen": k - 1}), ("sees k + 1 actions", {"seen": k + 1})):
            if kw.get("seen", 1) < 0 or kw.get("seen", 0) > H:
                continue
            moves[name] = rel(pred.predict_future(z0, xs, task, k, **kw), base)
        weak = {n: m for n, m in moves.items() if m < 1e-3}
        msg.append(", ".join(f"{n} moves it by {m:.1e}" for n, m in moves.items()))
        print(f"  future k={k}: max|x| {float(base.abs().max()):.3f}; " + "; ".join(msg))
        if weak:
            print(f"FAIL: future k={k}: a runtime with {', '.join(weak)} would pass parity", file=sys.stderr)
            ok = False
    drift = st["normalized_actions"] - torch.from_numpy(noise)
    print(f"  |x_final - noise| max {float(drift.abs().max()):.3f}, |noise| max {float(np.abs(noise).max()):.3f}")
    if not ok:
        print("FAIL: the oracle's cached and full-sequence paths disagree", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
