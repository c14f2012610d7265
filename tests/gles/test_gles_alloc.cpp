// Zero host allocations and no GL object creation once the GLES backend exists: every global operator new of this
// executable is replaced by a counting one (tests/common), and the backend counts its glGen* / glCreate* calls
// (gles::gl_objects_created). Checked for every op of the Backend interface called directly, in every timing mode,
// and for whole inferences of a Policy on the GLES backend (plain, guided, with stage capture).
//
// Counting: tests/common/alloc_counter.h, operator new forms only (new_count()). What a driver does inside its own
// library (Mesa's C code calls malloc, about 30 times per pass over all ops on llvmpipe) is not an allocation of this
// program and is not what the test is about.

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "alloc_counter.h"
#include "gles/gles_backend.h"
#include "gles_test_util.h"
#include "lewam/exporter/export.h"
#include "backend.h"
#include "lewam/policy.h"

namespace {

using lewam::WeightDtype;
using lewam::model::Backend;
using lewam::model::Buf;
using lewam::model::Epi;
using lewam::model::TensorRef;
using lewam::model::View;
namespace gles = lewam::model::gles;
namespace gt = lewam::gles_test;

struct Counting {
  Counting() : objects(gles::gl_objects_created()) {}
  uint64_t news() const { return window.new_count(); }
  uint64_t new_objects() const { return gles::gl_objects_created() - objects; }
  uint64_t objects = 0;
  lewam::test::alloc::Window window{lewam::test::alloc::Scope::all_threads};
};

TEST(GlesAlloc, CounterCountsAndObjectCounterCounts) {
  {
    Counting c;
    auto* p = new std::vector<int>(3);
    delete p;
    EXPECT_GE(c.news(), 1u) << "the replaced operator new is not in effect";
  }
  auto model = gt::tiny_model(WeightDtype::f32);
  ASSERT_TRUE(model.file);
  const uint64_t before = gles::gl_objects_created();
  auto g = gles::create(model.file->config(), *model.file, {});
  ASSERT_TRUE(g.is_ok()) << g.message();
  EXPECT_GT(gles::gl_objects_created(), before + 20) << "create() makes programs and buffers through the counter";
}

void run_every_op(Backend& be, const lewam::format::WeightFile& f, const std::vector<uint8_t>& img, float* out,
                  size_t out_n) {
  const auto& c = f.config();
  const auto& e = c.encoder;
  const auto& p = c.predictor;
  const size_t S = e.image_size, ps = e.patch_size, Pe = (S / ps) * (S / ps), E = e.hidden, Fe = e.mlp;
  const size_t D = p.token_dim, I = size_t{p.heads} * p.dim_head, H = p.horizon, A = p.action_dim, P = p.context_length;
  auto t = [&](const char* name, size_t off = 0) { return TensorRef{f.find(name), off}; };
  const lewam::ImageView im{img.data(), 64, 48, 64 * 3};
  using lewam::Stage;
  be.begin_stage(Stage::preprocess);
  be.preprocess(im, im, im, View{Buf::enc_input, 0, S});
  be.begin_stage(Stage::encoder);
  be.patchify(View{Buf::enc_input, 0, S}, View{Buf::patches, 0, 3 * ps * ps});
  be.linear(View{Buf::patches, 0, 3 * ps * ps}, Pe, t("enc.patch.w"), t("enc.patch.b"), Epi::store, View{},
            View{Buf::enc_h, 0, E});
  be.add_table(View{Buf::enc_h, 0, E}, Pe, E, t("enc.pos"));
  be.layernorm(View{Buf::enc_h, 0, E}, View{Buf::enc_a, 0, E}, Pe, E, e.ln_eps, t("enc.0.ln1.w"), t("enc.0.ln1.b"),
               View{}, View{});
  be.linear(View{Buf::enc_a, 0, E}, Pe, t("enc.0.qkv.w"), t("enc.0.qkv.b"), Epi::store, View{},
            View{Buf::enc_qkv, 0, 3 * E});
  be.self_attention(View{Buf::enc_qkv, 0, 3 * E}, Pe, e.heads, E / e.heads, 0.25f, View{Buf::enc_a, 0, E});
  be.linear(View{Buf::enc_a, 0, E}, Pe, t("enc.0.fc1.w"), t("enc.0.fc1.b"), Epi::gelu, View{},
            View{Buf::enc_mlp, 0, Fe});
  be.linear(View{Buf::enc_mlp, 0, Fe}, Pe, t("enc.0.fc2.w"), t("enc.0.fc2.b"), Epi::add, View{},
            View{Buf::enc_h, 0, E});
  be.begin_stage(Stage::adafuse);
  be.fuse_accumulate(View{Buf::enc_h, 0, E}, View{Buf::fuse_acc, 0, E}, Pe, E, p.fuse_eps, t("fuse.weights"), true);
  be.layernorm(View{Buf::fuse_acc, 0, E}, View{Buf::fused, 0, E}, Pe, E, p.fuse_eps, t("fuse.post.w"),
               t("fuse.post.b"), View{}, View{});
  be.begin_stage(Stage::vision_proj);
  be.linear(View{Buf::fused, 0, E}, P, t("vproj.fc1.w"), t("vproj.fc1.b"), Epi::gelu, View{},
            View{Buf::vis_mlp, 0, 4 * D});
  be.begin_stage(Stage::conditioning);
  be.cond_embed(View{Buf::cond, 0, D}, c.schedule.steps + 1u, D, t("time.emb"), t("task_embed"));
  be.linear(View{Buf::cond, 0, D}, c.schedule.steps + 1u, t("pred.0.ada.w"), t("pred.0.ada.b"), Epi::store, View{},
            View{Buf::mod, 0, 6 * D});
  be.begin_stage(Stage::steps, 0);
  be.layernorm(View{Buf::act_h, 0, D}, View{Buf::act_n, 0, D}, H, D, p.norm_eps, TensorRef{}, TensorRef{},
               View{Buf::mod, 0, 0}, View{Buf::mod, D, 0});
  be.linear(View{Buf::act_n, 0, D}, H, t("pred.0.qkv.w"), TensorRef{}, Epi::store, View{}, View{Buf::act_qkv, 0, 3 * I});
  be.qk_norm_rope(View{Buf::act_qkv, 0, 3 * I}, H, p.qk_norm_eps, t("pred.0.q_norm.w"), t("pred.0.k_norm.w"), P);
  be.kv_write(0, View{Buf::act_qkv, 0, 3 * I}, H, P);
  be.cached_attention(0, View{Buf::act_qkv, 0, 3 * I}, H, P, View{Buf::act_attn, 0, I});
  be.linear(View{Buf::act_attn, 0, I}, H, t("pred.0.out.w"), t("pred.0.out.b"), Epi::gated_add,
            View{Buf::mod, 2 * D, 0}, View{Buf::act_h, 0, D});
  be.axpy(View{Buf::act_x, 0, A}, View{Buf::act_v, 0, A}, H * A, -0.1f);
  be.begin_stage(Stage::steps, 1);
  be.guided_update(View{Buf::act_x, 0, A}, View{Buf::act_v, 0, A}, View{Buf::guide_target, 0, A},
                   View{Buf::guide_weight, 0, 1}, H, A, 0.5f, 2.0f, -0.1f);
  be.upload(View{Buf::act_v, 0, A}, out, H, A);
  (void)be.sync();
  (void)be.download(out, View{Buf::act_x, 0, A}, H, A);
  (void)out_n;
}

TEST(GlesAlloc, EveryOpAllocatesNothingAndCreatesNoGlObject) {
  for (WeightDtype dt : {WeightDtype::f32, WeightDtype::bf16}) {
    auto model = gt::tiny_model(dt);
    ASSERT_TRUE(model.file);
    auto g = gles::create(model.file->config(), *model.file, {});
    ASSERT_TRUE(g.is_ok()) << g.message();
    auto& be = *g.value();
    const auto& p = model.file->config().predictor;
    std::vector<float> out(size_t{p.horizon} * p.action_dim, 0.0f);
    std::vector<uint8_t> img(64 * 48 * 3, 77);
    run_every_op(be, *model.file, img, out.data(), out.size());  // warm-up
    ASSERT_EQ(be.failure(), "");
    for (auto mode : {gles::TimingMode::off, gles::TimingMode::query, gles::TimingMode::finish}) {
      if (!be.set_timing(mode)) continue;
      run_every_op(be, *model.file, img, out.data(), out.size());
      (void)be.gpu_stage_timings();
      Counting c;
      for (int i = 0; i < 3; ++i) {
        run_every_op(be, *model.file, img, out.data(), out.size());
        (void)be.gpu_stage_timings();
      }
      EXPECT_EQ(c.news(), 0u) << "operator new calls with timing " << gles::timing_mode_name(mode);
      EXPECT_EQ(c.new_objects(), 0u) << "GL objects created with timing " << gles::timing_mode_name(mode);
    }
    EXPECT_EQ(be.failure(), "");
  }
}

TEST(GlesAlloc, PolicyInferenceAllocatesNothingAndCreatesNoGlObject) {
  for (WeightDtype dt : {WeightDtype::f32, WeightDtype::bf16}) {
    const std::string path = gt::temp_path("alloc.lwm");
    auto ck = lewam::exporter::make_synthetic_checkpoint(lewam::exporter::SyntheticKind::tiny, 2);
    lewam::exporter::ExportOptions eo;
    eo.dtype = dt;
    ASSERT_TRUE(lewam::exporter::export_model(ck, path, eo).is_ok());
    lewam::PolicyOptions po;
    po.backend = lewam::model::BackendKind::gles;
    auto pr = lewam::Policy::create(path, po);
    std::remove(path.c_str());
    ASSERT_TRUE(pr.is_ok()) << pr.message();
    auto& pol = *pr.value();
    ASSERT_NE(pol.backend_name().find("gles"), std::string::npos) << pol.backend_name();
    const int H = pol.horizon(), A = pol.action_dim();
    std::vector<uint8_t> img(80 * 60 * 3, 90);
    const lewam::ImageView im{img.data(), 80, 60, 80 * 3};
    std::vector<float> out(static_cast<size_t>(H * A)), target(out.size(), 0.1f), noise(out.size(), 0.3f);
    std::vector<float> first_v(out.size()), normalized(out.size());
    lewam::ChunkGuidance guide;
    guide.target = target.data();
    guide.target_rows = H;
    guide.delay = 2;
    guide.execution_horizon = H / 2;
    lewam::StageCapture cap;
    cap.first_velocity = first_v.data();
    cap.normalized_actions = normalized.data();
    for (int i = 0; i < 2; ++i) ASSERT_EQ(pol.infer(im, im, im, i, nullptr, out.data()), lewam::InferStatus::ok);
    ASSERT_EQ(pol.infer(im, im, im, 1, noise.data(), out.data(), &cap, &guide), lewam::InferStatus::ok);
    Counting c;
    for (int i = 0; i < 2; ++i) {
      EXPECT_EQ(pol.infer(im, im, im, 1, nullptr, out.data()), lewam::InferStatus::ok);
      EXPECT_EQ(pol.infer(im, im, im, 0, noise.data(), out.data(), &cap, &guide), lewam::InferStatus::ok);
      (void)pol.gpu_stage_timings();
    }
    EXPECT_EQ(c.news(), 0u) << "operator new calls during GLES inference";
    EXPECT_EQ(c.new_objects(), 0u) << "GL objects created during GLES inference";
  }
}

// The world model's future pass on the GLES backend: no allocation or GL object per call, the next chunk unchanged
// (bit for bit against a policy that never calls it), and the features close to the CPU backend's (f32 file; the
// oracle comparison is the parity tests' --future).
TEST(GlesAlloc, FuturePassAllocatesNothingLeavesTheChunkAndMatchesTheCpu) {
  const std::string path = gt::temp_path("future.lwm");
  auto ck = lewam::exporter::make_synthetic_checkpoint(lewam::exporter::SyntheticKind::tiny, 3);
  ASSERT_TRUE(lewam::exporter::export_model(ck, path, {}).is_ok());
  auto make = [&](lewam::model::BackendKind k) {
    lewam::PolicyOptions po;
    po.backend = k;
    auto pr = lewam::Policy::create(path, po);
    EXPECT_TRUE(pr.is_ok()) << pr.message();
    return pr.is_ok() ? std::move(pr.value()) : nullptr;
  };
  auto g = make(lewam::model::BackendKind::gles), g2 = make(lewam::model::BackendKind::gles);
  auto cpu = make(lewam::model::BackendKind::cpu);
  std::remove(path.c_str());
  ASSERT_TRUE(g && g2 && cpu);
  ASSERT_TRUE(g->has_world_model());
  const int H = g->horizon(), A = g->action_dim();
  const auto& e = g->config().encoder;
  const size_t feat = static_cast<size_t>(e.image_size / e.patch_size) * (e.image_size / e.patch_size) * e.hidden;
  std::vector<uint8_t> img(80 * 60 * 3, 70);
  for (size_t i = 0; i < img.size(); ++i) img[i] = static_cast<uint8_t>((i * 37) & 0xff);
  const lewam::ImageView im{img.data(), 80, 60, 80 * 3};
  std::vector<float> out(static_cast<size_t>(H * A)), out2(out.size()), noise(out.size());
  for (size_t i = 0; i < noise.size(); ++i) noise[i] = 0.1f * static_cast<float>(i % 7) - 0.3f;
  std::vector<float> f(feat), fc(feat);
  ASSERT_EQ(g->infer(im, im, im, 1, noise.data(), out.data()), lewam::InferStatus::ok);
  ASSERT_EQ(g->predict_future(H, f.data()), lewam::InferStatus::ok);  // warm-up
  ASSERT_EQ(cpu->infer(im, im, im, 1, noise.data(), out2.data()), lewam::InferStatus::ok);
  ASSERT_EQ(cpu->predict_future(H, fc.data()), lewam::InferStatus::ok);
  double err = 0, scale = 1;
  for (size_t i = 0; i < feat; ++i) {
    err = std::max(err, std::abs(double(f[i]) - double(fc[i])));
    scale = std::max(scale, std::abs(double(fc[i])));
  }
  EXPECT_LE(err, 1e-4 * scale) << "GLES vs CPU future features";
  {
    Counting c;
    for (int k = 1; k <= H; ++k) EXPECT_EQ(g->predict_future(k, f.data()), lewam::InferStatus::ok);
    EXPECT_EQ(g->observed_features(f.data()), lewam::InferStatus::ok);
    (void)g->gpu_stage_timings();
    EXPECT_EQ(c.news(), 0u) << "operator new calls in the GLES future pass";
    EXPECT_EQ(c.new_objects(), 0u) << "GL objects created in the GLES future pass";
  }
  for (int rep = 0; rep < 2; ++rep) {
    noise[static_cast<size_t>(rep)] += 0.5f;
    ASSERT_EQ(g->infer(im, im, im, rep, noise.data(), out.data()), lewam::InferStatus::ok);
    ASSERT_EQ(g2->infer(im, im, im, rep, noise.data(), out2.data()), lewam::InferStatus::ok);
    EXPECT_EQ(out, out2) << "the future pass changed the next GLES chunk";
    ASSERT_EQ(g->predict_future(1, f.data()), lewam::InferStatus::ok);
  }
}

}  // namespace
