#include "gles_test_util.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <random>

#include "lewam/exporter/export.h"
#include "lewam/format/file_layout.h"
#include "lewam/kernels/pack.h"

namespace lewam::gles_test {

std::string temp_path(const std::string& name) {
  static std::atomic<int> n{0};
  return ::testing::TempDir() + "lewam_gles_" + std::to_string(::getpid()) + "_" + std::to_string(n++) + "_" + name;
}

Model tiny_model(WeightDtype dtype, uint64_t seed) {
  Model m;
  m.path = temp_path(dtype == WeightDtype::bf16 ? "tiny_bf16.lwm" : "tiny_f32.lwm");
  auto ck = exporter::make_synthetic_checkpoint(exporter::SyntheticKind::tiny, seed);
  exporter::ExportOptions eo;
  eo.dtype = dtype;
  auto r = exporter::export_model(ck, m.path, eo);
  EXPECT_TRUE(r.is_ok()) << r.message();
  if (!r.is_ok()) return m;
  auto f = format::WeightFile::open(m.path);
  EXPECT_TRUE(f.is_ok()) << f.message();
  if (f.is_ok()) m.file = std::move(f.value());
  ::unlink(m.path.c_str());
  return m;
}

ModelConfig odd_config(WeightDtype dtype) {
  ModelConfig c;
  c.weight_dtype = dtype;
  c.encoder.image_size = 56;
  c.encoder.patch_size = 14;
  c.encoder.channels = 3;
  c.encoder.hidden = 28;
  c.encoder.layers = 2;
  c.encoder.heads = 7;
  c.encoder.mlp = 56;
  auto& p = c.predictor;
  p.token_dim = 36;
  p.heads = 6;
  p.dim_head = 12;
  p.mlp = 50;
  p.depth = 2;
  p.action_dim = 3;
  p.horizon = 5;
  p.num_tasks = 2;
  p.grid_h = p.grid_w = 4;
  p.context_length = 16;
  auto split = format::rope_split(p.dim_head);
  EXPECT_TRUE(split.is_ok());
  if (split.is_ok()) {
    p.rope_dt = split->t;
    p.rope_dh = split->h;
    p.rope_dw = split->w;
  }
  p.fusion_enabled = 1;
  p.fusion_layers = c.encoder.layers;
  c.schedule.steps = 3;
  c.execute_steps = 5;
  return c;
}

Model random_model(const ModelConfig& cfg, uint64_t seed) {
  Model m;
  m.path = temp_path("random.lwm");
  auto w = format::WeightFileWriter::create(m.path, cfg);
  EXPECT_TRUE(w.is_ok()) << w.message();
  if (!w.is_ok()) return m;
  std::mt19937_64 g(seed);
  for (const auto& spec : format::expected_tensors(cfg)) {
    uint64_t n = 1;
    for (uint64_t d : spec.shape) n *= d;
    float lo = -0.5f, hi = 0.5f;
    const std::string& name = spec.name;
    auto ends = [&](const char* s) {
      const size_t k = std::char_traits<char>::length(s);
      return name.size() >= k && name.compare(name.size() - k, k, s) == 0;
    };
    if (spec.layout == kernels::Layout::panel16) {
      const float a = std::sqrt(3.0f / static_cast<float>(spec.shape[1]));
      lo = -a;
      hi = a;
    } else if (ends("ln1.w") || ends("ln2.w") || ends("ln.w") || ends("norm.w") || ends("q_norm.w") ||
               ends("k_norm.w") || ends("attn_ln.w") || ends("post.w") || name == "action.std") {
      lo = 0.8f;
      hi = 1.2f;
    }
    std::uniform_real_distribution<float> u(lo, hi);
    std::vector<float> v(n);
    for (auto& x : v) x = u(g);
    Status s;
    if (spec.layout == kernels::Layout::panel16) {
      const size_t rows = spec.shape[0], cols = spec.shape[1];
      if (spec.dtype == format::DType::bf16) {
        std::vector<uint16_t> p(kernels::packed_bytes(rows, cols, 2) / 2);
        kernels::pack_panel16_bf16(v.data(), rows, cols, p.data());
        s = (*w)->add(name, spec.dtype, spec.layout, spec.shape, p.data(), p.size() * 2);
      } else {
        std::vector<float> p(kernels::packed_bytes(rows, cols, 4) / 4);
        kernels::pack_panel16_f32(v.data(), rows, cols, p.data());
        s = (*w)->add(name, spec.dtype, spec.layout, spec.shape, p.data(), p.size() * 4);
      }
    } else {
      s = (*w)->add(name, spec.dtype, spec.layout, spec.shape, v.data(), v.size() * 4);
    }
    EXPECT_TRUE(s.is_ok()) << name << ": " << s.message();
  }
  Status fin = (*w)->finish();
  EXPECT_TRUE(fin.is_ok()) << fin.message();
  auto f = format::WeightFile::open(m.path);
  EXPECT_TRUE(f.is_ok()) << f.message();
  if (f.is_ok()) m.file = std::move(f.value());
  ::unlink(m.path.c_str());
  return m;
}

double rel_err(const std::vector<float>& got, const std::vector<float>& want) {
  if (got.size() != want.size()) return INFINITY;
  double scale = 0.0, err = 0.0;
  for (size_t i = 0; i < got.size(); ++i) {
    if (!std::isfinite(got[i]) || !std::isfinite(want[i])) return INFINITY;
    scale = std::max(scale, std::fabs(static_cast<double>(want[i])));
    err = std::max(err, std::fabs(static_cast<double>(got[i]) - want[i]));
  }
  if (scale == 0.0) return err == 0.0 ? 0.0 : INFINITY;
  return err / scale;
}

}  // namespace lewam::gles_test
