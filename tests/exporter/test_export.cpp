// lewam-export end to end on hand-written upstream-layout checkpoints: values, packing, precomputed tables, and
// every kind of bad checkpoint named in one error.
#include <gtest/gtest.h>
#include <sys/stat.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <cstdio>
#include <fstream>

#include "lewam/exporter/export.h"
#include "lewam/format/panel16.h"
#include "lewam/format/file_layout.h"
#include "lewam/format/weight_file.h"
#include "tiny_checkpoint.h"

namespace lewam {
namespace {

using exporter::Checkpoint;
using exporter::ExportOptions;
using format::WeightFile;
using test::TinySpec;

struct Exported {
  test::TinyCheckpoint ck;
  std::unique_ptr<WeightFile> file;
  std::string error;
  std::string path;
};

class ExportTest : public ::testing::Test {
 protected:
  void TearDown() override {
    for (auto& d : dirs_) test::remove_tree(d);
  }
  Exported run(const TinySpec& spec, ExportOptions opt = {}) {
    Exported e;
    const std::string dir = test::temp_dir("export");
    dirs_.push_back(dir);
    e.ck = test::write_tiny_checkpoint(dir, spec);
    auto ck = exporter::load_checkpoint_dir(dir);
    if (!ck) {
      e.error = ck.message();
      return e;
    }
    const std::string out = dir + "/model.lwm";
    e.path = out;
    auto rep = exporter::export_model(*ck, out, opt);
    if (!rep) {
      e.error = rep.message();
      return e;
    }
    auto f = WeightFile::open(out);
    if (!f) {
      e.error = "reopen: " + f.message();
      return e;
    }
    e.file = std::move(*f);
    return e;
  }
  std::string error_of(const TinySpec& spec, ExportOptions opt = {}) {
    Exported e = run(spec, opt);
    EXPECT_FALSE(e.error.empty()) << "bad checkpoint was exported";
    return e.error;
  }
  std::vector<std::string> dirs_;
};

// Logical [n][k] matrix of a stored tensor, widened to fp32.
std::vector<float> logical(const format::TensorView& t) {
  const size_t n = t.shape[0], k = t.ndim > 1 ? t.shape[1] : 1;
  std::vector<float> v(t.elements());
  for (size_t r = 0; r < n; ++r)
    for (size_t c = 0; c < k; ++c) {
      float x;
      if (t.layout == format::Layout::panel16)
        x = t.dtype == format::DType::bf16 ? format::packed_at_bf16(t.bf16(), n, k, r, c)
            : t.dtype == format::DType::i8 ? float(format::packed_at_i8(t.i8(), n, k, r, c))
                                           : format::packed_at_f32(t.f32(), n, k, r, c);
      else
        x = t.f32()[r * k + c];
      v[r * k + c] = x;
    }
  return v;
}

std::vector<float> concat(std::initializer_list<const std::vector<float>*> parts) {
  std::vector<float> v;
  for (auto* p : parts) v.insert(v.end(), p->begin(), p->end());
  return v;
}

// Independent copy of the mapping upstream name(s) → file name, for every weight the exporter copies.
std::vector<std::pair<std::string, std::vector<float>>> expected_copies(const test::TinyCheckpoint& ck,
                                                                         const TinySpec& s) {
  std::vector<std::pair<std::string, std::vector<float>>> m;
  auto& P = ck.predictor;
  auto& E = ck.encoder;
  m.push_back({"enc.patch.w", E.at("embeddings.patch_embeddings.projection.weight")});
  m.push_back({"enc.patch.b", E.at("embeddings.patch_embeddings.projection.bias")});
  m.push_back({"enc.pos", E.at("embeddings.position_embeddings")});
  for (uint32_t l = 0; l < s.enc_layers; ++l) {
    const std::string u = "encoder.layer." + std::to_string(l) + ".", o = "enc." + std::to_string(l) + ".";
    const std::string a = u + "attention.attention.";
    m.push_back({o + "qkv.w", concat({&E.at(a + "query.weight"), &E.at(a + "key.weight"), &E.at(a + "value.weight")})});
    m.push_back({o + "qkv.b", concat({&E.at(a + "query.bias"), &E.at(a + "key.bias"), &E.at(a + "value.bias")})});
    m.push_back({o + "ln1.w", E.at(u + "layernorm_before.weight")});
    m.push_back({o + "ln1.b", E.at(u + "layernorm_before.bias")});
    m.push_back({o + "proj.w", E.at(u + "attention.output.dense.weight")});
    m.push_back({o + "proj.b", E.at(u + "attention.output.dense.bias")});
    m.push_back({o + "ln2.w", E.at(u + "layernorm_after.weight")});
    m.push_back({o + "ln2.b", E.at(u + "layernorm_after.bias")});
    m.push_back({o + "fc1.w", E.at(u + "intermediate.dense.weight")});
    m.push_back({o + "fc1.b", E.at(u + "intermediate.dense.bias")});
    m.push_back({o + "fc2.w", E.at(u + "output.dense.weight")});
    m.push_back({o + "fc2.b", E.at(u + "output.dense.bias")});
  }
  m.push_back({"enc.ln.w", E.at("layernorm.weight")});
  m.push_back({"enc.ln.b", E.at("layernorm.bias")});
  m.push_back({"fuse.post.w", P.at("vision_fuser.post_fusion_norm.weight")});
  m.push_back({"fuse.post.b", P.at("vision_fuser.post_fusion_norm.bias")});
  for (auto [o, u] : {std::pair{"vproj", "vision_proj"}, {"aproj", "action_proj"}, {"ahead", "action_head"}}) {
    m.push_back({std::string(o) + ".fc1.w", P.at(std::string(u) + ".net.0.weight")});
    m.push_back({std::string(o) + ".fc1.b", P.at(std::string(u) + ".net.0.bias")});
    m.push_back({std::string(o) + ".fc2.w", P.at(std::string(u) + ".net.3.weight")});
    m.push_back({std::string(o) + ".fc2.b", P.at(std::string(u) + ".net.3.bias")});
  }
  m.push_back({"task_embed", P.at("task_embed.weight")});
  for (uint32_t i = 0; i < s.depth; ++i) {
    const std::string u = "transformer.layers." + std::to_string(i) + ".", o = "pred." + std::to_string(i) + ".";
    for (auto [a, b] : std::initializer_list<std::pair<const char*, const char*>>{
             {"ada.w", "adaLN_modulation.1.weight"}, {"ada.b", "adaLN_modulation.1.bias"},
             {"attn_ln.w", "attn.norm.weight"}, {"attn_ln.b", "attn.norm.bias"}, {"qkv.w", "attn.to_qkv.weight"},
             {"q_norm.w", "attn.norm_q.weight"}, {"k_norm.w", "attn.norm_k.weight"}, {"out.w", "attn.to_out.0.weight"},
             {"out.b", "attn.to_out.0.bias"}, {"fc1.w", "mlp.net.0.weight"}, {"fc1.b", "mlp.net.0.bias"},
             {"fc2.w", "mlp.net.3.weight"}, {"fc2.b", "mlp.net.3.bias"}})
      m.push_back({o + a, P.at(u + b)});
  }
  m.push_back({"pred.norm.w", P.at("transformer.norm.weight")});
  m.push_back({"pred.norm.b", P.at("transformer.norm.bias")});
  return m;
}

// Independent time embedding: double precision throughout (cos first, then sin; SiLU; two linears).
std::vector<double> ref_time_emb(const test::TinyCheckpoint& ck, uint32_t D, double t) {
  const auto& w0 = ck.predictor.at("time_embedder.net.0.weight");
  const auto& b0 = ck.predictor.at("time_embedder.net.0.bias");
  const auto& w2 = ck.predictor.at("time_embedder.net.2.weight");
  const auto& b2 = ck.predictor.at("time_embedder.net.2.bias");
  std::vector<double> emb(256), h(4 * D), out(D);
  for (int j = 0; j < 128; ++j) {
    const double f = std::exp(-std::log(10000.0) * j / 128.0);
    emb[j] = std::cos(t * f);
    emb[128 + j] = std::sin(t * f);
  }
  for (uint32_t o = 0; o < 4 * D; ++o) {
    double a = b0[o];
    for (int k = 0; k < 256; ++k) a += w0[o * 256 + k] * emb[k];
    h[o] = a / (1 + std::exp(-a));
  }
  for (uint32_t o = 0; o < D; ++o) {
    double a = b2[o];
    for (uint32_t k = 0; k < 4 * D; ++k) a += w2[o * 4 * D + k] * h[k];
    out[o] = a;
  }
  return out;
}

TEST_F(ExportTest, F32RoundTripCopiesEveryTensorExactly) {
  TinySpec s;
  Exported e = run(s);
  ASSERT_TRUE(e.error.empty()) << e.error;
  const auto& f = *e.file;
  const ModelConfig& c = f.config();
  EXPECT_EQ(c.weight_dtype, WeightDtype::f32);
  EXPECT_EQ(c.encoder.hidden, s.E);
  EXPECT_EQ(c.encoder.layers, s.enc_layers);
  EXPECT_EQ(c.encoder.image_size, s.image);
  EXPECT_FLOAT_EQ(c.encoder.ln_eps, 1e-6f);
  EXPECT_EQ(c.predictor.token_dim, s.D);
  EXPECT_EQ(c.predictor.heads, s.heads);
  EXPECT_EQ(c.predictor.dim_head, s.dim_head);
  EXPECT_EQ(c.predictor.horizon, s.block * s.ntrans);
  EXPECT_EQ(c.predictor.context_length, s.grid * s.grid);
  EXPECT_EQ(c.predictor.rope_dt + c.predictor.rope_dh + c.predictor.rope_dw, s.dim_head);
  EXPECT_EQ(c.predictor.fusion_layers, s.enc_layers);
  EXPECT_EQ(c.schedule.steps, 10u);      // model_index.json infer_steps
  EXPECT_EQ(c.schedule.shift, 1.0f);     // not the scheduler config's stored 3.0: deployment passes 1.0
  EXPECT_EQ(c.execute_steps, 4u);        // min(24, horizon)
  EXPECT_EQ(c.arena_bytes, 0u) << "the file carries the logical model; memory plans are the backends'";
  for (const auto& [name, want] : expected_copies(e.ck, s)) {
    const auto* t = f.find(name);
    ASSERT_NE(t, nullptr) << name;
    EXPECT_EQ(logical(*t), want) << name;
  }
  // AdaFuse weights: softmax over the layer axis, per channel.
  const auto& lg = e.ck.predictor.at("vision_fuser.layer_logits");
  const auto fw = logical(*f.find("fuse.weights"));
  for (uint32_t ch = 0; ch < s.E; ++ch) {
    double z = 0, sum = 0;
    for (uint32_t l = 0; l < s.enc_layers; ++l) z += std::exp(double(lg[l * s.E + ch]));
    for (uint32_t l = 0; l < s.enc_layers; ++l) {
      EXPECT_NEAR(fw[l * s.E + ch], std::exp(double(lg[l * s.E + ch])) / z, 1e-7);
      sum += fw[l * s.E + ch];
    }
    EXPECT_NEAR(sum, 1.0, 1e-6);
  }
  // Action stats, std clipped at 1e-6.
  const auto mean = logical(*f.find("action.mean")), stdv = logical(*f.find("action.std"));
  for (uint32_t i = 0; i < s.A; ++i) {
    EXPECT_EQ(mean[i], e.ck.mean[i]);
    EXPECT_EQ(stdv[i], i == 0 ? 1e-6f : e.ck.std[i]);
  }
}

TEST_F(ExportTest, ScheduleAndTimeEmbeddingsMatchTheSpec) {
  Exported e = run(TinySpec{});
  ASSERT_TRUE(e.error.empty()) << e.error;
  const auto& f = *e.file;
  // docs/model.md §8.1, shift 1, 10 steps
  const double sig[] = {1.0, 0.889, 0.778, 0.667, 0.556, 0.445, 0.334, 0.223, 0.112, 0.001, 0.0};
  const double ts[] = {1000, 889, 778, 667, 556, 445, 334, 223, 112, 1};
  const auto sigmas = logical(*f.find("sched.sigmas")), dt = logical(*f.find("sched.dt")), t = logical(*f.find("sched.t"));
  ASSERT_EQ(sigmas.size(), 11u);
  for (int i = 0; i < 11; ++i) EXPECT_NEAR(sigmas[i], sig[i], 2e-7) << i;
  EXPECT_EQ(sigmas[9], 0.001f);
  EXPECT_EQ(sigmas[10], 0.0f);
  for (int i = 0; i < 10; ++i) {
    EXPECT_NEAR(t[i], ts[i], 1e-4) << i;
    EXPECT_EQ(dt[i], sigmas[i + 1] - sigmas[i]);
  }
  EXPECT_NEAR(dt[6], -0.11099999, 1e-8);  // the fp32 value docs/model.md §8.1 lists for step 6
  EXPECT_NEAR(dt[9], -0.001, 1e-9);
  // time.emb: row 0 = TimeEmb(0), row k+1 = TimeEmb(t_k)
  const uint32_t D = f.config().predictor.token_dim;
  const auto emb = logical(*f.find("time.emb"));
  ASSERT_EQ(emb.size(), 11u * D);
  for (int k = 0; k <= 10; ++k) {
    const auto ref = ref_time_emb(e.ck, D, k == 0 ? 0.0 : double(t[k - 1]));
    for (uint32_t o = 0; o < D; ++o) EXPECT_NEAR(emb[k * D + o], ref[o], 5e-4) << "row " << k << " col " << o;
  }
}

TEST_F(ExportTest, RopeTablesFollowTheSplitAndPositions) {
  TinySpec s;
  s.dim_head = 16;  // split (4, 6, 6)
  s.grid = 2;
  Exported e = run(s);
  ASSERT_TRUE(e.error.empty()) << e.error;
  const auto& p = e.file->config().predictor;
  EXPECT_EQ(p.rope_dt, 4u);
  EXPECT_EQ(p.rope_dh, 6u);
  EXPECT_EQ(p.rope_dw, 6u);
  const auto cs = logical(*e.file->find("rope.cos")), sn = logical(*e.file->find("rope.sin"));
  const uint32_t P = p.context_length, H = p.horizon, half = 8;
  ASSERT_EQ(cs.size(), size_t(P + H) * half);
  const uint32_t dims[3] = {4, 6, 6};
  for (uint32_t r = 0; r < P + H; ++r) {
    const double pos[3] = {r < P ? 0.0 : double(r - P), r < P ? double(r / 2) : -1.0, r < P ? double(r % 2) : -1.0};
    uint32_t col = 0;
    for (int a = 0; a < 3; ++a)
      for (uint32_t i = 0; i < dims[a] / 2; ++i, ++col) {
        const double ang = pos[a] / std::pow(10000.0, 2.0 * i / dims[a]);
        EXPECT_NEAR(cs[r * half + col], std::cos(ang), 2e-6) << r << "," << col;
        EXPECT_NEAR(sn[r * half + col], std::sin(ang), 2e-6) << r << "," << col;
      }
  }
}

// The world-model group: mask_token, query_pos_embed and next_feature_head copied exactly (the head f32 in an int8
// file), the query grids' RoPE table at positions (k, p / grid_w, p % grid_w), k = 1..H, and a 1.2 file.
TEST_F(ExportTest, WorldModelTensorsAreCopiedAndTheirRopeTableFollowsTheGrids) {
  for (WeightDtype dt : {WeightDtype::f32, WeightDtype::int8}) {
    TinySpec s;
    s.dim_head = 16;  // split (4, 6, 6)
    s.grid = 2;
    ExportOptions o;
    o.dtype = dt;
    Exported e = run(s, o);
    ASSERT_TRUE(e.error.empty()) << e.error;
    EXPECT_EQ(e.file->version_minor(), 2);
    const auto& P = e.ck.predictor;
    for (auto [ours, up] : std::initializer_list<std::pair<const char*, const char*>>{
             {"future.mask_token", "mask_token"}, {"future.query_pos", "query_pos_embed"},
             {"future.head.fc1.w", "next_feature_head.net.0.weight"}, {"future.head.fc1.b", "next_feature_head.net.0.bias"},
             {"future.head.fc2.w", "next_feature_head.net.3.weight"}, {"future.head.fc2.b", "next_feature_head.net.3.bias"}}) {
      const auto* t = e.file->find(ours);
      ASSERT_NE(t, nullptr) << ours;
      EXPECT_EQ(t->dtype, format::DType::f32) << ours;
      EXPECT_EQ(logical(*t), P.at(up)) << ours;
    }
    const auto& p = e.file->config().predictor;
    const auto cs = logical(*e.file->find("future.rope.cos")), sn = logical(*e.file->find("future.rope.sin"));
    const uint32_t Pn = p.context_length, H = p.horizon, half = 8;
    ASSERT_EQ(cs.size(), size_t(H) * Pn * half);
    const uint32_t dims[3] = {4, 6, 6};
    for (uint32_t r = 0; r < H * Pn; ++r) {
      const uint32_t patch = r % Pn;
      const double pos[3] = {double(r / Pn + 1), double(patch / 2), double(patch % 2)};
      uint32_t col = 0;
      for (int a = 0; a < 3; ++a)
        for (uint32_t i = 0; i < dims[a] / 2; ++i, ++col) {
          const double ang = pos[a] / std::pow(10000.0, 2.0 * i / dims[a]);
          EXPECT_NEAR(cs[r * half + col], std::cos(ang), 2e-6) << r << "," << col;
          EXPECT_NEAR(sn[r * half + col], std::sin(ang), 2e-6) << r << "," << col;
        }
    }
  }
}

// A checkpoint without the head (or with only part of it), or --no-world-model, exports without the group: the file
// stays 1.0 (f32) / 1.1 (int8), byte-compatible with older readers.
TEST_F(ExportTest, WithoutTheWholeHeadTheFileHasNoWorldModelTensors) {
  for (int variant = 0; variant < 3; ++variant)
    for (WeightDtype dt : {WeightDtype::f32, WeightDtype::int8}) {
      TinySpec s;
      ExportOptions o;
      if (variant == 0) s.include_unused = false;
      else if (variant == 1) s.drop = {"next_feature_head.net.3.bias"};
      else o.world_model = false;
      o.dtype = dt;
      Exported e = run(s, o);
      ASSERT_TRUE(e.error.empty()) << e.error;
      EXPECT_EQ(e.file->version_minor(), dt == WeightDtype::int8 ? 1 : 0);
      for (const auto& t : e.file->tensors()) EXPECT_NE(t.name.rfind("future.", 0), 0u) << t.name;
    }
}

TEST_F(ExportTest, Bf16ExportRoundsToNearestEvenAndKeepsVectorsF32) {
  TinySpec s;
  ExportOptions o;
  o.dtype = WeightDtype::bf16;
  Exported e = run(s, o);
  ASSERT_TRUE(e.error.empty()) << e.error;
  EXPECT_EQ(e.file->config().weight_dtype, WeightDtype::bf16);
  for (const auto& [name, want] : expected_copies(e.ck, s)) {
    const auto* t = e.file->find(name);
    ASSERT_NE(t, nullptr);
    const auto got = logical(*t);
    if (t->layout == format::Layout::panel16) {
      ASSERT_EQ(t->dtype, format::DType::bf16) << name;
      for (size_t i = 0; i < want.size(); ++i) ASSERT_EQ(got[i], test::round_to("BF16", want[i])) << name << " " << i;
    } else {
      EXPECT_EQ(t->dtype, format::DType::f32) << name;
      EXPECT_EQ(got, want) << name;
    }
  }
}

// int8: the quantized linears are i8 with their per-channel scales (q·scale within half a step of every weight,
// and the row maximum exactly ±127), every other packed weight and every vector f32 and exact; the file is 1.1
// and a 1.0 header on it is refused.
TEST_F(ExportTest, Int8ExportQuantizesTheBigLinearsPerChannelAndKeepsTheRestExact) {
  TinySpec s;
  ExportOptions o;
  o.dtype = WeightDtype::int8;
  Exported e = run(s, o);
  ASSERT_TRUE(e.error.empty()) << e.error;
  EXPECT_EQ(e.file->config().weight_dtype, WeightDtype::int8);
  EXPECT_EQ(e.file->version_minor(), 2);  // the checkpoint has the world-model head (1.1 without it: below)
  size_t quantized = 0;
  for (const auto& [name, want] : expected_copies(e.ck, s)) {
    const auto* t = e.file->find(name);
    ASSERT_NE(t, nullptr);
    if (t->dtype != format::DType::i8) {
      // the action ends' matrices in bf16 (rounded to nearest even), everything else f32 and exact
      const bool action_end = (name.rfind("aproj.", 0) == 0 || name.rfind("ahead.", 0) == 0) &&
                              t->layout == format::Layout::panel16;
      EXPECT_EQ(t->dtype, action_end ? format::DType::bf16 : format::DType::f32) << name;
      std::vector<float> expect = want;
      if (action_end)
        for (float& v : expect) v = format::bf16_to_f32(format::f32_to_bf16(v));
      EXPECT_EQ(logical(*t), expect) << name;
      continue;
    }
    ++quantized;
    const auto* sc = e.file->find(name + "_scale");
    ASSERT_NE(sc, nullptr) << name;
    const size_t n = t->shape[0], k = t->shape[1];
    for (size_t r = 0; r < n; ++r) {
      int qmax = 0;
      for (size_t c = 0; c < k; ++c) {
        const int q = format::packed_at_i8(t->i8(), n, k, r, c);
        qmax = std::max(qmax, std::abs(q));
        ASSERT_LE(std::fabs(q * sc->f32()[r] - want[r * k + c]), 0.5f * sc->f32()[r] * 1.0001f) << name << " " << r;
      }
      EXPECT_EQ(qmax, sc->f32()[r] > 0 ? 127 : 0) << name << " row " << r;
    }
  }
  EXPECT_GE(quantized, 10u);
  EXPECT_EQ(e.file->find("enc.patch.w")->dtype, format::DType::f32);
  EXPECT_EQ(e.file->find("ahead.fc2.w")->dtype, format::DType::bf16);
  EXPECT_EQ(e.file->find("ahead.fc2.b")->dtype, format::DType::f32);
  EXPECT_EQ(e.file->find("pred.0.qkv.w")->dtype, format::DType::i8);

  {
    std::fstream f(e.path, std::ios::in | std::ios::out | std::ios::binary);
    uint8_t h[format::kHeaderBytes];
    f.read(reinterpret_cast<char*>(h), sizeof h);
    format::store_u16(h + format::hdr::version_minor, 0);
    format::reseal_header(h);
    f.seekp(0);
    f.write(reinterpret_cast<const char*>(h), sizeof h);
  }
  auto r = format::WeightFile::open(e.path);
  ASSERT_FALSE(r.is_ok());
  EXPECT_NE(r.message().find("weight_dtype int8 needs format version 1.1"), std::string::npos) << r.message();
}

// --smooth leaves the function of every LayerNorm + linear pair unchanged (g, b / s and W[:, j] · s) and changes
// nothing else; an f32 export ignores it.
TEST_F(ExportTest, SmoothingFoldsIntoTheLayerNormsOnlyForInt8) {
  TinySpec s;
  ExportOptions o;
  o.dtype = WeightDtype::int8;
  Exported plain = run(s, o);
  o.smooth = true;
  Exported sm = run(s, o);
  ASSERT_TRUE(plain.error.empty() && sm.error.empty()) << plain.error << sm.error;
  const auto* g0 = plain.file->find("enc.0.ln1.w");
  const auto* g1 = sm.file->find("enc.0.ln1.w");
  ASSERT_TRUE(g0 && g1);
  EXPECT_NE(logical(*g0), logical(*g1));
  EXPECT_EQ(logical(*plain.file->find("enc.0.ln1.w")).size(), logical(*sm.file->find("enc.0.ln1.w")).size());
  EXPECT_EQ(logical(*plain.file->find("enc.0.proj.w_scale")), logical(*sm.file->find("enc.0.proj.w_scale")));
  EXPECT_NE(logical(*plain.file->find("pred.0.attn_ln.b")), logical(*sm.file->find("pred.0.attn_ln.b")));
  ExportOptions f;
  f.smooth = true;
  Exported f32 = run(s, f);
  Exported f32_plain = run(s);
  ASSERT_TRUE(f32.error.empty()) << f32.error;
  EXPECT_EQ(logical(*f32.file->find("enc.0.ln1.w")), logical(*f32_plain.file->find("enc.0.ln1.w")));
}

TEST_F(ExportTest, Bf16AndF16SourcesWidenExactly) {
  for (const char* dt : {"BF16", "F16"}) {
    TinySpec s;
    s.dtype = dt;
    Exported e = run(s);
    ASSERT_TRUE(e.error.empty()) << dt << ": " << e.error;
    for (const auto& [name, want] : expected_copies(e.ck, s)) EXPECT_EQ(logical(*e.file->find(name)), want) << dt << name;
  }
}

TEST_F(ExportTest, UpstreamVariantsAreAccepted) {
  TinySpec s;
  s.token_dim_null = true;      // None → input_dim (D == E here)
  s.ijepa_prefix = true;        // "ijepa." prefix stripped
  s.qkv_bias = false;           // zero q/k/v bias in the file
  s.encoder_erase = {"layer_norm_eps"};  // HF default 1e-12
  s.model_index_patch = {{"infer_steps", 7}};
  Exported e = run(s);
  ASSERT_TRUE(e.error.empty()) << e.error;
  EXPECT_EQ(e.file->config().encoder.ln_eps, 1e-12f);
  EXPECT_EQ(e.file->config().schedule.steps, 7u);
  for (float v : logical(*e.file->find("enc.0.qkv.b"))) EXPECT_EQ(v, 0.0f);
}

TEST_F(ExportTest, FusionOffHasNoFuseTensors) {
  TinySpec s;
  s.fusion = false;
  Exported e = run(s);
  ASSERT_TRUE(e.error.empty()) << e.error;
  EXPECT_EQ(e.file->config().predictor.fusion_enabled, 0u);
  for (const auto& t : e.file->tensors()) EXPECT_NE(t.name.rfind("fuse.", 0), 0u) << t.name;
}

TEST_F(ExportTest, StepsShiftAndModeOverrides) {
  ExportOptions o;
  o.steps = 4;
  o.shift = 3.0;
  o.action_mode = ActionMode::delta_joints;
  o.execute_steps = 2;
  Exported e = run(TinySpec{}, o);
  ASSERT_TRUE(e.error.empty()) << e.error;
  const auto& c = e.file->config();
  EXPECT_EQ(c.schedule.steps, 4u);
  EXPECT_EQ(c.schedule.shift, 3.0f);
  EXPECT_EQ(c.action_mode, ActionMode::delta_joints);
  EXPECT_EQ(c.execute_steps, 2u);
  // Independent: the init grid's sigma_min is itself shifted, then linspace and the shift again (float64).
  const double sft = 3.0, smin0 = 0.001, smin = sft * smin0 / (1 + (sft - 1) * smin0);
  const auto sig = logical(*e.file->find("sched.sigmas"));
  ASSERT_EQ(sig.size(), 5u);
  for (int i = 0; i < 4; ++i) {
    const double lin = 1.0 + (smin - 1.0) * i / 3.0;
    EXPECT_NEAR(sig[i], sft * lin / (1 + (sft - 1) * lin), 1e-6) << i;
  }
  EXPECT_EQ(sig[4], 0.0f);
  EXPECT_EQ(e.file->find("time.emb")->shape[0], 5u);
}

// ---- bad checkpoints ------------------------------------------------------------------------------------------
TEST_F(ExportTest, MissingExtraMisshapedAndWrongDtypeAllInOneError) {
  TinySpec s;
  s.drop = {"transformer.layers.1.attn.norm_q.weight", "encoder.layer.0.attention.attention.key.bias"};
  s.extra_predictor = {{"transformer.layers.0.attn.bogus.weight", {4}}};
  s.reshape = {{"action_head.net.3.weight", {5, 128}}};
  s.dtype_override = {{"task_embed.weight", "I64"}};
  const std::string m = error_of(s);
  EXPECT_NE(m.find("missing tensor 'transformer.layers.1.attn.norm_q.weight'"), std::string::npos) << m;
  EXPECT_NE(m.find("missing tensor 'encoder.layer.0.attention.attention.key.bias'"), std::string::npos) << m;
  EXPECT_NE(m.find("unexpected tensor 'transformer.layers.0.attn.bogus.weight'"), std::string::npos) << m;
  EXPECT_NE(m.find("'action_head.net.3.weight' has shape [5,128], expected [3,128]"), std::string::npos) << m;
  EXPECT_NE(m.find("'task_embed.weight' has dtype I64"), std::string::npos) << m;
  EXPECT_NE(m.find("5 problems"), std::string::npos) << m;
}

TEST_F(ExportTest, UnknownSafetensorsDtype) {
  TinySpec s;
  s.dtype_override = {{"vision_proj.net.0.bias", "Q4_K"}};
  const std::string m = error_of(s);
  EXPECT_NE(m.find("'vision_proj.net.0.bias' has dtype Q4_K, expected F32, BF16 or F16"), std::string::npos) << m;
}

TEST_F(ExportTest, MalformedJsonNamesTheFile) {
  for (const char* file : {"model_index.json", "predictor/config.json", "vision_encoder/config.json",
                           "scheduler/scheduler_config.json", "stats/dataset_stats.json"}) {
    const std::string dir = test::temp_dir("json");
    dirs_.push_back(dir);
    test::write_tiny_checkpoint(dir, TinySpec{});
    std::ofstream(dir + "/" + file) << "{\"depth\": 12,, }";
    auto ck = exporter::load_checkpoint_dir(dir);
    ASSERT_FALSE(ck.is_ok()) << file;
    EXPECT_NE(ck.message().find(std::string(file) + ": malformed JSON"), std::string::npos) << ck.message();
  }
  const std::string dir = test::temp_dir("nofile");
  dirs_.push_back(dir);
  test::write_tiny_checkpoint(dir, TinySpec{});
  std::remove((dir + "/stats/dataset_stats.json").c_str());
  auto ck = exporter::load_checkpoint_dir(dir);
  ASSERT_FALSE(ck.is_ok());
  EXPECT_NE(ck.message().find("stats/dataset_stats.json: cannot open"), std::string::npos) << ck.message();
}

TEST_F(ExportTest, ImpossibleConfigs) {
  struct Case {
    const char* want;
    TinySpec spec;
  };
  std::vector<Case> cases;
  auto add = [&](const char* want, auto mutate) {
    TinySpec s;
    mutate(s);
    cases.push_back({want, s});
  };
  add("grid_h * grid_w", [](TinySpec& s) { s.predictor_patch = {{"grid_w", 3}}; });
  add("vision_feature_fusion_num_layers = 3, but", [](TinySpec& s) {
    s.predictor_patch = {{"vision_feature_fusion_num_layers", 3}};
  });
  add("'transformer.layers.0.attn.to_qkv.weight' has shape [96,32], expected [192,32] (3*heads*dim_head",
      [](TinySpec& s) { s.predictor_patch = {{"heads", 4}}; });
  add("dim_head = 15", [](TinySpec& s) { s.predictor_patch = {{"dim_head", 15}}; });
  add("hidden_act = \"gelu_new\"", [](TinySpec& s) { s.encoder_patch = {{"hidden_act", "gelu_new"}}; });
  add("num_channels = 4", [](TinySpec& s) { s.encoder_patch = {{"num_channels", 4}}; });
  add("not num_attention_heads * head_dim", [](TinySpec& s) { s.encoder_patch = {{"num_attention_heads", 5}}; });
  add("vision_hidden_dim = 48", [](TinySpec& s) { s.predictor_patch = {{"vision_hidden_dim", 48}}; });
  add("vision_mlp_dim = 48 != action_mlp_dim = 64", [](TinySpec& s) { s.predictor_patch = {{"action_mlp_dim", 64}}; });
  add("input_dim = 48", [](TinySpec& s) { s.predictor_patch = {{"input_dim", 48}}; });
  add("field 'depth' = \"two\"", [](TinySpec& s) { s.predictor_patch = {{"depth", "two"}}; });
  add("action_horizon = 8", [](TinySpec& s) { s.model_index_patch = {{"action_horizon", 8}}; });
  add("use_dynamic_shifting = true", [](TinySpec& s) { s.scheduler_patch = {{"use_dynamic_shifting", true}}; });
  add("global_std\"] has 2 values, expected action_dim = 3",
      [](TinySpec& s) { s.stats_patch = {{"action", {{"default", {{"global_std", {1.0, 2.0}}}}}}}; });
  for (const auto& c : cases) {
    const std::string m = error_of(c.spec);
    EXPECT_NE(m.find(c.want), std::string::npos) << "want: " << c.want << "\ngot: " << m;
  }
}

TEST_F(ExportTest, ParseErrorsOfTheConfigNameTheFile) {
  TinySpec s;
  s.predictor_patch = {{"grid_w", 3}};
  const std::string m = error_of(s);
  EXPECT_NE(m.find("grid_h * grid_w = 2 * 3 = 6, expected context_length = 4"), std::string::npos) << m;
}

// ---- hostile checkpoints -----------------------------------------------------------------------------------------
// The exporter checks what it WRITES: a finite f32 weight above the largest bf16 rounds to +Inf in a bf16 file.
TEST_F(ExportTest, WeightThatOverflowsBf16IsRefusedAndF32KeepsIt) {
  TinySpec s;
  s.first_value = {{"transformer.layers.0.mlp.net.0.weight", 3.4e38f}};
  ExportOptions bf16;
  bf16.dtype = WeightDtype::bf16;
  const std::string m = error_of(s, bf16);
  EXPECT_NE(m.find("'pred.0.fc1.w' element 0 = 3.4"), std::string::npos) << m;
  EXPECT_NE(m.find("rounds to +Inf in bf16"), std::string::npos) << m;
  Exported f32 = run(s);
  EXPECT_TRUE(f32.error.empty()) << f32.error;  // representable in f32: exported exactly
  s.first_value = {{"transformer.layers.0.mlp.net.0.weight", -3.4e38f}};
  EXPECT_NE(error_of(s, bf16).find("rounds to -Inf in bf16"), std::string::npos);
}

// A negative std is a broken stats file (upstream's clip at 1e-6 would silently turn -1 into 1e-6); 0 is a constant
// action dimension and keeps the documented clip.
TEST_F(ExportTest, NegativeActionStdIsRefusedAndZeroIsClipped) {
  TinySpec s;
  s.stats_patch = {{"action", {{"default", {{"global_std", {1.0, -1.0, 0.5}}}}}}};
  const std::string m = error_of(s);
  EXPECT_NE(m.find("[\"global_std\"][1] = -1.0: a standard deviation cannot be negative"), std::string::npos) << m;
  s.stats_patch = {{"action", {{"default", {{"global_std", {1.0, 0.0, 0.5}}}}}}};
  Exported e = run(s);
  ASSERT_TRUE(e.error.empty()) << e.error;
  EXPECT_EQ(e.file->find("action.std")->f32()[1], 1e-6f);
}

// nlohmann::json keeps the last of two equal keys; duplicates at any depth of any config are refused.
TEST_F(ExportTest, DuplicateJsonKeysAreRefused) {
  for (auto [file, text, want] :
       {std::tuple<const char*, const char*, const char*>{"predictor/config.json", "{\"depth\": 2, \"depth\": 12}",
                                                          "duplicate key \"depth\" in object (top level)"},
        {"stats/dataset_stats.json",
         "{\"action\": {\"default\": {\"global_mean\": [0,0,0], \"global_std\": [1,1,1], \"global_std\": [2,2,2]}}}",
         "duplicate key \"global_std\" in object [\"action\"][\"default\"]"}}) {
    const std::string dir = test::temp_dir("dupkey");
    dirs_.push_back(dir);
    test::write_tiny_checkpoint(dir, TinySpec{});
    std::ofstream(dir + "/" + file) << text;
    auto ck = exporter::load_checkpoint_dir(dir);
    ASSERT_FALSE(ck.is_ok()) << file;
    EXPECT_NE(ck.message().find(std::string(file) + ": malformed JSON: " + want), std::string::npos) << ck.message();
  }
}

// "layernorm.weight" next to "ijepa.layernorm.weight": two tensors for one name once the prefix is dropped.
TEST_F(ExportTest, PrefixedAndUnprefixedEncoderTensorOfTheSameNameIsRefused) {
  TinySpec s;
  s.ijepa_prefix = true;
  s.extra_encoder = {{"layernorm.weight", {s.E}}};
  const std::string m = error_of(s);
  EXPECT_NE(m.find("tensors 'ijepa.layernorm.weight' and 'layernorm.weight' both name 'layernorm.weight'"),
            std::string::npos)
      << m;
}

// A FIFO would block a plain open() forever; a directory once read as "malformed JSON".
TEST_F(ExportTest, FifoOrDirectoryInPlaceOfACheckpointFileIsNamed) {
  const char* files[] = {"model_index.json", "vision_encoder/config.json", "predictor/diffusion_pytorch_model.safetensors"};
  for (const char* file : files)
    for (bool fifo : {true, false}) {
      const std::string dir = test::temp_dir("fifo");
      dirs_.push_back(dir);
      test::write_tiny_checkpoint(dir, TinySpec{});
      const std::string p = dir + "/" + file;
      std::remove(p.c_str());
      if (fifo) ASSERT_EQ(::mkfifo(p.c_str(), 0600), 0);
      else std::filesystem::create_directory(p);
      const auto t0 = std::chrono::steady_clock::now();
      auto ck = exporter::load_checkpoint_dir(dir);
      EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(), 5.0);
      ASSERT_FALSE(ck.is_ok()) << file;
      EXPECT_NE(ck.message().find(std::string(file) + ": " + (fifo ? "is a FIFO" : "is a directory")),
                std::string::npos)
          << ck.message();
    }
}

// ---- synthetic ------------------------------------------------------------------------------------------------
TEST(Synthetic, TinyExportsAndFullHasTheReleasedArchitecture) {
  const std::string out = test::temp_dir("synth") + "/tiny.lwm";
  Checkpoint ck = exporter::make_synthetic_checkpoint(exporter::SyntheticKind::tiny, 1);
  auto rep = exporter::export_model(ck, out, ExportOptions{});
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  auto f = WeightFile::open(out);
  ASSERT_TRUE(f.is_ok()) << f.message();
  EXPECT_EQ((*f)->config().predictor.horizon, 32u);
  EXPECT_EQ((*f)->config().predictor.action_dim, 14u);
  EXPECT_EQ((*f)->config().predictor.num_tasks, 50u);
  EXPECT_EQ((*f)->config().schedule.steps, 10u);
  // Same seed → identical file; different seed → different weights.
  const std::string out2 = out + ".2";
  Checkpoint ck2 = exporter::make_synthetic_checkpoint(exporter::SyntheticKind::tiny, 1);
  ASSERT_TRUE(exporter::export_model(ck2, out2, ExportOptions{}).is_ok());
  auto f2 = WeightFile::open(out2);
  ASSERT_TRUE(f2.is_ok());
  EXPECT_EQ((*f)->find("pred.0.fc1.w")->crc32c, (*f2)->find("pred.0.fc1.w")->crc32c);
  test::remove_tree(out.substr(0, out.rfind('/')));

  Checkpoint full = exporter::make_synthetic_checkpoint(exporter::SyntheticKind::full, 3);
  auto cfg = exporter::build_config(full, ExportOptions{});
  ASSERT_TRUE(cfg.is_ok()) << cfg.message();
  EXPECT_EQ(cfg->encoder.hidden, 1280u);
  EXPECT_EQ(cfg->encoder.layers, 32u);
  EXPECT_EQ(cfg->encoder.mlp, 5120u);
  EXPECT_EQ(cfg->predictor.dim_head, 80u);
  EXPECT_EQ(cfg->predictor.rope_dt, 26u);
  EXPECT_EQ(cfg->predictor.rope_dw, 28u);
  EXPECT_EQ(cfg->predictor.context_length, 256u);
  EXPECT_EQ(cfg->predictor.fusion_layers, 32u);
  EXPECT_TRUE(exporter::check_tensors(full, *cfg).is_ok());
  uint64_t pred = 0, enc = 0;
  for (const auto& t : full.tensors->list(exporter::Component::predictor)) {
    uint64_t n = 1;
    for (auto d : t.shape) n *= d;
    pred += n;
  }
  for (const auto& t : full.tensors->list(exporter::Component::encoder)) {
    uint64_t n = 1;
    for (auto d : t.shape) n *= d;
    enc += n;
  }
  EXPECT_EQ(pred, 401939214u);  // docs/model.md §1.4 parameter count
  EXPECT_EQ(enc, 630762240u);   // docs/model.md §1.4
}

// --stats with --synthetic: the file's action statistics replace the random ones; a bad file is named.
TEST(Synthetic, AStatsFileReplacesTheRandomActionStatistics) {
  const std::string dir = test::temp_dir("synth_stats");
  const std::string stats = dir + "/stats.json", out = dir + "/tiny.lwm";
  nlohmann::json j;
  j["action"]["default"]["global_mean"] = nlohmann::json::array();
  j["action"]["default"]["global_std"] = nlohmann::json::array();
  for (int i = 0; i < 14; ++i) {
    j["action"]["default"]["global_mean"].push_back(0.25 * i - 1.0);
    j["action"]["default"]["global_std"].push_back(0.01 * (i + 1));
  }
  { std::ofstream(stats) << j.dump(); }
  Checkpoint ck = exporter::make_synthetic_checkpoint(exporter::SyntheticKind::tiny, 1);
  ASSERT_TRUE(exporter::replace_stats(ck, stats).is_ok());
  EXPECT_EQ(ck.stats_path, stats);
  ASSERT_TRUE(exporter::export_model(ck, out, ExportOptions{}).is_ok());
  auto f = WeightFile::open(out);
  ASSERT_TRUE(f.is_ok()) << f.message();
  const auto mean = logical(*(*f)->find("action.mean")), stdv = logical(*(*f)->find("action.std"));
  for (int i = 0; i < 14; ++i) {
    EXPECT_EQ(mean[static_cast<size_t>(i)], static_cast<float>(0.25 * i - 1.0)) << i;
    EXPECT_EQ(stdv[static_cast<size_t>(i)], static_cast<float>(0.01 * (i + 1))) << i;
  }
  // Not an object; too few entries (the export's own check names the file and the key).
  { std::ofstream(stats) << "[1, 2]"; }
  Checkpoint ck2 = exporter::make_synthetic_checkpoint(exporter::SyntheticKind::tiny, 1);
  const Status bad = exporter::replace_stats(ck2, stats);
  ASSERT_FALSE(bad.is_ok());
  EXPECT_NE(bad.message().find(stats + ": expected a JSON object"), std::string::npos) << bad.message();
  j["action"]["default"]["global_std"] = nlohmann::json::array({0.1, 0.2});
  { std::ofstream(stats) << j.dump(); }
  Checkpoint ck3 = exporter::make_synthetic_checkpoint(exporter::SyntheticKind::tiny, 1);
  ASSERT_TRUE(exporter::replace_stats(ck3, stats).is_ok());
  auto rep = exporter::export_model(ck3, out + ".3", ExportOptions{});
  ASSERT_FALSE(rep.is_ok());
  EXPECT_NE(rep.message().find(stats), std::string::npos) << rep.message();
  test::remove_tree(dir);
}

}  // namespace
}  // namespace lewam
