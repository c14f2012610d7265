#include "backend.h"

#include <algorithm>

#include "gles/gles_backend.h"

namespace lewam::model {

const char* buf_name(Buf b) {
  switch (b) {
    case Buf::enc_input: return "enc_input";
    case Buf::patches: return "patches";
    case Buf::enc_h: return "enc_h";
    case Buf::enc_a: return "enc_a";
    case Buf::enc_qkv: return "enc_qkv";
    case Buf::enc_mlp: return "enc_mlp";
    case Buf::fuse_acc: return "fuse_acc";
    case Buf::fused: return "fused";
    case Buf::vis_x: return "vis_x";
    case Buf::vis_n: return "vis_n";
    case Buf::vis_qkv: return "vis_qkv";
    case Buf::vis_attn: return "vis_attn";
    case Buf::vis_mlp: return "vis_mlp";
    case Buf::cond: return "cond";
    case Buf::mod: return "mod";
    case Buf::act_x: return "act_x";
    case Buf::act_v: return "act_v";
    case Buf::act_h: return "act_h";
    case Buf::act_n: return "act_n";
    case Buf::act_qkv: return "act_qkv";
    case Buf::act_attn: return "act_attn";
    case Buf::act_mlp: return "act_mlp";
    case Buf::guide_target: return "guide_target";
    case Buf::guide_weight: return "guide_weight";
    case Buf::observed: return "observed";
    case Buf::future_out: return "future_out";
    case Buf::count: break;
  }
  return "none";
}

ModelDims ModelDims::of(const ModelConfig& cfg) {
  const auto& e = cfg.encoder;
  const auto& p = cfg.predictor;
  ModelDims d;
  d.S = e.image_size;
  d.ps = e.patch_size;
  d.ch = e.channels;
  d.grid = d.ps ? d.S / d.ps : 0;
  d.Pe = d.grid * d.grid;
  d.E = e.hidden;
  d.Fe = e.mlp;
  d.He = e.heads;
  d.dhe = d.He ? d.E / d.He : 0;
  d.Kpatch = d.ch * d.ps * d.ps;
  d.D = p.token_dim;
  d.heads = p.heads;
  d.dh = p.dim_head;
  d.I = d.heads * d.dh;
  d.F = p.mlp;
  d.Hd = 4 * d.D;
  d.Fmax = std::max(d.F, d.Hd);
  d.P = p.context_length;
  d.H = p.horizon;
  d.A = p.action_dim;
  d.depth = p.depth;
  d.steps = cfg.schedule.steps;
  return d;
}

int buffer_phase(Buf b) {
  switch (b) {
    case Buf::enc_input: case Buf::patches: case Buf::enc_h: case Buf::enc_a: case Buf::enc_qkv:
    case Buf::enc_mlp: case Buf::fuse_acc:
      return 0;
    case Buf::vis_x: case Buf::vis_n: case Buf::vis_qkv: case Buf::vis_attn: case Buf::vis_mlp:
      return 1;
    case Buf::act_x: case Buf::act_v: case Buf::act_h: case Buf::act_n: case Buf::act_qkv: case Buf::act_attn:
    case Buf::act_mlp:
      return 2;
    default:
      return -1;  // fused, cond, mod, guide_target, guide_weight, observed, future_out
  }
}

size_t buffer_floats(const ModelConfig& cfg, Buf b, bool world_model) {
  const ModelDims d = ModelDims::of(cfg);
  const size_t S = d.S, ps = d.ps, ch = d.ch, Pe = d.Pe, E = d.E, Fe = d.Fe;
  const size_t D = d.D, I = d.I, P = d.P, H = d.H, A = d.A, depth = d.depth, rows = d.steps + 1, Fmax = d.Fmax;
  const bool fusion = cfg.predictor.fusion_enabled != 0;
  switch (b) {
    case Buf::enc_input: return ch * S * S;
    case Buf::patches: return Pe * ch * ps * ps;
    case Buf::enc_h:
    case Buf::enc_a:
    case Buf::fused: return Pe * E;
    case Buf::enc_qkv: return Pe * 3 * E;
    case Buf::enc_mlp: return Pe * Fe;
    case Buf::fuse_acc: return fusion ? Pe * E : 0;
    case Buf::vis_x:
    case Buf::vis_n: return P * D;
    case Buf::vis_qkv: return P * 3 * I;
    case Buf::vis_attn: return P * I;
    case Buf::vis_mlp: return P * Fmax;
    case Buf::cond: return rows * D;
    case Buf::mod: return depth * rows * 6 * D;
    case Buf::act_x:
    case Buf::act_v:
    case Buf::guide_target: return H * A;
    case Buf::act_h:
    case Buf::act_n: return H * D;
    case Buf::act_qkv: return H * 3 * I;
    case Buf::act_attn: return H * I;
    case Buf::act_mlp: return H * Fmax;
    case Buf::guide_weight: return H;
    case Buf::observed: return world_model ? Pe * E : 0;
    case Buf::future_out: return world_model ? P * E : 0;
    case Buf::count: break;
  }
  return 0;
}

const char* to_string(BackendKind k) {
  switch (k) {
    case BackendKind::cpu: return "cpu";
    case BackendKind::gles: return "gles";
    case BackendKind::automatic: return "auto";
  }
  return "?";
}

bool backend_kind_from_name(const std::string& s, BackendKind& out) {
  if (s == "cpu") out = BackendKind::cpu;
  else if (s == "gles") out = BackendKind::gles;
  else if (s == "auto") out = BackendKind::automatic;
  else return false;
  return true;
}

Result<std::unique_ptr<Backend>> create_backend(BackendKind kind, const ModelConfig& cfg,
                                                const format::WeightFile& file, const BackendOptions& options) {
  switch (kind) {
    case BackendKind::cpu:
      return create_cpu_backend(cfg, file, options);
    case BackendKind::gles:
      return create_gles_backend(cfg, file, options);
    case BackendKind::automatic:
      // GLES only on a hardware GPU: a software renderer (llvmpipe) is far slower than the CPU kernels. A hardware
      // GPU that then fails to create the backend (out of memory, a missing capability) falls back to the CPU with
      // the reason in the backend's name, so the robot still runs; asking for gles explicitly gets the error.
      if (gles_hardware_gpu_available()) {
        auto g = create_gles_backend(cfg, file, options);
        if (g) return g;
        auto c = create_cpu_backend(cfg, file, options);
        if (c) c.value()->set_note("GLES unavailable: " + g.message());
        return c;
      }
      return create_cpu_backend(cfg, file, options);
  }
  return Result<std::unique_ptr<Backend>>::failure("unknown backend kind");
}

}  // namespace lewam::model
