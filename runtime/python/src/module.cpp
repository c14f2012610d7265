// The _lewam extension module behind the lewam package (runtime/python/lewam/__init__.py re-exports it).
#include "bindings.h"
#include "lewam/kernels/kernels.h"

namespace lewam::python {

py::dict config_dict(const ModelConfig& c) {
  py::dict enc, pred, canvas, sched, d;
  const auto& e = c.encoder;
  enc["image_size"] = e.image_size, enc["patch_size"] = e.patch_size, enc["channels"] = e.channels;
  enc["hidden"] = e.hidden, enc["layers"] = e.layers, enc["heads"] = e.heads, enc["mlp"] = e.mlp;
  enc["ln_eps"] = e.ln_eps, enc["image_mean"] = e.image_mean, enc["image_std"] = e.image_std;
  const auto& p = c.predictor;
  pred["token_dim"] = p.token_dim, pred["heads"] = p.heads, pred["dim_head"] = p.dim_head, pred["mlp"] = p.mlp;
  pred["depth"] = p.depth, pred["action_dim"] = p.action_dim, pred["horizon"] = p.horizon;
  pred["num_tasks"] = p.num_tasks, pred["context_length"] = p.context_length;
  pred["grid_h"] = p.grid_h, pred["grid_w"] = p.grid_w, pred["rope_theta"] = p.rope_theta;
  pred["rope_dt"] = p.rope_dt, pred["rope_dh"] = p.rope_dh, pred["rope_dw"] = p.rope_dw;
  pred["fusion_enabled"] = bool(p.fusion_enabled), pred["fusion_layers"] = p.fusion_layers;
  pred["time_freq_dim"] = p.time_freq_dim, pred["norm_eps"] = p.norm_eps, pred["attn_ln_eps"] = p.attn_ln_eps;
  pred["qk_norm_eps"] = p.qk_norm_eps, pred["final_ln_eps"] = p.final_ln_eps, pred["fuse_eps"] = p.fuse_eps;
  const auto& v = c.canvas;
  canvas["canvas_h"] = v.canvas_h, canvas["canvas_w"] = v.canvas_w, canvas["head_h"] = v.head_h;
  canvas["head_w"] = v.head_w, canvas["wrist_h"] = v.wrist_h, canvas["wrist_w"] = v.wrist_w;
  sched["steps"] = c.schedule.steps, sched["shift"] = c.schedule.shift;
  sched["num_train_timesteps"] = c.schedule.num_train_timesteps;
  d["weight_dtype"] = c.weight_dtype == WeightDtype::f32 ? "f32" : c.weight_dtype == WeightDtype::bf16 ? "bf16" : "int8";
  d["action_mode"] = c.action_mode == ActionMode::absolute_joints ? "absolute" : "delta";
  d["execute_steps"] = c.execute_steps;
  d["encoder"] = enc, d["predictor"] = pred, d["canvas"] = canvas, d["schedule"] = sched;
  return d;
}

}  // namespace lewam::python

PYBIND11_MODULE(_lewam, m) {
  using namespace lewam::python;
  m.doc() = "LeWAM onboard runtime: Policy (inference), export (checkpoint -> .lwm), inspect (docs/python.md)";
  py::register_exception<Error>(m, "Error", PyExc_RuntimeError);
  bind_policy(m);
  bind_files(m);
  m.def("supported_isas", [] {
    std::vector<std::string> names;
    for (lewam::kernels::Isa i : lewam::kernels::supported_isas()) names.push_back(lewam::kernels::isa_name(i));
    return names;
  }, "The CPU kernel paths this CPU can run (Policy(isa=...)), portable first.");
}
