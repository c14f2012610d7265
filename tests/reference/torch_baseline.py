#!/usr/bin/python3
"""PyTorch baseline of the LeWAM inference path (full size by default): a benchmark, not a test.

usage: /usr/bin/python3 torch_baseline.py [--tiny] [--threads N] [--iterations N] [--warmup N] [--json]
                                          [--precision autocast|bf16|int8] [--work upstream|runtime] [--seed N] [--task N]
       /usr/bin/python3 torch_baseline.py --verify
       /usr/bin/python3 torch_baseline.py --compare LEWAM_JSON TORCH_JSON [--compare LEWAM_JSON TORCH_JSON ...]

One chunk = three 240x320 camera images -> triplet canvas -> I-JEPA encoder (every block captured) -> AdaFuse ->
vision_proj -> predictor prefill (vision K/V cached) -> 10 Euler steps over the 32 action tokens only -> de-normalised
actions, in PyTorch eager (Debian python3-torch 1.13) under torch.inference_mode(), with the random weights of the
real sizes (I-JEPA ViT-H/14 + the 12-block predictor, docs/model.md section 1.2). The forward uses the native ops the
upstream code calls (F.linear, F.layer_norm, F.gelu, F.silu, softmax; torch 1.13 has no scaled_dot_product_attention
nor nn.RMSNorm, so both are written out as upstream's math) and the config, RoPE, schedule and preprocessing helpers
of the parity oracle (lewam_ref.py). The oracle's own ops are written out for clarity, not speed, so they are not
used for the timed forward.

Precision (--precision):
  autocast (default)  matrix weights (every Linear and the patch conv) stored in bf16 (what autocast's weight cache
                      would hold; the same bytes as a bf16 weight file), every other parameter and the activations in
                      fp32, everything under torch.autocast("cpu", dtype=torch.bfloat16): the matmuls run in bf16
                      (oneDNN), norms, softmax inputs from fp32 tensors, residual adds and the Euler update in fp32.
                      torch 1.13's CPU autocast has no fp32 rule for layer_norm, so its input is cast to fp32 by hand.
  bf16                the whole model in bf16, as upstream deploys it (LeWAMPipeline.from_pretrained(...,
                      torch_dtype=torch.bfloat16)): bf16 activations everywhere, still under autocast.
  int8                PyTorch's own dynamic int8: every Linear through torch.ops.quantized.linear_dynamic (per-channel
                      int8 weights, dynamic activations, onednn), the rest fp32 without autocast.
Work (--work):
  upstream (default)  what upstream's cached path (CachedActionPredictor) computes: the adaLN modulation of every
                      block from the per-token conditioning (6D outputs for each of the P or H tokens) and the time
                      embedder at every step, the last prefill block run completely, and the K/V concatenated per
                      step. Upstream's GPU-only padding (action queries padded to P + H rows, the FFN down-projection
                      to 96 rows, for an SM90 kernel choice; the padded rows are discarded) is not done: only the
                      32 action tokens run per step.
  runtime             the work the C++ runtime does (the FLOPs lewam-bench counts): modulations computed once per
                      task id (the first chunk, i.e. the warm-up, pays for them), the last prefill block stops after
                      its K/V.
Both keep the vision K/V across the Euler steps.

Output: per chunk and per stage (preprocess, encoder_fuse = encoder + AdaFuse, vision_proj, prefill, euler_step =
one step, total) the median and the minimum over the timed chunks; --json prints the same as one JSON object.
No time is asserted. --tiny runs the tiny synthetic config (lewam-export --synthetic tiny's sizes) to check the code
path quickly. --verify checks the forward itself on the tiny config against the parity oracle (lewam_ref.py,
fp32): the fp32 forward to 1e-4 and both bf16 precisions to 5e-2 relative (the parity tests' bounds); exit 1 when
a bound is missed. --compare prints the table of toolchain/bench-vs-torch.sh from the two programs' --json files.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import lewam_ref as ref  # noqa: E402  (sets one thread at import; main() sets --threads afterwards)

STAGES = ["preprocess", "encoder_fuse", "vision_proj", "prefill", "euler_step", "total"]


# ----------------------------------------------------------------------------------------------------------------
# Configuration (the sizes of exporter/src/synthetic.cpp's full and tiny models, docs/model.md section 1.2)
# ----------------------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Config:
    name: str
    E: int            # encoder hidden
    L: int            # encoder layers (all fused by AdaFuse)
    enc_heads: int
    enc_mlp: int
    image: int
    patch: int
    D: int            # predictor token_dim
    heads: int
    dim_head: int
    mlp: int          # predictor block FFN width
    depth: int
    H: int            # horizon
    A: int            # action_dim
    num_tasks: int
    steps: int
    theta: float = 10000.0
    enc_eps: float = 1e-6

    @property
    def grid(self) -> int:
        return self.image // self.patch

    @property
    def P(self) -> int:
        return self.grid * self.grid

    @property
    def I(self) -> int:  # noqa: E743  (the model's name for heads x dim_head)
        return self.heads * self.dim_head


FULL = Config("full", E=1280, L=32, enc_heads=16, enc_mlp=5120, image=224, patch=14, D=1280, heads=16, dim_head=80,
              mlp=5120, depth=12, H=32, A=14, num_tasks=50, steps=10)
TINY = Config("tiny", E=64, L=2, enc_heads=4, enc_mlp=256, image=56, patch=14, D=64, heads=4, dim_head=16, mlp=256,
              depth=2, H=32, A=14, num_tasks=50, steps=10)


def param_specs(c: Config) -> List[Tuple[str, Tuple[int, ...], str]]:
    """(upstream name, shape, init kind) of every tensor inference uses. Kinds: 'matrix' (Linear / conv weight,
    uniform with variance 1/fan_in), 'ada' (the same, halved: modest gates), 'bias', 'normw', 'task', 'table'
    (position table), 'logits' (AdaFuse init: 0, ln 124 on the last layer)."""
    E, D, I, F4 = c.E, c.D, c.I, 4 * c.D
    s: List[Tuple[str, Tuple[int, ...], str]] = [
        ("embeddings.patch_embeddings.projection.weight", (E, 3, c.patch, c.patch), "matrix"),
        ("embeddings.patch_embeddings.projection.bias", (E,), "bias"),
        ("embeddings.position_embeddings", (1, c.P, E), "table"),
    ]
    for i in range(c.L):
        p = f"encoder.layer.{i}."
        s += [(p + "layernorm_before.weight", (E,), "normw"), (p + "layernorm_before.bias", (E,), "bias")]
        for n in ("query", "key", "value"):
            s += [(p + f"attention.attention.{n}.weight", (E, E), "matrix"),
                  (p + f"attention.attention.{n}.bias", (E,), "bias")]
        s += [(p + "attention.output.dense.weight", (E, E), "matrix"), (p + "attention.output.dense.bias", (E,), "bias"),
              (p + "layernorm_after.weight", (E,), "normw"), (p + "layernorm_after.bias", (E,), "bias"),
              (p + "intermediate.dense.weight", (c.enc_mlp, E), "matrix"),
              (p + "intermediate.dense.bias", (c.enc_mlp,), "bias"),
              (p + "output.dense.weight", (E, c.enc_mlp), "matrix"), (p + "output.dense.bias", (E,), "bias")]
    s += [("layernorm.weight", (E,), "normw"), ("layernorm.bias", (E,), "bias")]

    def mlp(prefix: str, din: int, dh: int, dout: int) -> None:
        s.extend([(prefix + ".net.0.weight", (dh, din), "matrix"), (prefix + ".net.0.bias", (dh,), "bias"),
                  (prefix + ".net.3.weight", (dout, dh), "matrix"), (prefix + ".net.3.bias", (dout,), "bias")])

    s += [("vision_fuser.layer_logits", (c.L, E), "logits"),
          ("vision_fuser.post_fusion_norm.weight", (E,), "normw"), ("vision_fuser.post_fusion_norm.bias", (E,), "bias")]
    mlp("vision_proj", E, F4, D)
    mlp("action_proj", c.A, F4, D)
    mlp("action_head", D, F4, c.A)
    s += [("time_embedder.net.0.weight", (F4, 256), "matrix"), ("time_embedder.net.0.bias", (F4,), "bias"),
          ("time_embedder.net.2.weight", (D, F4), "matrix"), ("time_embedder.net.2.bias", (D,), "bias"),
          ("task_embed.weight", (c.num_tasks, D), "task")]
    for i in range(c.depth):
        p = f"transformer.layers.{i}."
        s += [(p + "adaLN_modulation.1.weight", (6 * D, D), "ada"), (p + "adaLN_modulation.1.bias", (6 * D,), "bias"),
              (p + "attn.norm.weight", (D,), "normw"), (p + "attn.norm.bias", (D,), "bias"),
              (p + "attn.to_qkv.weight", (3 * I, D), "matrix"),
              (p + "attn.norm_q.weight", (I,), "normw"), (p + "attn.norm_k.weight", (I,), "normw"),
              (p + "attn.to_out.0.weight", (D, I), "matrix"), (p + "attn.to_out.0.bias", (D,), "bias"),
              (p + "mlp.net.0.weight", (c.mlp, D), "matrix"), (p + "mlp.net.0.bias", (c.mlp,), "bias"),
              (p + "mlp.net.3.weight", (D, c.mlp), "matrix"), (p + "mlp.net.3.bias", (D,), "bias")]
    s += [("transformer.norm.weight", (D,), "normw"), ("transformer.norm.bias", (D,), "bias")]
    return s


def make_weights(c: Config, seed: int, matrix_dtype: torch.dtype, other_dtype: torch.dtype) -> Dict[str, torch.Tensor]:
    """Seeded random weights, one tensor at a time in fp32 then converted (the full model never exists in fp32)."""
    g = torch.Generator().manual_seed(seed)
    out: Dict[str, torch.Tensor] = {}
    for name, shape, kind in param_specs(c):
        t = torch.empty(shape, dtype=torch.float32)
        if kind in ("matrix", "ada"):
            a = math.sqrt(3.0 / float(np.prod(shape[1:])))
            t.uniform_(-a * (0.5 if kind == "ada" else 1.0), a * (0.5 if kind == "ada" else 1.0), generator=g)
        elif kind == "bias":
            t.uniform_(-0.02, 0.02, generator=g)
        elif kind == "normw":
            t.uniform_(0.9, 1.1, generator=g)
        elif kind in ("task", "table"):
            t.uniform_(-1.0, 1.0, generator=g)
        elif kind == "logits":
            t.zero_()
            t[-1] = math.log(124.0)
        else:
            raise ValueError(f"unknown init kind {kind}")
        out[name] = t.to(matrix_dtype if kind in ("matrix", "ada") else other_dtype)
    return out


def action_stats(c: Config, seed: int) -> Tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed ^ 0xA5A5)
    mean = torch.rand(c.A, generator=g) * 2.0 - 1.0
    std = 0.1 + torch.rand(c.A, generator=g) * 0.5
    return mean, std


def count_gflop(c: Config, work: str) -> Dict[str, float]:
    """Multiply-adds x 2 of the matmul-class ops of one chunk, per stage (as lewam-bench counts them)."""
    P, H, D, I, E, Fe, Fp, A = c.P, c.H, c.D, c.I, c.E, c.enc_mlp, c.mlp, c.A
    enc = 2 * P * E * 3 * c.patch ** 2 + c.L * (2 * P * E * 3 * E + 4 * P * P * E + 2 * P * E * E + 4 * P * E * Fe)
    vproj = 2 * P * (E * 4 * D + 4 * D * D)
    layer = 2 * P * D * 3 * I + 4 * P * P * I + 2 * P * I * D + 4 * P * D * Fp
    time_emb = 2 * (256 * 4 * D + 4 * D * D)
    step = (2 * H * (A * 4 * D + 4 * D * D) + c.depth * (2 * H * D * 3 * I + 4 * H * (P + H) * I + 2 * H * I * D +
                                                           4 * H * D * Fp) + 2 * H * (D * 4 * D + 4 * D * A))
    if work == "upstream":
        prefill = c.depth * (layer + 2 * P * D * 6 * D) + time_emb
        step += c.depth * 2 * H * D * 6 * D + time_emb
    else:
        prefill = (c.depth - 1) * layer + 2 * P * D * 3 * I
    g = {"preprocess": 0.0, "encoder_fuse": enc / 1e9, "vision_proj": vproj / 1e9, "prefill": prefill / 1e9,
         "euler_step": step / 1e9}
    g["total"] = g["encoder_fuse"] + g["vision_proj"] + g["prefill"] + c.steps * g["euler_step"]
    return g


# ----------------------------------------------------------------------------------------------------------------
# The forward
# ----------------------------------------------------------------------------------------------------------------

class TorchLeWAM:
    def __init__(self, c: Config, w: Dict[str, torch.Tensor], mean: torch.Tensor, std: torch.Tensor,
                 precision: str, work: str):
        if precision not in ("autocast", "bf16", "f32", "int8"):
            raise ValueError(f"precision must be autocast, bf16, f32 or int8, got {precision}")
        if work not in ("upstream", "runtime"):
            raise ValueError(f"work must be upstream or runtime, got {work}")
        self.c, self.w, self.precision, self.work = c, w, precision, work
        self.act = torch.bfloat16 if precision == "bf16" else torch.float32   # activations / non-matrix params
        self.mm = torch.float32 if precision == "f32" else torch.bfloat16     # what a matmul returns
        self.mean, self.std = mean.float(), std.float()
        self.split = ref.rope_split(c.dim_head)
        pos = ref.position_ids(c.P, c.grid, c.H)
        cos, sin = ref.rope_tables(pos, self.split, c.theta, self.act)       # angles in fp32, then cast (upstream)
        self.rope_vis = (cos[:c.P], sin[:c.P])
        self.rope_act = (cos[c.P:], sin[c.P:])
        allowed = torch.ones(c.H, c.P + c.H, dtype=torch.bool)                # action rows of docs/model.md 7.5
        allowed[:, c.P:] = torch.tril(torch.ones(c.H, c.H, dtype=torch.bool))
        self.action_mask = torch.zeros(c.H, c.P + c.H, dtype=self.mm).masked_fill(~allowed, float("-inf"))
        self.sched = ref.flow_match_schedule(c.steps, 1.0)
        # Model time as upstream feeds it: timestep cast to the state dtype, / 1000 * 1000 (docs/model.md 8.2).
        self.model_t = [float((self.sched.timesteps[k].to(self.act) / 1000.0 * 1000.0).float()) for k in range(c.steps)]
        self.dt = [float(self.sched.dt[k]) for k in range(c.steps)]
        self._mods: Dict[int, List[List[List[torch.Tensor]]]] = {}            # work=runtime: task -> [k][block]
        # int8: PyTorch's own dynamic quantization of every Linear, what torch.ao.quantization.quantize_dynamic gives
        # nn.Linear (per-channel symmetric int8 weights, per-tensor dynamic uint8 activations, fp32 out) through
        # torch.ops.quantized.linear_dynamic on the onednn engine (Debian's torch has onednn and qnnpack, no fbgemm).
        self.qlinear: Dict[str, object] = {}
        if precision == "int8":
            torch.backends.quantized.engine = "onednn"
            for name, t in w.items():
                if name.endswith(".weight") and t.dim() == 2 and not name.startswith("task_embed"):
                    prefix = name[:-len(".weight")]
                    wf = t.float()
                    scale = (wf.abs().amax(dim=1) / 127.0).clamp_min(1e-12).double()
                    q = torch.quantize_per_channel(wf, scale, torch.zeros(wf.shape[0], dtype=torch.long), 0,
                                                   torch.qint8)
                    b = w.get(prefix + ".bias")
                    self.qlinear[prefix] = torch.ops.quantized.linear_prepack(q, None if b is None else b.float())

    # --- primitives (native ops, as upstream's modules call them) ---
    def ln(self, x: torch.Tensor, eps: float, wname: Optional[str] = None, bname: Optional[str] = None) -> torch.Tensor:
        if x.dtype != self.act:   # torch 1.13 CPU autocast leaves layer_norm's input in bf16 (it then rejects fp32 w)
            x = x.to(self.act)
        w = self.w[wname] if wname else None
        b = self.w[bname] if bname else None
        return F.layer_norm(x, (x.shape[-1],), w, b, eps)

    def linear(self, x: torch.Tensor, prefix: str, bias: bool = True) -> torch.Tensor:
        if prefix in self.qlinear:  # (the op wants a matrix: a vector input goes as one row)
            x2 = x.float().reshape(-1, x.shape[-1]).contiguous()
            return torch.ops.quantized.linear_dynamic(x2, self.qlinear[prefix]).reshape(*x.shape[:-1], -1)
        return F.linear(x, self.w[prefix + ".weight"], self.w[prefix + ".bias"] if bias else None)

    def mlp(self, x: torch.Tensor, prefix: str) -> torch.Tensor:
        return self.linear(F.gelu(self.linear(x, prefix + ".net.0")), prefix + ".net.3")

    def attention(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: Optional[torch.Tensor]) -> torch.Tensor:
        """SDPA math: softmax(q k^T / sqrt(dh) + mask) v over [heads, T, dh]; returns [T, heads * dh]."""
        s = torch.matmul(q, k.transpose(-1, -2)) * (1.0 / math.sqrt(q.shape[-1]))
        if mask is not None:
            s = s + mask
        o = torch.matmul(torch.softmax(s, dim=-1), v)
        return o.transpose(0, 1).reshape(q.shape[1], -1)

    # --- vision ---
    def preprocess(self, head: torch.Tensor, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        """Canvas and resize in fp32 (torch 1.13 has no bf16 antialiased resize on the CPU); the bf16 precision
        rounds the canvas and the normalised pixels like upstream (docs/model.md 3.3)."""
        canvas = ref.build_canvas(head, left, right)
        if self.act == torch.bfloat16:
            canvas = canvas.to(torch.bfloat16).float()
        x = (canvas.clamp(0.0, 1.0) - 0.5) / 0.5
        if self.act == torch.bfloat16:
            x = x.to(torch.bfloat16).float()
        return ref.resize_aa(x, self.c.image, self.c.image).to(self.act)[None]

    def encoder_fuse(self, pix: torch.Tensor) -> torch.Tensor:
        """HF IJepaModel with every block output captured (the last replaced by last_hidden_state), then AdaFuse."""
        c, w = self.c, self.w
        x = F.conv2d(pix, w["embeddings.patch_embeddings.projection.weight"],
                     w["embeddings.patch_embeddings.projection.bias"], stride=c.patch)
        h = x.flatten(2).transpose(1, 2)[0] + w["embeddings.position_embeddings"][0]
        dh = c.E // c.enc_heads
        feats = []
        for i in range(c.L):
            p = f"encoder.layer.{i}."
            a = self.ln(h, c.enc_eps, p + "layernorm_before.weight", p + "layernorm_before.bias")
            q, k, v = (self.linear(a, p + f"attention.attention.{n}").view(-1, c.enc_heads, dh).transpose(0, 1)
                       for n in ("query", "key", "value"))
            h = h + self.linear(self.attention(q, k, v, None), p + "attention.output.dense")
            m = self.ln(h, c.enc_eps, p + "layernorm_after.weight", p + "layernorm_after.bias")
            h = h + self.linear(F.gelu(self.linear(m, p + "intermediate.dense")), p + "output.dense")
            feats.append(h)
        feats[-1] = self.ln(h, c.enc_eps, "layernorm.weight", "layernorm.bias")
        # StaticChannelwiseLayerFusion: softmax over layers in fp32, per-layer LN without affine, weighted sum.
        lw = torch.softmax(w["vision_fuser.layer_logits"].float(), dim=0).to(self.act)
        fused = torch.zeros_like(feats[0], dtype=self.act)
        for l, f in enumerate(feats):
            fused = fused + self.ln(f, 1e-5) * lw[l]
        return self.ln(fused, 1e-5, "vision_fuser.post_fusion_norm.weight", "vision_fuser.post_fusion_norm.bias")

    # --- predictor ---
    def cond(self, t: float, task: int) -> torch.Tensor:
        e = ref.timestep_embedding(t, torch.float32).to(self.act)             # sinusoid in fp32, cos first
        h = F.silu(self.linear(e, "time_embedder.net.0"))
        return self.linear(h, "time_embedder.net.2") + self.w["task_embed.weight"][task]

    def modulation(self, i: int, c: torch.Tensor, tokens: int) -> List[torch.Tensor]:
        """Upstream's split_modulation on the per-token conditioning ([tokens, D] rows)."""
        m = self.linear(F.silu(c.expand(tokens, -1)), f"transformer.layers.{i}.adaLN_modulation.1")
        return list(m.chunk(6, dim=-1))

    def runtime_mods(self, task: int) -> List[List[List[torch.Tensor]]]:
        """work=runtime: every block's modulation for the vision condition and each step, once per task (one row)."""
        if task not in self._mods:
            conds = [self.cond(0.0, task)] + [self.cond(t, task) for t in self.model_t]
            self._mods[task] = [[self.modulation(i, cv, 1) for i in range(self.c.depth)] for cv in conds]
        return self._mods[task]

    def qkv(self, i: int, x: torch.Tensor, shift, scale, rope) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        c = self.c
        p = f"transformer.layers.{i}.attn."
        h = self.ln(self.ln(x, 1e-6) * (1 + scale) + shift, 1e-5, p + "norm.weight", p + "norm.bias")
        q, k, v = F.linear(h, self.w[p + "to_qkv.weight"]).chunk(3, dim=-1)
        q = ref.rms_norm(q, self.w[p + "norm_q.weight"], 1e-6)
        k = ref.rms_norm(k, self.w[p + "norm_k.weight"], 1e-6)
        T = x.shape[0]
        q, k, v = (z.reshape(T, c.heads, c.dim_head).transpose(0, 1) for z in (q, k, v))
        cos, sin = rope
        return ref.rope_apply(q, cos, sin, self.split), ref.rope_apply(k, cos, sin, self.split), v

    def finish(self, i: int, x: torch.Tensor, o: torch.Tensor, gate, shift_ff, scale_ff, gate_ff) -> torch.Tensor:
        p = f"transformer.layers.{i}."
        x = x + gate * self.linear(o, p + "attn.to_out.0")
        h = self.ln(x, 1e-6) * (1 + scale_ff) + shift_ff
        return x + gate_ff * self.mlp(h, p + "mlp")

    def prefill(self, z0: torch.Tensor, task: int) -> List[Tuple[torch.Tensor, torch.Tensor]]:
        c = self.c
        mods = self.runtime_mods(task)[0] if self.work == "runtime" else None
        cv = self.cond(0.0, task) if mods is None else None
        x = z0
        cache = []
        for i in range(c.depth):
            sm, cm, gm, sf, cf, gf = mods[i] if mods is not None else self.modulation(i, cv, c.P)
            q, k, v = self.qkv(i, x, sm, cm, self.rope_vis)
            cache.append((k, v))
            if self.work == "runtime" and i == c.depth - 1:
                break                           # the runtime's last prefill block: K/V only
            x = self.finish(i, x, self.attention(q, k, v, None), gm, sf, cf, gf)
        return cache

    def velocity(self, cache, xa: torch.Tensor, k_step: int, task: int) -> torch.Tensor:
        c = self.c
        mods = self.runtime_mods(task)[1 + k_step] if self.work == "runtime" else None
        ca = self.cond(self.model_t[k_step], task) if mods is None else None
        h = self.mlp(xa, "action_proj")
        for i in range(c.depth):
            sm, cm, gm, sf, cf, gf = mods[i] if mods is not None else self.modulation(i, ca, c.H)
            q, k, v = self.qkv(i, h, sm, cm, self.rope_act)
            kk = torch.cat([cache[i][0], k], dim=1)
            vv = torch.cat([cache[i][1], v], dim=1)
            h = self.finish(i, h, self.attention(q, kk, vv, self.action_mask), gm, sf, cf, gf)
        return self.mlp(self.ln(h, 1e-5, "transformer.norm.weight", "transformer.norm.bias"), "action_head")

    def chunk(self, head, left, right, task: int, noise: torch.Tensor, times: Optional[Dict[str, object]] = None,
              stages: Optional[Dict[str, torch.Tensor]] = None) -> torch.Tensor:
        """One observation -> one de-normalised chunk [H][A]; stage wall times (ms) into `times` when given."""
        clock = time.perf_counter
        t0 = clock()
        pix = self.preprocess(head, left, right)
        t1 = clock()
        fused = self.encoder_fuse(pix)
        t2 = clock()
        z0 = self.mlp(fused, "vision_proj")
        t3 = clock()
        cache = self.prefill(z0, task)
        t4 = clock()
        x = noise.reshape(self.c.H, self.c.A).to(self.act)
        steps_ms = []
        for k in range(self.c.steps):
            s0 = clock()
            v = self.velocity(cache, x, k, task)
            x = (x.float() + self.dt[k] * v.float()).to(self.act)    # FlowMatchEuler step() computes in fp32
            steps_ms.append((clock() - s0) * 1e3)
        actions = x.float() * self.std + self.mean
        t5 = clock()
        if times is not None:
            times.update({"preprocess": (t1 - t0) * 1e3, "encoder_fuse": (t2 - t1) * 1e3,
                          "vision_proj": (t3 - t2) * 1e3, "prefill": (t4 - t3) * 1e3, "steps": steps_ms,
                          "total": (t5 - t0) * 1e3})
        if stages is not None:
            stages.update({"fused": fused.float(), "vision_tokens": z0.float(), "normalized_actions": x.float(),
                           "actions": actions})
        return actions


