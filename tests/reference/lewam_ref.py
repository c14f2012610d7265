"""LeWAM reference oracle in plain PyTorch (Debian python3-torch 1.13, CPU, fp32).

Mirrors the upstream inference path module by module (XuejiFang/LeWAM @ b4ea61a8, transformers IJepaModel,
diffusers FlowMatchEulerDiscreteScheduler), written out from docs/model.md and a reading of the
upstream code; nothing here is copied. torch 1.13 has no nn.RMSNorm and no scaled_dot_product_attention: both are
written out below, as are LayerNorm, exact GELU, rotate-half RoPE and the antialiased bilinear resize (the last one
only to cross-check torch's F.interpolate, which the pipeline itself uses as upstream does).

Numerics: everything in fp32 (or fp64 when asked, to measure the oracle's own rounding noise). Deviations from the
deployed bf16 reference, on purpose:
  * no bf16 rounding of the canvas, of the normalised pixels, of the latent x, or of the activations;
  * the model time fed to the TimestepEmbedder is the fp32 scheduler timestep sigma*1000 (upstream rounds it to bf16
    first: 888/776/668/444 instead of 889/778/667/445, docs/model.md section 8.2).

Entry points: load_checkpoint(dir) -> Checkpoint; run_pipeline(ckpt, head, left, right, task, noise, ...) -> stages.
The optional `guidance=Guidance(...)` runs the Real-Time Chunking guided sampler (see the section "RTC guidance").
"""

from __future__ import annotations

import json
import math
import os
import struct
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np
import torch
import torch.nn.functional as F

# Tiny tensors: one thread is fastest, and ctest runs several oracles side by side on a shared 2-core machine.
torch.set_num_threads(1)

# ----------------------------------------------------------------------------------------------------------------
# safetensors (hand-written: 8-byte LE header length, JSON header, raw little-endian data)
# ----------------------------------------------------------------------------------------------------------------

_ST_DTYPES = {"F32": (np.float32, 4), "F16": (np.float16, 2), "BF16": (None, 2), "F64": (np.float64, 8)}


def f32_to_bf16_bits(a: np.ndarray) -> np.ndarray:
    """Round fp32 to bf16 (nearest even), returned as uint16 bit patterns."""
    u = np.ascontiguousarray(a, dtype=np.float32).view(np.uint32).astype(np.uint64)
    rounding = ((u >> 16) & 1) + 0x7FFF
    return ((u + rounding) >> 16).astype(np.uint16)


def bf16_bits_to_f32(b: np.ndarray) -> np.ndarray:
    return (b.astype(np.uint32) << 16).view(np.float32)


def round_bf16(a: np.ndarray) -> np.ndarray:
    return bf16_bits_to_f32(f32_to_bf16_bits(a)).reshape(np.shape(a))


def write_safetensors(path: str, tensors: Dict[str, np.ndarray], dtype: str = "F32",
                      metadata: Optional[Dict[str, str]] = None) -> None:
    """Write fp32 numpy arrays stored as dtype F32, BF16 or F16 (rounded to nearest even)."""
    header: Dict[str, object] = {"__metadata__": metadata or {"format": "pt"}}
    blobs = []
    offset = 0
    for name in sorted(tensors):
        a = np.ascontiguousarray(tensors[name], dtype=np.float32)
        if dtype == "F32":
            raw = a.astype("<f4").tobytes()
        elif dtype == "F16":
            raw = a.astype("<f2").tobytes()
        elif dtype == "BF16":
            raw = f32_to_bf16_bits(a).astype("<u2").tobytes()
        else:
            raise ValueError(f"unsupported safetensors dtype {dtype}")
        header[name] = {"dtype": dtype, "shape": list(a.shape), "data_offsets": [offset, offset + len(raw)]}
        blobs.append(raw)
        offset += len(raw)
    hjson = json.dumps(header, separators=(",", ":")).encode("utf-8")
    hjson += b" " * ((8 - len(hjson) % 8) % 8)  # the HF writer pads the header to 8 bytes with spaces
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(hjson)))
        f.write(hjson)
        for raw in blobs:
            f.write(raw)


def read_safetensors(path: str) -> Dict[str, np.ndarray]:
    """Read a safetensors file into fp32 numpy arrays (F32, F16, BF16, F64)."""
    with open(path, "rb") as f:
        data = f.read()
    (hlen,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8:8 + hlen].decode("utf-8"))
    base = 8 + hlen
    out: Dict[str, np.ndarray] = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        dt = info["dtype"]
        b, e = info["data_offsets"]
        raw = data[base + b: base + e]
        shape = tuple(info["shape"])
        if dt == "BF16":
            arr = bf16_bits_to_f32(np.frombuffer(raw, dtype="<u2"))
        elif dt in _ST_DTYPES:
            arr = np.frombuffer(raw, dtype=np.dtype(_ST_DTYPES[dt][0]).newbyteorder("<")).astype(np.float32)
        else:
            raise ValueError(f"{path}: tensor {name}: unsupported dtype {dt}")
        out[name] = arr.reshape(shape).copy()
    return out


# ----------------------------------------------------------------------------------------------------------------
# Primitive ops (docs/model.md section 2)
# ----------------------------------------------------------------------------------------------------------------

def layer_norm(x: torch.Tensor, eps: float, w: Optional[torch.Tensor] = None,
               b: Optional[torch.Tensor] = None) -> torch.Tensor:
    mu = x.mean(dim=-1, keepdim=True)
    var = ((x - mu) ** 2).mean(dim=-1, keepdim=True)  # biased
    y = (x - mu) / torch.sqrt(var + eps)
    if w is not None:
        y = y * w
    if b is not None:
        y = y + b
    return y