def inputs(c: Config, seed: int) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Three random 240x320 RGB images in [0, 1] (as lewam-bench feeds random bytes) and the initial noise."""
    g = torch.Generator().manual_seed(seed + 7)
    imgs = [torch.randint(0, 256, (3, 240, 320), generator=g).to(torch.float32) / 255.0 for _ in range(3)]
    noise = torch.randn(c.H * c.A, generator=g)
    return imgs[0], imgs[1], imgs[2], noise


def autocast_ctx(precision: str):
    return torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision not in ("f32", "int8"))


# ----------------------------------------------------------------------------------------------------------------
# --verify: the forward against the parity oracle on the tiny config
# ----------------------------------------------------------------------------------------------------------------

def write_checkpoint(d: str, c: Config, w: Dict[str, torch.Tensor], mean: torch.Tensor, std: torch.Tensor) -> None:
    """The upstream diffusers layout that lewam_ref.load_checkpoint reads (fp32 safetensors)."""
    enc_names = {n for n, _, _ in param_specs(c) if n.startswith(("embeddings.", "encoder.", "layernorm."))}
    for sub in ("predictor", "vision_encoder", "scheduler", "stats"):
        os.makedirs(os.path.join(d, sub), exist_ok=True)
    np_w = {n: t.float().numpy() for n, t in w.items()}
    ref.write_safetensors(os.path.join(d, "vision_encoder", "model.safetensors"),
                          {n: a for n, a in np_w.items() if n in enc_names})
    ref.write_safetensors(os.path.join(d, "predictor", "diffusion_pytorch_model.safetensors"),
                          {n: a for n, a in np_w.items() if n not in enc_names})
    docs = {
        "model_index.json": {"_class_name": "LeWAMPipeline", "action_dim": c.A, "action_horizon": c.H,
                             "infer_steps": c.steps, "encoder_type": "ijepa"},
        "predictor/config.json": {"_class_name": "LeWAMModel", "action_block_size": c.H, "num_transition": 1,
                                  "depth": c.depth, "heads": c.heads, "dim_head": c.dim_head, "input_dim": c.E,
                                  "token_dim": c.D, "num_tasks": c.num_tasks, "context_length": c.P,
                                  "grid_h": c.grid, "grid_w": c.grid, "rope_theta": c.theta, "action_dim": c.A,
                                  "vision_feature_fusion_enabled": True, "vision_feature_fusion_num_layers": c.L},
        "vision_encoder/config.json": {"model_type": "ijepa", "hidden_size": c.E, "num_hidden_layers": c.L,
                                       "num_attention_heads": c.enc_heads, "intermediate_size": c.enc_mlp,
                                       "hidden_act": "gelu", "layer_norm_eps": c.enc_eps, "image_size": c.image,
                                       "patch_size": c.patch},
        "scheduler/scheduler_config.json": {"_class_name": "FlowMatchEulerDiscreteScheduler",
                                            "num_train_timesteps": 1000, "shift": 1.0},
        "stats/dataset_stats.json": {"action": {"default": {"global_mean": mean.tolist(),
                                                            "global_std": std.tolist()}}},
    }
    for rel, doc in docs.items():
        with open(os.path.join(d, rel), "w", encoding="utf-8") as f:
            json.dump(doc, f)


def verify(seed: int) -> int:
    c, task = TINY, 3
    w32 = make_weights(c, seed, torch.float32, torch.float32)
    mean, std = action_stats(c, seed)
    head, left, right, noise = inputs(c, seed)
    with tempfile.TemporaryDirectory(prefix="torch_baseline_verify_") as d:
        write_checkpoint(d, c, w32, mean, std)
        ck = ref.load_checkpoint(d)
        with torch.inference_mode():
            want = ref.run_pipeline(ck, head, left, right, task, noise.numpy(), path="cached")
    failures = 0
    for precision, work, bound in (("f32", "upstream", 1e-4), ("f32", "runtime", 1e-4),
                                   ("autocast", "upstream", 5e-2), ("autocast", "runtime", 5e-2),
                                   ("bf16", "upstream", 5e-2), ("int8", "runtime", 5e-2)):
        wd = make_weights(c, seed, torch.float32 if precision in ("f32", "int8") else torch.bfloat16,
                          torch.bfloat16 if precision == "bf16" else torch.float32)
        m = TorchLeWAM(c, wd, mean, std, precision, work)
        got: Dict[str, torch.Tensor] = {}
        with torch.inference_mode(), autocast_ctx(precision):
            m.chunk(head, left, right, task, noise, stages=got)
            m.chunk(head, left, right, task, noise)   # a second call (work=runtime: from the modulation cache)
        worst = 0.0
        parts = []
        for name in ("fused", "vision_tokens", "normalized_actions", "actions"):
            a, b = got[name].reshape(-1), want[name].reshape(-1).float()
            err = float((a - b).abs().max() / b.abs().max().clamp_min(1e-6))
            worst = max(worst, err)
            parts.append(f"{name} {err:.2e}")
        ok = worst <= bound and math.isfinite(worst)
        failures += 0 if ok else 1
        print(f"torch-baseline verify: precision {precision:8s} work {work:8s}: max relative error "
              f"{', '.join(parts)} (bound {bound:g}) {'ok' if ok else 'FAILED'}")
    print("torch-baseline verify: " + ("ok" if failures == 0 else f"FAILED ({failures} of 5)"))
    return 0 if failures == 0 else 1


# ----------------------------------------------------------------------------------------------------------------
# --compare: the side-by-side table of toolchain/bench-vs-torch.sh
# ----------------------------------------------------------------------------------------------------------------

# (row label, lewam-bench stages summed, torch_baseline stage)
COMPARE_ROWS = [("preprocess", ["preprocess"], "preprocess"),
                ("encoder + AdaFuse", ["encoder", "adafuse"], "encoder_fuse"),
                ("vision_proj", ["vision_proj"], "vision_proj"),
                ("prefill", ["prefill"], "prefill"),
                ("one Euler step", ["euler_step"], "euler_step"),
                ("chunk (total)", ["total"], "total")]


def compare(pairs: List[List[str]]) -> int:
    """pairs: [lewam-bench --json file, torch_baseline.py --json file] per round; prints the per-stage medians over
    the rounds and the torch / lewam ratios. Exit 1 when a file cannot be read or lacks a stage."""
    lewam_runs, torch_runs = [], []
    for lewam_path, torch_path in pairs:
        for path, runs in ((lewam_path, lewam_runs), (torch_path, torch_runs)):
            try:
                with open(path, encoding="utf-8") as f:
                    runs.append(json.load(f))
            except (OSError, ValueError) as e:
                print(f"torch-baseline --compare: cannot read {path}: {e}", file=sys.stderr)
                return 1
    for kind, runs, names in (("lewam-bench", lewam_runs, [n for _, ln, _ in COMPARE_ROWS for n in ln]),
                              ("torch_baseline", torch_runs, [t for _, _, t in COMPARE_ROWS])):
        for r in runs:
            missing = [n for n in names if "median_ms" not in r.get("stages", {}).get(n, {})]
            if missing:
                print(f"torch-baseline --compare: a {kind} result has no median_ms for {', '.join(missing)}",
                      file=sys.stderr)
                return 1
    rounds = len(pairs)
    lw, tr = lewam_runs[0], torch_runs[0]
    print(f"lewam-bench:    {lw.get('weights', '?')} ({lw.get('dtype', '?')}), backend {lw.get('backend', '?')}, "
          f"kernels {lw.get('isa', '?')}, {lw.get('threads', '?')} threads, median of {lw.get('iterations', '?')} "
          f"after {lw.get('warmup', '?')} warm-up; its 1-min load average at the end: "
          + ", ".join(f"{r.get('load_average_1min', -1):.2f}" for r in lewam_runs))
    print(f"torch_baseline: {tr.get('model', '?')} model, PyTorch {tr.get('torch_version', '?')} eager, precision "
          f"{tr.get('precision', '?')}, work {tr.get('work', '?')}, {tr.get('threads', '?')} threads, median of "
          f"{tr.get('iterations', '?')} after {tr.get('warmup', '?')} warm-up; its 1-min load average start/end: "
          + ", ".join(f"{r['load_average_1min']['start']:.2f}/{r['load_average_1min']['end']:.2f}"
                      for r in torch_runs if isinstance(r.get("load_average_1min"), dict)))
    if lw.get("threads") != tr.get("threads"):
        print("note: the two programs ran with different thread counts")
    how = "median over the rounds of each run's median" if rounds > 1 else "each run's median"
    print(f"{rounds} round(s); per stage: {how} (ms)")
    print(f"{'stage':<20} {'lewam-bench':>12} {'torch':>12} {'torch / lewam':>14}")
    chunk_ratio = 0.0
    for label, lnames, tname in COMPARE_ROWS:
        lv = statistics.median([sum(r["stages"][n]["median_ms"] for n in lnames) for r in lewam_runs])
        tv = statistics.median([r["stages"][tname]["median_ms"] for r in torch_runs])
        ratio = tv / lv if lv > 0 else float("inf")
        if tname == "total":
            chunk_ratio = ratio
        print(f"{label:<20} {lv:12.3f} {tv:12.3f} {ratio:13.2f}x")
    print(f"chunk ratio torch / lewam: {chunk_ratio:.2f}x")
    return 0


# ----------------------------------------------------------------------------------------------------------------
# Benchmark
# ----------------------------------------------------------------------------------------------------------------

def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(description="PyTorch eager baseline of the LeWAM inference path (a benchmark: "
                                             "prints stage times, asserts none).")
    ap.add_argument("--tiny", action="store_true", help="the tiny synthetic config instead of the full-size model")
    ap.add_argument("--threads", type=int, default=2, help="torch.set_num_threads (default 2)")
    ap.add_argument("--iterations", type=int, default=5, help="timed chunks (default 5)")
    ap.add_argument("--warmup", type=int, default=1, help="untimed chunks first (default 1)")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    ap.add_argument("--precision", choices=("autocast", "bf16", "int8"), default="autocast")
    ap.add_argument("--work", choices=("upstream", "runtime"), default="upstream")
    ap.add_argument("--seed", type=int, default=1, help="weights and inputs seed (default 1)")
    ap.add_argument("--task", type=int, default=0, help="task id (default 0)")
    ap.add_argument("--verify", action="store_true",
                    help="check the forward against lewam_ref.py on the tiny config, then exit (0 = ok)")
    ap.add_argument("--compare", nargs=2, action="append", metavar=("LEWAM_JSON", "TORCH_JSON"),
                    help="print the side-by-side table of lewam-bench --json and torch_baseline.py --json results "
                         "(once per round), then exit")
    a = ap.parse_args(argv)
    if a.compare:
        return compare(a.compare)
    if not 1 <= a.threads <= 256:
        ap.error(f"--threads must be in 1..256, got {a.threads}")
    if a.iterations < 1:
        ap.error(f"--iterations must be >= 1, got {a.iterations}")
    if a.warmup < 0:
        ap.error(f"--warmup must be >= 0, got {a.warmup}")
    c = TINY if a.tiny else FULL
    if not 0 <= a.task < c.num_tasks:
        ap.error(f"--task must be in 0..{c.num_tasks - 1}, got {a.task}")
    torch.set_num_threads(a.threads)
    if a.verify:
        return verify(a.seed)

    load_start = os.getloadavg()[0]
    s0 = time.perf_counter()
    w = make_weights(c, a.seed, torch.float32 if a.precision == "int8" else torch.bfloat16,
                     torch.bfloat16 if a.precision == "bf16" else torch.float32)
    setup_s = time.perf_counter() - s0
    params = sum(t.numel() for t in w.values())
    weight_bytes = sum(t.numel() * t.element_size() for t in w.values())
    mean, std = action_stats(c, a.seed)
    model = TorchLeWAM(c, w, mean, std, a.precision, a.work)
    head, left, right, noise = inputs(c, a.seed)

    runs: List[Dict[str, object]] = []
    cpu: List[float] = []
    with torch.inference_mode(), autocast_ctx(a.precision):
        for it in range(a.warmup + a.iterations):
            times: Dict[str, object] = {}
            r0 = resource.getrusage(resource.RUSAGE_SELF)
            out = model.chunk(head, left, right, a.task, noise, times)
            r1 = resource.getrusage(resource.RUSAGE_SELF)
            if not bool(torch.isfinite(out).all()):
                print("torch-baseline: the chunk has non-finite actions", file=sys.stderr)
                return 1
            if it >= a.warmup:
                runs.append(times)
                cpu.append((r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime) * 1e3)
    load_end = os.getloadavg()[0]

    def series(name: str) -> List[float]:
        if name == "euler_step":
            return [s for r in runs for s in r["steps"]]  # type: ignore[union-attr]
        return [float(r[name]) for r in runs]  # type: ignore[arg-type]

    gflop = count_gflop(c, a.work)
    stages = {}
    for name in STAGES:
        v = series(name)
        med = statistics.median(v)
        stages[name] = {"median_ms": med, "min_ms": min(v), "gflop": gflop[name],
                        "gflops": gflop[name] / (med * 1e-3) if med > 0 and gflop[name] > 0 else 0.0}
    per_step = [statistics.median([r["steps"][k] for r in runs]) for k in range(c.steps)]  # type: ignore[index]
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    result = {
        "baseline": "pytorch-eager", "torch_version": torch.__version__, "model": c.name, "parameters": params,
        "weight_bytes": weight_bytes, "precision": a.precision, "work": a.work, "threads": a.threads,
        "iterations": a.iterations, "warmup": a.warmup, "stages": stages, "euler_steps_median_ms": per_step,
        "cpu_ms_per_chunk": statistics.median(cpu), "peak_rss_mb": rss_mb, "setup_s": setup_s,
        "load_average_1min": {"start": load_start, "end": load_end}, "cpu": cpu_model(), "cores": os.cpu_count(),
    }
    if a.json:
        print(json.dumps(result, indent=1))
        return 0
    print(f"torch-baseline: {c.name} model ({params / 1e6:.1f} M parameters, {weight_bytes / 1e6:.1f} MB), "
          f"PyTorch {torch.__version__} eager, precision {a.precision}, work {a.work}, {a.threads} threads, "
          f"{a.iterations} chunks after {a.warmup} warm-up")
    print(f"{'stage':<13} {'median ms':>11} {'min ms':>11} {'GFLOP':>9} {'GFLOP/s':>9}")
    for name in STAGES:
        s = stages[name]
        if s["gflop"] > 0:
            print(f"{name:<13} {s['median_ms']:11.3f} {s['min_ms']:11.3f} {s['gflop']:9.2f} {s['gflops']:9.1f}")
        else:
            print(f"{name:<13} {s['median_ms']:11.3f} {s['min_ms']:11.3f} {'-':>9} {'-':>9}")
    print("euler steps (median ms each): " + " ".join(f"{v:.2f}" for v in per_step))
    print(f"process CPU time per chunk {statistics.median(cpu):.1f} ms; peak RSS {rss_mb:.1f} MB; weights set up in "
          f"{setup_s:.1f} s; 1-min load average {load_start:.2f} at start, {load_end:.2f} at end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