def rms_norm(x: torch.Tensor, w: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    # torch 2.x nn.RMSNorm: x * rsqrt(mean(x^2) + eps) * weight, over the last (full inner) dimension.
    return x * torch.rsqrt((x * x).mean(dim=-1, keepdim=True) + eps) * w


def gelu(x: torch.Tensor) -> torch.Tensor:
    return 0.5 * x * (1.0 + torch.erf(x / math.sqrt(2.0)))


def silu(x: torch.Tensor) -> torch.Tensor:
    return x * torch.sigmoid(x)


# ----------------------------------------------------------------------------------------------------------------
# Matrix products. Debian's torch 1.13 (and numpy) multiply through the reference BLAS, about 4 GFLOP/s on the
# development machine: enough for the tiny parity cases, hours for a full-size one. FAST_MATMUL = True (the full-size
# case, tests/reference/configs/full_size.json) sends every product through the oneDNN bundled in torch
# (torch._C._nn.mkldnn_linear, 40x faster): fp32 products in oneDNN's summation order, the same rounding class as
# the default path (selftest.py checks the two against each other); the integer products of the int8 fake
# quantization (mm_t_int) in fp32 over K ranges of at most 1024, where every partial sum is an integer of magnitude
# at most 127 * 127 * 1024 < 2^24 and so exact, the ranges summed in fp64: the same exact sum as the default path.
# ----------------------------------------------------------------------------------------------------------------
FAST_MATMUL = False
# With FAST_MATMUL, FAST_FLOAT = False leaves the fp32 products on the reference BLAS (the integer ones stay on
# oneDNN): make_case.py's second int8 oracle of the full-size case, which differs from the first only in the order
# fp32 sums are taken, and so measures how far two valid orders land apart once int8 roundings flip.
FAST_FLOAT = True
_EXACT_K = 1024   # 127 * 127 * 1024 = 16516096 < 2^24


def _onednn_mm_t(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    if b.dim() > 2:   # batched (attention heads): one product per leading index
        return torch.stack([_onednn_mm_t(a[i], b[i]) for i in range(a.shape[0])])
    shape = a.shape
    y = torch._C._nn.mkldnn_linear(a.reshape(-1, shape[-1]).contiguous().to_mkldnn(),
                                   b.contiguous().to_mkldnn(), None).to_dense()
    return y.reshape(*shape[:-1], b.shape[0])


def mm_t(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a @ b^T over the last dimension of both, a [..., K], b [N, K] (or, batched, b [..., N, K] with a's batch)."""
    if not (FAST_MATMUL and FAST_FLOAT) or a.dtype != torch.float32:
        return a @ b.transpose(-1, -2)
    return _onednn_mm_t(a, b)


def mm_t_int(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a @ b^T of integer-valued operands (int8 values), summed exactly, rounded once to fp32."""
    if not FAST_MATMUL:
        return (a.to(torch.float64) @ b.to(torch.float64).transpose(-1, -2)).to(torch.float32)
    a, b = a.to(torch.float32), b.to(torch.float32)
    acc = None
    for k0 in range(0, a.shape[-1], _EXACT_K):
        part = _onednn_mm_t(a[..., k0:k0 + _EXACT_K], b[..., k0:k0 + _EXACT_K]).to(torch.float64)
        acc = part if acc is None else acc + part
    return acc.to(torch.float32)


def mm_t_bf16(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a @ b^T of bf16-rounded operands: the products are exact in fp32; their sum in fp64 (reference BLAS), or with
    FAST_MATMUL and FAST_FLOAT in fp32 (oneDNN), as the runtime's bf16 dot products sum them."""
    if not (FAST_MATMUL and FAST_FLOAT):
        return (a.to(torch.float64) @ b.to(torch.float64).transpose(-1, -2)).to(torch.float32)
    return _onednn_mm_t(a.to(torch.float32), b.to(torch.float32))


def linear(x: torch.Tensor, w: torch.Tensor, b: Optional[torch.Tensor] = None) -> torch.Tensor:
    y = mm_t(x, w)
    return y + b if b is not None else y


def mlp(x: torch.Tensor, p: Dict[str, torch.Tensor], prefix: str, lin=None) -> torch.Tensor:
    """upstream MLP: net.0 Linear -> net.1 Identity -> net.2 GELU(exact) -> net.3 Linear."""
    lin = lin or linear
    h = gelu(lin(x, p[prefix + ".net.0.weight"], p[prefix + ".net.0.bias"]))
    return lin(h, p[prefix + ".net.3.weight"], p[prefix + ".net.3.bias"])


# ----------------------------------------------------------------------------------------------------------------
# int8 fake quantization (W8A8), the arithmetic of an int8 .lwm file (docs/format.md "int8 files"):
#   weights: per output channel, scale = amax/127, q = round_half_even(w * (127/amax)) clamped to +-127;
#   activations: the same per row (token), computed on the fly from the row the linear receives;
#   y = float32(sum_k qx*qw) * (sx * sw) + b, the integer sum exact (done in float64 on integer values, < 2^53),
#   then rounded to float32 as the runtime's int32 -> float conversion rounds, then one product and one sum in fp32.
# Which linears: the encoder blocks' q/k/v (one fused qkv in the file: per-channel weights and per-row activations
# make the fusion irrelevant), attention output, fc1, fc2; vision_proj; the predictor blocks' adaLN, to_qkv, to_out,
# mlp. INT8 = True switches qlinear() from linear() to this.
# ----------------------------------------------------------------------------------------------------------------
INT8 = False
BF16_ATTENTION = False  # with INT8: the attention of the avx512bf16 / neonbf16 paths (_attention_bf16)
I8_MIN_AMAX = 1e-30
_i8_weights: Dict[int, Tuple[torch.Tensor, torch.Tensor]] = {}


def quantize_rows_i8(x: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    """Symmetric int8 of each row of a float32 matrix: (q as float32 integers, scale [rows])."""
    x = x.to(torch.float32)
    amax = x.abs().amax(dim=-1)
    ok = amax >= I8_MIN_AMAX
    one = torch.ones_like(amax)
    scale = torch.where(ok, amax / torch.tensor(127.0), torch.zeros_like(amax))
    factor = torch.where(ok, torch.tensor(127.0) / torch.where(ok, amax, one), torch.zeros_like(amax))
    q = torch.round(x * factor[..., None]).clamp(-127.0, 127.0)
    return q, scale


def smooth_checkpoint(ck: "Checkpoint") -> None:
    """lewam-export --smooth (int8), in place: for each LayerNorm-fed linear (encoder q/k/v and fc1, predictor to_qkv),
    s_j = sqrt(max(|g_j| + |b_j|, 1e-5)) / sqrt(max(max_n |W_nj|, 1e-5)) in fp32, then g, b /= s and W[:, j] *= s."""
    def group(d, ln, mats):
        g = torch.from_numpy(d[ln + ".weight"]).to(torch.float32)
        b = torch.from_numpy(d[ln + ".bias"]).to(torch.float32)
        ws = [torch.from_numpy(d[m]).to(torch.float32) for m in mats]
        wmax = torch.stack([w.abs().amax(dim=0) for w in ws]).amax(dim=0)
        act = torch.clamp(g.abs() + b.abs(), min=1e-5)
        s = torch.sqrt(act) / torch.sqrt(torch.clamp(wmax, min=1e-5))
        d[ln + ".weight"] = (g / s).numpy()
        d[ln + ".bias"] = (b / s).numpy()
        for m, w in zip(mats, ws):
            d[m] = (w * s[None, :]).numpy()
    for i in range(ck.L):
        pre = f"encoder.layer.{i}."
        group(ck.enc, pre + "layernorm_before", [pre + "attention.attention." + q + ".weight" for q in ("query", "key", "value")])
        group(ck.enc, pre + "layernorm_after", [pre + "intermediate.dense.weight"])
    for i in range(ck.depth):
        pre = f"transformer.layers.{i}.attn."
        group(ck.pred, pre + "norm", [pre + "to_qkv.weight"])


def qlinear(x: torch.Tensor, w: torch.Tensor, b: Optional[torch.Tensor] = None) -> torch.Tensor:
    if not INT8:
        return linear(x, w, b)
    key = id(w)
    if key not in _i8_weights or _i8_weights[key][2] is not w:
        qw, sw = quantize_rows_i8(w)
        _i8_weights[key] = (qw, sw, w)
    qw, sw, _ = _i8_weights[key]
    shape = x.shape
    x2 = x.reshape(-1, shape[-1])
    qx, sx = quantize_rows_i8(x2)
    acc = mm_t_int(qx, qw)
    y = acc * (sx[:, None] * sw[None, :])
    if b is not None:
        y = y + b
    return y.reshape(*shape[:-1], w.shape[0])


def alinear(x: torch.Tensor, w: torch.Tensor, b: Optional[torch.Tensor] = None) -> torch.Tensor:
    """The action ends (action_proj, action_head) of an int8 file: bf16 weights. With BF16_ATTENTION (the paths that
    multiply bf16 natively) the activations are rounded to bf16 too and the exact products summed in fp32; otherwise
    the runtime multiplies fp32 activations by the bf16-rounded weights in fp32."""
    if not INT8:
        return linear(x, w, b)
    def rb(t):
        return torch.from_numpy(round_bf16(t.detach().to(torch.float32).contiguous().numpy()))
    if not BF16_ATTENTION:
        return linear(x, rb(w), b)
    y = mm_t_bf16(rb(x), rb(w))
    return y + b if b is not None else y


def attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor,
              mask: Optional[torch.Tensor] = None) -> torch.Tensor:
    """SDPA semantics: softmax(q k^T / sqrt(dh) + mask) v; boolean mask True = may attend (masked = -inf)."""
    scale = 1.0 / math.sqrt(q.shape[-1])
    if INT8 and BF16_ATTENTION:
        return _attention_bf16(q, k, v, mask, scale)
    s = mm_t(q, k) * scale
    if mask is not None:
        s = s.masked_fill(~mask, float("-inf"))
    s = s - s.amax(dim=-1, keepdim=True)
    e = torch.exp(s)
    return mm_t(e / e.sum(dim=-1, keepdim=True), v.transpose(-1, -2))


def _attention_bf16(q, k, v, mask, scale):
    """The runtime's bf16 attention (int8 files on the paths that multiply bf16 natively): q, k, v rounded to bf16,
    exact products summed in fp32, the fp32 softmax's probabilities rounded to bf16, then P.V the same way."""
    def rb(t):
        return torch.from_numpy(round_bf16(t.detach().to(torch.float32).contiguous().numpy())).to(torch.float64)
    s = mm_t_bf16(rb(q), rb(k)) * scale
    if mask is not None:
        s = s.masked_fill(~mask, float("-inf"))
    s = s - s.amax(dim=-1, keepdim=True)
    e = torch.exp(s)
    p = e / e.sum(dim=-1, keepdim=True)
    return mm_t_bf16(rb(p), rb(v).transpose(-1, -2))


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return x * (1 + scale) + shift


# ----------------------------------------------------------------------------------------------------------------
# 3D RoPE (docs/model.md section 7.4)
# ----------------------------------------------------------------------------------------------------------------

def rope_split(dim_head: int) -> Tuple[int, int, int]:
    if dim_head < 6:
        raise ValueError(f"dim_head must be >= 6 for 3D RoPE, got {dim_head}")

    def even(v: int) -> int:
        return v if v % 2 == 0 else v - 1

    dt = even(max(2, dim_head // 3))
    dh = even(max(2, (dim_head - dt) // 2))
    dw = dim_head - dt - dh
    if dw < 2:
        raise ValueError(f"cannot split dim_head={dim_head}")
    if dw % 2:
        if dh > 2:
            dh, dw = dh - 2, dw + 2
        elif dt > 2:
            dt, dw = dt - 2, dw + 2
        else:
            raise ValueError(f"cannot make RoPE chunks even for dim_head={dim_head}")
    if dw % 2:
        # Upstream's fix-up cannot repair an odd dim_head (docs/model.md section 7.4); it would fail later in
        # rotate-half.
        raise ValueError(f"odd dim_head={dim_head} is not a valid LeWAM config")
    return dt, dh, dw


def rope_inv_freq(d: int, theta: float) -> torch.Tensor:
    return 1.0 / (theta ** (torch.arange(0, d, 2, dtype=torch.float32) / d))


def position_ids(num_patches: int, grid_w: int, horizon: int) -> torch.Tensor:
    """(t, h, w) per token: vision patch p -> (0, p // grid_w, p % grid_w); action k -> (k, -1, -1)."""
    p = torch.arange(num_patches, dtype=torch.long)
    vis = torch.stack([torch.zeros_like(p), p // grid_w, p % grid_w], dim=-1)
    k = torch.arange(horizon, dtype=torch.long)
    act = torch.stack([k, torch.full_like(k, -1), torch.full_like(k, -1)], dim=-1)
    return torch.cat([vis, act], dim=0)


def future_position_ids(num_patches: int, grid_w: int, k: int) -> torch.Tensor:
    """(t, h, w) of the world model's query grid at temporal offset k: patch p -> (k, p // grid_w, p % grid_w)."""
    p = torch.arange(num_patches, dtype=torch.long)
    return torch.stack([torch.full_like(p, k), p // grid_w, p % grid_w], dim=-1)


def rope_tables(pos: torch.Tensor, split: Tuple[int, int, int], theta: float, dtype) -> Tuple[torch.Tensor, torch.Tensor]:
    """cos/sin [T, dim_head] in the cat(freqs, freqs)-per-chunk layout; angles computed in fp32 as upstream."""
    cos, sin = [], []
    for axis, d in enumerate(split):
        inv = rope_inv_freq(d, theta)
        fr = torch.outer(pos[:, axis].to(torch.float32), inv)
        emb = torch.cat([fr, fr], dim=-1)
        cos.append(emb.cos())
        sin.append(emb.sin())
    return torch.cat(cos, dim=-1).to(dtype), torch.cat(sin, dim=-1).to(dtype)


def rope_apply(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor, split: Tuple[int, int, int]) -> torch.Tensor:
    """Rotate-half (NeoX) inside each of the t | h | w chunks. x [..., T, dim_head]; cos/sin [T, dim_head]."""
    parts = []
    for chunk in x.split(list(split), dim=-1):
        a, b = chunk.chunk(2, dim=-1)
        parts.append(torch.cat([-b, a], dim=-1))
    return x * cos + torch.cat(parts, dim=-1) * sin


# ----------------------------------------------------------------------------------------------------------------
# Antialiased bilinear resize (docs/model.md section 3.2), written out; the pipeline uses torch's F.interpolate
# like upstream
# ----------------------------------------------------------------------------------------------------------------

def _aa_weights(n_in: int, n_out: int) -> np.ndarray:
    """[n_out, n_in] weight matrix of PyTorch's antialiased bilinear (triangle) filter, align_corners=False."""
    s = np.float32(n_in) / np.float32(n_out)
    support = s if s >= 1.0 else np.float32(1.0)
    invscale = np.float32(1.0) / s if s >= 1.0 else np.float32(1.0)
    W = np.zeros((n_out, n_in), dtype=np.float64)
    for i in range(n_out):
        center = np.float32(s * np.float32(i + 0.5))
        xmin = max(int(center - support + np.float32(0.5)), 0)
        xmax = min(int(center + support + np.float32(0.5)), n_in)
        ws = []
        for j in range(xmax - xmin):
            w = 1.0 - abs((j + xmin - center + 0.5) * invscale)
            ws.append(max(0.0, w))
        tot = sum(ws)
        for j, w in enumerate(ws):
            W[i, xmin + j] = w / tot if tot != 0.0 else w
    return W


def resize_aa_manual(img: torch.Tensor, out_h: int, out_w: int) -> torch.Tensor:
    """img [C, H, W] -> [C, out_h, out_w]; separable (width pass, then height pass)."""
    c, h, w = img.shape
    x = img.to(torch.float64)
    if w != out_w:
        x = x @ torch.from_numpy(_aa_weights(w, out_w)).t()
    if h != out_h:
        x = torch.from_numpy(_aa_weights(h, out_h)) @ x
    return x.to(img.dtype)


def resize_aa(img: torch.Tensor, out_h: int, out_w: int) -> torch.Tensor:
    """What upstream runs: F.interpolate(bilinear, align_corners=False, antialias=True). img [C, H, W] fp32."""
    if tuple(img.shape[-2:]) == (out_h, out_w):
        return img
    y = F.interpolate(img.to(torch.float32)[None], size=(out_h, out_w), mode="bilinear",
                      align_corners=False, antialias=True)[0]
    return y.to(img.dtype)


# ----------------------------------------------------------------------------------------------------------------
# FlowMatchEulerDiscreteScheduler (diffusers), the path LeWAM uses: shift override, set_timesteps(N), step()
# ----------------------------------------------------------------------------------------------------------------

@dataclass
class Schedule:
    sigmas: torch.Tensor      # [N+1] fp32, terminal 0
    timesteps: torch.Tensor   # [N] fp32 = sigma*1000 (what the oracle feeds the TimestepEmbedder)
    dt: torch.Tensor          # [N] fp32 = sigma_{k+1} - sigma_k
    upstream_model_t: torch.Tensor  # [N] fp32 (timestep.to(fp32) / 1000) * 1000, as the fp32 pipeline computes it


def flow_match_schedule(steps: int, shift: float = 1.0, num_train_timesteps: int = 1000) -> Schedule:
    n = num_train_timesteps
    # __init__: 1000-step training grid in fp32, shifted in fp32 (static shifting).
    ts = torch.from_numpy(np.linspace(1, n, n, dtype=np.float32)[::-1].copy()).to(torch.float32)
    sig = ts / n
    sig = shift * sig / (1 + (shift - 1) * sig)
    sigma_min = sig[-1].item()
    sigma_max = sig[0].item()
    # set_timesteps: float64 linspace between the (already shifted) ends, shifted again in float64, then fp32.
    t64 = np.linspace(sigma_max * n, sigma_min * n, steps)
    s64 = t64 / n
    s64 = shift * s64 / (1 + (shift - 1) * s64)
    sigmas = torch.from_numpy(s64).to(torch.float32)
    timesteps = sigmas * n
    sigmas = torch.cat([sigmas, torch.zeros(1)])
    dt = sigmas[1:] - sigmas[:-1]
    upstream_t = (timesteps.to(torch.float32) / float(n)) * float(n)
    return Schedule(sigmas, timesteps, dt, upstream_t)


# ----------------------------------------------------------------------------------------------------------------
# Checkpoint (upstream diffusers layout) -> config + tensors
# ----------------------------------------------------------------------------------------------------------------

@dataclass
class Checkpoint:
    root: str
    model_index: dict
    pcfg: dict          # predictor/config.json
    vcfg: dict          # vision_encoder/config.json
    scfg: dict          # scheduler/scheduler_config.json
    mean: np.ndarray
    std: np.ndarray     # clipped at 1e-6
    pred: Dict[str, np.ndarray]
    enc: Dict[str, np.ndarray]
    # derived
    D: int = 0
    E: int = 0
    heads: int = 0
    dim_head: int = 0
    depth: int = 0
    H: int = 0
    A: int = 0
    P: int = 0
    grid_w: int = 0
    theta: float = 10000.0
    fusion: bool = False
    L: int = 0
    enc_heads: int = 0
    image_size: int = 0
    patch: int = 0
    enc_eps: float = 1e-12
    steps: int = 10
    split: Tuple[int, int, int] = (0, 0, 0)


def _load_json(path: str) -> dict:
    with open(path, "r", encoding="utf-8") as f:
        return json.load(f)


def load_checkpoint(root: str) -> Checkpoint:
    mi = _load_json(os.path.join(root, "model_index.json"))
    pc = _load_json(os.path.join(root, "predictor", "config.json"))
    vc = _load_json(os.path.join(root, "vision_encoder", "config.json"))
    sc = _load_json(os.path.join(root, "scheduler", "scheduler_config.json"))
    st = _load_json(os.path.join(root, "stats", "dataset_stats.json"))["action"]["default"]
    mean = np.asarray(st["global_mean"], dtype=np.float32)
    std = np.maximum(np.asarray(st["global_std"], dtype=np.float32), np.float32(1e-6))
    pred = read_safetensors(os.path.join(root, "predictor", "diffusion_pytorch_model.safetensors"))
    enc = read_safetensors(os.path.join(root, "vision_encoder", "model.safetensors"))
    enc = {(k[len("ijepa."):] if k.startswith("ijepa.") else k): v for k, v in enc.items()}
    ck = Checkpoint(root, mi, pc, vc, sc, mean, std, pred, enc)
    ck.E = int(pc["input_dim"])
    ck.D = ck.E if pc.get("token_dim") is None else int(pc["token_dim"])
    ck.heads = int(pc["heads"])
    ck.dim_head = int(pc["dim_head"])
    ck.depth = int(pc["depth"])
    ck.H = int(pc["action_block_size"]) * int(pc["num_transition"])
    ck.A = int(pc["action_dim"])
    ck.P = int(pc["context_length"])
    ck.grid_w = int(pc["grid_w"])
    assert int(pc["grid_h"]) * ck.grid_w == ck.P
    ck.theta = float(pc.get("rope_theta", 10000.0))
    ck.fusion = bool(pc.get("vision_feature_fusion_enabled", False))
    ck.L = int(vc["num_hidden_layers"])
    if ck.fusion:
        assert int(pc["vision_feature_fusion_num_layers"]) == ck.L
    ck.enc_heads = int(vc["num_attention_heads"])
    ck.image_size = int(vc["image_size"])
    ck.patch = int(vc["patch_size"])
    ck.enc_eps = float(vc.get("layer_norm_eps", 1e-12))  # HF IJepaConfig default when the field is absent
    assert int(vc["hidden_size"]) == ck.E
    assert (ck.image_size // ck.patch) ** 2 == ck.P, "encoder token count must equal context_length"
    assert vc.get("hidden_act", "gelu") == "gelu"
    ck.steps = int(mi.get("infer_steps", 10))
    ck.split = rope_split(ck.dim_head)
    return ck


# ----------------------------------------------------------------------------------------------------------------
# Model
# ----------------------------------------------------------------------------------------------------------------

def _t(params: Dict[str, np.ndarray], dtype) -> Dict[str, torch.Tensor]:
    return {k: torch.from_numpy(np.asarray(v, dtype=np.float32)).to(dtype) for k, v in params.items()}


def build_canvas(head: torch.Tensor, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    """compose_robotwin_triplet: head -> 256x320 on top, left | right -> 128x160 below. Inputs [3, h, w] in [0,1]."""
    for im in (head, left, right):
        if im.ndim != 3 or im.shape[0] != 3 or im.shape[2] * 3 != im.shape[1] * 4:
            raise ValueError(f"camera image must be RGB 4:3, got {tuple(im.shape)}")
    top = resize_aa(head, 256, 320)
    l = resize_aa(left, 128, 160)
    r = resize_aa(right, 128, 160)
    return torch.cat([top, torch.cat([l, r], dim=-1)], dim=-2)


def preprocess(canvas: torch.Tensor, image_size: int) -> torch.Tensor:
    x = canvas.clamp(0.0, 1.0)
    x = (x - 0.5) / 0.5
    return resize_aa(x, image_size, image_size)


def ijepa_encoder(ck: Checkpoint, pix: torch.Tensor, dtype,
                  forced: Optional[torch.Tensor] = None) -> Tuple[List[torch.Tensor], torch.Tensor]:
    """HF IJepaModel forward; returns (captured layer list with the last replaced by last_hidden_state, last_hidden).
    forced [L][Pe][E] (another run's captured layers): block i > 0 starts from forced[i - 1] instead of this run's
    own block i - 1, so each block is checked alone (tests/parity/int8_blocks.py)."""
    p = _t(ck.enc, dtype)
    eps = ck.enc_eps
    x = F.conv2d(pix[None].to(dtype), p["embeddings.patch_embeddings.projection.weight"],
                 p["embeddings.patch_embeddings.projection.bias"], stride=ck.patch)
    h = x.flatten(2).transpose(1, 2)[0]                     # [Pe, E], row-major over the patch grid
    h = h + p["embeddings.position_embeddings"][0]
    nh, E = ck.enc_heads, ck.E
    dh = E // nh
    captured = []
    for i in range(ck.L):
        pre = f"encoder.layer.{i}."
        if forced is not None and i > 0:
            h = forced[i - 1].to(dtype)
        a = layer_norm(h, eps, p[pre + "layernorm_before.weight"], p[pre + "layernorm_before.bias"])
        q = qlinear(a, p[pre + "attention.attention.query.weight"], p[pre + "attention.attention.query.bias"])
        k = qlinear(a, p[pre + "attention.attention.key.weight"], p[pre + "attention.attention.key.bias"])
        v = qlinear(a, p[pre + "attention.attention.value.weight"], p[pre + "attention.attention.value.bias"])
        T = h.shape[0]
        q, k, v = (z.view(T, nh, dh).transpose(0, 1) for z in (q, k, v))
        o = attention(q, k, v).transpose(0, 1).reshape(T, E)
        h = h + qlinear(o, p[pre + "attention.output.dense.weight"], p[pre + "attention.output.dense.bias"])
        m = layer_norm(h, eps, p[pre + "layernorm_after.weight"], p[pre + "layernorm_after.bias"])
        m = gelu(qlinear(m, p[pre + "intermediate.dense.weight"], p[pre + "intermediate.dense.bias"]))
        h = h + qlinear(m, p[pre + "output.dense.weight"], p[pre + "output.dense.bias"])
        captured.append(h)
    last = layer_norm(h, eps, p["layernorm.weight"], p["layernorm.bias"])
    captured[-1] = last
    return captured, last


def fuse(ck: Checkpoint, layers: List[torch.Tensor], last: torch.Tensor, dtype) -> torch.Tensor:
    p = _t(ck.pred, dtype)
    if not ck.fusion:
        return layer_norm(last, 1e-5)  # F.layer_norm(last_hidden_state), no affine, default eps
    w = torch.softmax(p["vision_fuser.layer_logits"].to(torch.float32), dim=0).to(dtype)
    acc = torch.zeros_like(layers[0])
    for l, f in enumerate(layers):
        acc = acc + layer_norm(f, 1e-5) * w[l]
    return layer_norm(acc, 1e-5, p["vision_fuser.post_fusion_norm.weight"], p["vision_fuser.post_fusion_norm.bias"])


def timestep_embedding(t: float, dtype, dim: int = 256, max_period: int = 10000) -> torch.Tensor:
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32) / half)
    args = torch.tensor([t], dtype=torch.float32) * freqs
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1).to(dtype)  # cos first


def time_embed(p: Dict[str, torch.Tensor], t: float, dtype) -> torch.Tensor:
    e = timestep_embedding(t, dtype)
    h = silu(linear(e, p["time_embedder.net.0.weight"], p["time_embedder.net.0.bias"]))
    return linear(h, p["time_embedder.net.2.weight"], p["time_embedder.net.2.bias"])  # [D]


class Predictor:
    """LeWAMModel action-only path: full-sequence (docs/model.md section 7.5) and KV-cached (section 7.6) forwards."""

    def __init__(self, ck: Checkpoint, dtype=torch.float32):
        self.ck = ck
        self.dtype = dtype
        self.p = _t(ck.pred, dtype)
        self.pos = position_ids(ck.P, ck.grid_w, ck.H)
        self.cos, self.sin = rope_tables(self.pos, ck.split, ck.theta, dtype)
        self.mask = self.inference_mask()

    def inference_mask(self) -> torch.Tensor:
        P, H = self.ck.P, self.ck.H
        m = torch.zeros(P + H, P + H, dtype=torch.bool)
        m[:P, :P] = True
        m[P:, :P] = True
        m[P:, P:] = torch.tril(torch.ones(H, H, dtype=torch.bool))
        return m

    def cond(self, t: float, task: int) -> torch.Tensor:
        return time_embed(self.p, t, self.dtype) + self.p["task_embed.weight"][task]

    def _mod(self, i: int, c: torch.Tensor) -> List[torch.Tensor]:
        p = self.p
        m = qlinear(silu(c), p[f"transformer.layers.{i}.adaLN_modulation.1.weight"],
                   p[f"transformer.layers.{i}.adaLN_modulation.1.bias"])
        return list(m.chunk(6, dim=-1))  # shift_msa, scale_msa, gate_msa, shift_mlp, scale_mlp, gate_mlp

    def _qkv(self, i: int, x: torch.Tensor, shift, scale, rows: slice, tables=None):
        p, ck = self.p, self.ck
        pre = f"transformer.layers.{i}.attn."
        h = modulate(layer_norm(x, 1e-6), shift, scale)                       # norm1 + modulate
        h = layer_norm(h, 1e-5, p[pre + "norm.weight"], p[pre + "norm.bias"])  # attn.norm
        q, k, v = qlinear(h, p[pre + "to_qkv.weight"]).chunk(3, dim=-1)
        q = rms_norm(q, p[pre + "norm_q.weight"], 1e-6)
        k = rms_norm(k, p[pre + "norm_k.weight"], 1e-6)
        T = x.shape[0]
        q, k, v = (z.view(T, ck.heads, ck.dim_head).transpose(0, 1) for z in (q, k, v))
        cos, sin = (self.cos[rows], self.sin[rows]) if tables is None else tables
        return rope_apply(q, cos, sin, ck.split), rope_apply(k, cos, sin, ck.split), v

    def _finish(self, i: int, x, o, gate, shift_ff, scale_ff, gate_ff):
        p = self.p
        pre = f"transformer.layers.{i}."
        T = x.shape[0]
        o = o.transpose(0, 1).reshape(T, -1)
        x = x + gate * qlinear(o, p[pre + "attn.to_out.0.weight"], p[pre + "attn.to_out.0.bias"])
        h = modulate(layer_norm(x, 1e-6), shift_ff, scale_ff)                 # norm2 + modulate
        h = gelu(qlinear(h, p[pre + "mlp.net.0.weight"], p[pre + "mlp.net.0.bias"]))
        return x + gate_ff * qlinear(h, p[pre + "mlp.net.3.weight"], p[pre + "mlp.net.3.bias"])

    def head(self, h: torch.Tensor) -> torch.Tensor:
        p = self.p
        h = layer_norm(h, 1e-5, p["transformer.norm.weight"], p["transformer.norm.bias"])
        return mlp(h, p, "action_head", alinear)

    # --- full sequence: Z0 | noisy actions, one pass with the section 4.4 mask ---
    def velocity_full(self, z0: torch.Tensor, x: torch.Tensor, t: float, task: int) -> torch.Tensor:
        ck = self.ck
        P, H = ck.P, ck.H
        a = mlp(x, self.p, "action_proj", alinear)
        h = torch.cat([z0, a], dim=0)
        c = torch.cat([self.cond(0.0, task).expand(P, -1), self.cond(t, task).expand(H, -1)], dim=0)
        for i in range(ck.depth):
            sm, cm, gm, sf, cf, gf = self._mod(i, c)
            q, k, v = self._qkv(i, h, sm, cm, slice(0, P + H))
            o = attention(q, k, v, self.mask)
            h = self._finish(i, h, o, gm, sf, cf, gf)
        return self.head(h[P:])

    # --- cached: prefill the vision K/V once, then action tokens only ---
    def prefill(self, z0: torch.Tensor, task: int):
        ck = self.ck
        P = ck.P
        c = self.cond(0.0, task).expand(P, -1)
        h = z0
        cache = []
        for i in range(ck.depth):
            sm, cm, gm, sf, cf, gf = self._mod(i, c)
            q, k, v = self._qkv(i, h, sm, cm, slice(0, P))
            cache.append((k, v))
            o = attention(q, k, v)
            h = self._finish(i, h, o, gm, sf, cf, gf)
        return cache

    def velocity_cached(self, cache, x: torch.Tensor, t: float, task: int) -> torch.Tensor:
        ck = self.ck
        P, H = ck.P, ck.H
        h = mlp(x, self.p, "action_proj", alinear)
        c = self.cond(t, task).expand(H, -1)
        amask = self.mask[P:]
        for i in range(ck.depth):
            sm, cm, gm, sf, cf, gf = self._mod(i, c)
            q, k, v = self._qkv(i, h, sm, cm, slice(P, P + H))
            kv_k = torch.cat([cache[i][0], k], dim=1)
            kv_v = torch.cat([cache[i][1], v], dim=1)
            o = attention(q, kv_k, kv_v, amask)
            h = self._finish(i, h, o, gm, sf, cf, gf)
        return self.head(h)


    # --- world model: upstream predict_future_state_hidden, one query grid at offset k, as a joint sequence ---
    def future_mask(self, k: int) -> torch.Tensor:  # noqa: D401
        """The training mask over Z0 (P) | clean A (H) | Q (P): Z0 sees Z0; clean row i sees Z0 and clean[0..i]; the
        grid sees Z0, clean[0, k) and its whole own grid; nothing else sees the grid."""
        P, H = self.ck.P, self.ck.H
        n = P + H + P
        m = torch.zeros(n, n, dtype=torch.bool)
        m[:, :P] = True
        m[P:P + H, P:P + H] = torch.tril(torch.ones(H, H, dtype=torch.bool))
        m[P + H:, P:P + k] = True
        m[P + H:, P + H:] = True
        return m

    def predict_future(self, z0: torch.Tensor, clean_x: torch.Tensor, task: int, k: int,
                       rope_offset: Optional[int] = None, seen: Optional[int] = None) -> torch.Tensor:
        """Predicted final-layer LayerNorm'd I-JEPA features [P, E] of the frame k action rows ahead: Z0 | the
        denoised chunk through action_proj (clean actions) | mask_token + query_pos_embed, every row conditioned on
        TimeEmb(0) + task, RoPE (i, -1, -1) for clean action i and (k, h, w) for the grid; transformer.norm on the
        grid rows, then next_feature_head. rope_offset / seen (the parity cases' sensitivity check only): the grid's
        RoPE t / the number of clean actions it sees, when they are to differ from k."""
        ck, p = self.ck, self.p
        P, H = ck.P, ck.H
        if not 1 <= k <= H:
            raise ValueError(f"future offset {k} outside [1, {H}]")
        a = mlp(clean_x.to(self.dtype), p, "action_proj", alinear)
        q = p["mask_token"].reshape(1, -1) + p["query_pos_embed"].reshape(P, -1)
        h = torch.cat([z0, a, q], dim=0)
        c = self.cond(0.0, task).expand(h.shape[0], -1)
        t = k if rope_offset is None else rope_offset
        pos = torch.cat([position_ids(P, ck.grid_w, H), future_position_ids(P, ck.grid_w, t)], dim=0)
        tables = rope_tables(pos, ck.split, ck.theta, self.dtype)
        mask = self.future_mask(k if seen is None else seen)
        for i in range(ck.depth):
            sm, cm, gm, sf, cf, gf = self._mod(i, c)
            qq, kk, vv = self._qkv(i, h, sm, cm, slice(None), tables)
            o = attention(qq, kk, vv, mask)
            h = self._finish(i, h, o, gm, sf, cf, gf)
        g = layer_norm(h[P + H:], 1e-5, p["transformer.norm.weight"], p["transformer.norm.bias"])
        return mlp(g, p, "next_feature_head")


def future_offsets(H: int) -> List[int]:
    """The offsets the parity cases check: 1, 8, 24, 32 where the horizon has them, plus H/2 and H."""
    return sorted({k for k in (1, 8, 24, 32) if k <= H} | {max(1, H // 2), H})


# ----------------------------------------------------------------------------------------------------------------
# Pipeline
# ----------------------------------------------------------------------------------------------------------------

def load_png(path: str) -> torch.Tensor:
    from PIL import Image
    im = Image.open(path)
    if im.mode != "RGB":
        raise ValueError(f"{path}: expected 8-bit RGB, got mode {im.mode}")
    a = np.asarray(im, dtype=np.uint8)
    return torch.from_numpy(a.astype(np.float32) / np.float32(255.0)).permute(2, 0, 1).contiguous()


def vision_stages(ck: Checkpoint, head: torch.Tensor, left: torch.Tensor, right: torch.Tensor,
                  dtype=torch.float32) -> Dict[str, torch.Tensor]:
    """Cameras -> canvas -> encoder input -> I-JEPA layers -> fused tokens (no predictor weights involved)."""
    out: Dict[str, torch.Tensor] = {}
    canvas = build_canvas(head, left, right)
    pix = preprocess(canvas, ck.image_size).to(dtype)
    out["canvas"] = canvas
    out["encoder_input"] = pix
    layers, last = ijepa_encoder(ck, pix, dtype)
    out["encoder_layers"] = torch.stack(layers, dim=0)
    out["fused"] = fuse(ck, layers, last, dtype)
    return out


# ----------------------------------------------------------------------------------------------------------------
# RTC guidance: Real-Time Chunking, Black, Galliker & Levine 2025 (arXiv 2506.07339), training-free inpainting with
# the identity-Jacobian approximation (no backward pass through the model), written from the paper's equations.
# The sampler below works in the paper's own frame on purpose: time tau from 0 (noise) to 1 (data), velocity
# u = data - noise, Euler step A <- A + dtau * u. LeWAM's scheduler runs sigma from 1 (noise) to 0 with
# x_sigma = sigma*noise + (1-sigma)*a and predicts v = noise - a, so tau = 1 - sigma, u = -v, dtau = -dt.
# ----------------------------------------------------------------------------------------------------------------

MAX_GUIDANCE_WEIGHT_DEFAULT = 10.0   # the runtime's documented default (ChunkGuidance::kDefaultMaxGuidanceWeight)


@dataclass
class Guidance:
    target: np.ndarray        # [rows, A] de-normalised actions the new chunk's rows 0..rows-1 should agree with
    delay: int                # d: rows < d weight 1
    execution_horizon: int    # s: rows d..s-1 decaying weight, rows >= s weight 0
    max_guidance_weight: float = MAX_GUIDANCE_WEIGHT_DEFAULT


def rtc_prefix_weights(H: int, rows: int, d: int, s: int) -> torch.Tensor:
    """Soft mask of paper eq. 5 over the H rows: 1 on [0, d); c*(e^c - 1)/(e - 1) on [d, s) with c decreasing
    linearly, c_i = (s - i)/(s - d + 1); 0 from s on, and 0 on rows without a target (i >= rows)."""
    w = torch.zeros(H, dtype=torch.float64)
    w[:min(d, H)] = 1.0
    n = s - d
    if n > 0:
        c = torch.linspace(1.0, 0.0, n + 2, dtype=torch.float64)[1:-1]   # (s-d)/(s-d+1) ... 1/(s-d+1)
        soft = c * torch.expm1(c) / (math.e - 1.0)
        lo, hi = d, min(s, H)
        if hi > lo:
            w[lo:hi] = soft[:hi - lo]
    w[rows:] = 0.0
    return w.to(torch.float32)


def rtc_guidance_weight(tau: float, beta: float) -> float:
    """min(beta, (1 - tau)/tau * 1/r^2) with r^2 = (1 - tau)^2 / (tau^2 + (1 - tau)^2); the infinities at tau = 0
    and tau = 1 become beta (LeRobot's nan_to_num(posinf=beta))."""
    t = torch.tensor(tau, dtype=torch.float64)
    ratio = torch.nan_to_num((1.0 - t) / t, posinf=beta)
    inv_r2 = torch.nan_to_num((t * t + (1.0 - t) ** 2) / (1.0 - t) ** 2, posinf=beta)
    g = torch.nan_to_num(ratio * inv_r2, posinf=beta)
    if float(t) == 0.0 or float(t) == 1.0:   # one factor is 0 * inf there in exact arithmetic: the weight is beta
        g = torch.tensor(beta, dtype=torch.float64)
    return float(torch.minimum(g, torch.tensor(beta, dtype=torch.float64)))


def guided_velocity(u: torch.Tensor, a_tau: torch.Tensor, tau: float, y: torch.Tensor, w: torch.Tensor,
                    beta: float) -> torch.Tensor:
    """Paper frame: clean estimate A1 = A_tau + (1 - tau) u; u' = u + g(tau) * W (Y - A1) (J = identity)."""
    a1 = a_tau + (1.0 - tau) * u
    return u + rtc_guidance_weight(tau, beta) * (w[:, None] * (y - a1))


def action_stages(ck: Checkpoint, fused: torch.Tensor, task: int, noise: np.ndarray, steps: Optional[int] = None,
                  shift: float = 1.0, path: str = "cached", dtype=torch.float32,
                  guidance: Optional[Guidance] = None, world_model: bool = False) -> Dict[str, torch.Tensor]:
    """Fused tokens -> vision_proj -> prefill -> Euler steps (optionally RTC-guided) -> de-normalised chunk;
    world_model: also the future pass's predicted features future_k{K} for K in future_offsets(H)."""
    if not (0 <= task < int(ck.pcfg["num_tasks"])):
        raise ValueError(f"task {task} out of range")
    steps = ck.steps if steps is None else steps
    sched = flow_match_schedule(steps, shift, int(ck.scfg.get("num_train_timesteps", 1000)))
    out: Dict[str, torch.Tensor] = {}
    pred = Predictor(ck, dtype)
    z0 = mlp(fused.to(dtype), pred.p, "vision_proj", qlinear)
    out["vision_tokens"] = z0
    x = torch.from_numpy(np.asarray(noise, dtype=np.float32).reshape(ck.H, ck.A)).to(dtype)
    std = torch.from_numpy(np.maximum(ck.std, np.float32(1e-6))).to(dtype)
    mean = torch.from_numpy(ck.mean).to(dtype)
    if guidance is not None:
        tgt = np.asarray(guidance.target, dtype=np.float32).reshape(-1, ck.A)
        rows = tgt.shape[0]
        if not (1 <= rows <= ck.H and 0 <= guidance.delay <= guidance.execution_horizon):
            raise ValueError(f"bad guidance: rows {rows}, d {guidance.delay}, s {guidance.execution_horizon}")
        y = torch.zeros(ck.H, ck.A, dtype=dtype)
        y[:rows] = (torch.from_numpy(tgt).to(dtype) - mean) / std          # the runtime's normalisation, inverted
        w = rtc_prefix_weights(ck.H, rows, guidance.delay, guidance.execution_horizon).to(dtype)
        out["guidance_weights"] = w
    cache = pred.prefill(z0, task) if path == "cached" else None
    velocities = []
    for kstep in range(steps):
        t = float(sched.timesteps[kstep])
        v = pred.velocity_cached(cache, x, t, task) if path == "cached" else pred.velocity_full(z0, x, t, task)
        velocities.append(v)
        if guidance is None:
            x = x + sched.dt[kstep].to(dtype) * v
        else:
            tau = 1.0 - float(sched.sigmas[kstep])                          # paper time of this step's state
            u = guided_velocity(-v, x, tau, y, w, float(guidance.max_guidance_weight))
            x = x + (-sched.dt[kstep]).to(dtype) * u
    out["first_velocity"] = velocities[0]
    out["velocities"] = torch.stack(velocities, dim=0)
    out["normalized_actions"] = x
    out["actions"] = x * std + mean
    if world_model and "mask_token" in ck.pred:
        for k in future_offsets(ck.H):
            out[f"future_k{k}"] = pred.predict_future(z0, x, task, k)
    return out


def run_pipeline(ck: Checkpoint, head: torch.Tensor, left: torch.Tensor, right: torch.Tensor, task: int,
                 noise: np.ndarray, steps: Optional[int] = None, shift: float = 1.0, path: str = "cached",
                 dtype=torch.float32, world_model: bool = False) -> Dict[str, torch.Tensor]:
    """One observation -> one chunk. Returns every stage named as in expected/ (plus a few extras)."""
    out = vision_stages(ck, head, left, right, dtype)
    out.update(action_stages(ck, out["fused"], task, noise, steps, shift, path, dtype, world_model=world_model))
    return out


STAGES = ["encoder_input", "encoder_layers", "fused", "vision_tokens", "first_velocity",
          "normalized_actions", "actions"]
