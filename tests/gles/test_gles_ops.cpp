// Op-by-op parity of the GLES backend against the CPU backend (the CPU kernels of runtime/kernels) on tiny shapes:
// both backends get the same random contents in every logical buffer, run the same op, and the written buffer is
// compared (max |gles − cpu| / max |cpu| ≤ 1e-4). Four weight files: the tiny synthetic model and a random model
// of an "odd" config (odd K, widths not multiples of 16, 7 and 6 heads), each with f32 and with bf16 weights.
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "gles/gles_backend.h"
#include "gles/gles_shaders.h"
#include "gles_test_util.h"
#include "backend.h"
#include "lewam/policy.h"

namespace {

using lewam::WeightDtype;
using lewam::model::Backend;
using lewam::model::Buf;
using lewam::model::Epi;
using lewam::model::TensorRef;
using lewam::model::View;
namespace gt = lewam::gles_test;

constexpr double kTol = 1e-4;

struct Variant {
  const char* name;
  bool odd;
  WeightDtype dtype;
};

class GlesOps : public ::testing::TestWithParam<Variant> {
 protected:
  void SetUp() override {
    const Variant v = GetParam();
    model_ = v.odd ? gt::random_model(gt::odd_config(v.dtype), 7) : gt::tiny_model(v.dtype);
    ASSERT_TRUE(model_.file) << "no weight file";
    cfg_ = model_.file->config();
    lewam::model::BackendOptions bo;
    bo.threads = 1;
    // The GLES backend's attention is f32 for both dtypes (GLES 3.1 has no bf16 arithmetic): compare it op by op
    // with the CPU's f32 attention, not with the bf16 attention a bf16 model gets on the CPU by default.
    bo.f32_attention = true;
    auto c = lewam::model::create_cpu_backend(cfg_, *model_.file, bo);
    ASSERT_TRUE(c.is_ok()) << c.message();
    cpu_ = std::move(c.value());
    auto g = lewam::model::gles::create(cfg_, *model_.file, bo);
    ASSERT_TRUE(g.is_ok()) << g.message();
    gl_ = std::move(g.value());
    const auto& e = cfg_.encoder;
    const auto& p = cfg_.predictor;
    S_ = e.image_size;
    Pe_ = (S_ / e.patch_size) * (S_ / e.patch_size);
    E_ = e.hidden;
    He_ = e.heads;
    D_ = p.token_dim;
    I_ = size_t{p.heads} * p.dim_head;
    P_ = p.context_length;
    H_ = p.horizon;
    A_ = p.action_dim;
  }

  const lewam::format::TensorView* t(const std::string& name) {
    const auto* v = model_.file->find(name);
    EXPECT_NE(v, nullptr) << name;
    return v;
  }
  TensorRef ref(const std::string& name, size_t offset = 0) { return TensorRef{t(name), offset}; }

  // The same uniform [lo, hi) values into buffer b of both backends.
  void fill(Buf b, uint32_t seed, float lo = -2.0f, float hi = 2.0f) {
    const size_t n = lewam::model::buffer_floats(cfg_, b);
    if (n == 0) return;
    std::mt19937 g(seed);
    std::uniform_real_distribution<float> u(lo, hi);
    std::vector<float> v(n);
    for (auto& x : v) x = u(g);
    cpu_->upload(View{b, 0, n}, v.data(), 1, n);
    gl_->upload(View{b, 0, n}, v.data(), 1, n);
  }
  // The graph's buffer lifetimes (model::buffer_phase): buffers of different phases are overlaid by the CPU
  // backend; a test fills the long-lived buffers (-1) and one phase, and uses only those.
  static int phase_of(Buf b) { return lewam::model::buffer_phase(b); }
  void fill_phase(int phase, uint32_t seed) {
    for (size_t i = 0; i < lewam::model::kBufCount; ++i) {
      const Buf b = static_cast<Buf>(i);
      if (phase_of(b) == phase || phase_of(b) < 0) fill(b, seed + static_cast<uint32_t>(i));
    }
  }
  std::vector<float> get(Backend& be, Buf b) {
    const size_t n = lewam::model::buffer_floats(cfg_, b);
    std::vector<float> v(n);
    EXPECT_TRUE(be.download(v.data(), View{b, 0, n}, 1, n)) << be.failure();
    return v;
  }
  // Compares buffer b of both backends; returns the relative error.
  double expect_match(Buf b, const std::string& what, double tol = kTol) {
    const auto want = get(*cpu_, b);
    const auto got = get(*gl_, b);
    const double e = gt::rel_err(got, want);
    size_t worst = 0;
    for (size_t i = 0; i < got.size() && i < want.size(); ++i)
      if (std::fabs(got[i] - want[i]) > std::fabs(got[worst] - want[worst])) worst = i;
    EXPECT_LE(e, tol) << what << ": " << lewam::model::buf_name(b) << " differs (relative error " << e
                      << "; worst at float " << worst << ": gles " << (worst < got.size() ? got[worst] : 0.0f)
                      << ", cpu " << (worst < want.size() ? want[worst] : 0.0f) << ")";
    EXPECT_EQ(gl_->failure(), "");
    return e;
  }

  gt::Model model_;
  lewam::ModelConfig cfg_{};
  std::unique_ptr<Backend> cpu_;
  std::unique_ptr<lewam::model::gles::GlesBackend> gl_;
  size_t S_ = 0, Pe_ = 0, E_ = 0, He_ = 0, D_ = 0, I_ = 0, P_ = 0, H_ = 0, A_ = 0;
};

TEST_P(GlesOps, TransfersRoundTripWithRowStrides) {
  // rows of 5 floats at stride 9 inside act_mlp; the floats between them keep their contents
  const auto before = get(*gl_, Buf::act_mlp);
  std::vector<float> rows(4 * 5);
  for (size_t i = 0; i < rows.size(); ++i) rows[i] = 0.25f * static_cast<float>(i) - 3.0f;
  gl_->upload(View{Buf::act_mlp, 3, 9}, rows.data(), 4, 5);
  std::vector<float> back(rows.size(), -1.0f);
  ASSERT_TRUE(gl_->download(back.data(), View{Buf::act_mlp, 3, 9}, 4, 5)) << gl_->failure();
  EXPECT_EQ(back, rows);
  const auto after = get(*gl_, Buf::act_mlp);
  for (size_t i = 0; i < after.size(); ++i) {
    const bool written = i >= 3 && i < 3 + 4 * 9 && (i - 3) % 9 < 5;
    if (!written) {
      EXPECT_EQ(after[i], before[i]) << "float " << i << " changed";
    }
  }
}

TEST_P(GlesOps, UploadedBuffersMatch) {
  for (int ph = 0; ph < 3; ++ph) {
    fill_phase(ph, 10 * static_cast<uint32_t>(ph));
    for (size_t i = 0; i < lewam::model::kBufCount; ++i) {
      const Buf b = static_cast<Buf>(i);
      if (lewam::model::buffer_floats(cfg_, b) > 0 && (phase_of(b) == ph || phase_of(b) < 0)) {
        EXPECT_EQ(get(*gl_, b), get(*cpu_, b)) << lewam::model::buf_name(b);
      }
    }
  }
}

TEST_P(GlesOps, LinearEveryEpilogueAndShape) {
  struct Case {
    const char* w;
    bool bias;
    Buf x, y;
    size_t m;
  };
  const bool fusion = cfg_.predictor.fusion_enabled != 0;
  (void)fusion;
  const Case cases[] = {
      {"enc.patch", true, Buf::patches, Buf::enc_h, Pe_},        // K = 3·14·14 = 588, not a multiple of 16
      {"enc.0.qkv", true, Buf::enc_a, Buf::enc_qkv, Pe_},       // N = 3E
      {"enc.1.fc2", true, Buf::enc_mlp, Buf::enc_h, Pe_},       // K = Fe
      {"pred.0.qkv", false, Buf::act_n, Buf::act_qkv, H_},       // no bias
      {"pred.1.fc1", true, Buf::act_n, Buf::act_mlp, H_},
      {"aproj.fc1", true, Buf::act_x, Buf::act_mlp, H_},         // K = A (odd in the odd config)
      {"ahead.fc2", true, Buf::act_mlp, Buf::act_v, H_},         // N = A
      {"vproj.fc1", true, Buf::fused, Buf::vis_mlp, P_},
      {"pred.0.ada", true, Buf::cond, Buf::mod, cfg_.schedule.steps + 1u},
      {"ahead.fc1", true, Buf::act_n, Buf::act_mlp, 1},          // one row
  };
  for (const Case& c : cases) {
    const auto* w = t(std::string(c.w) + ".w");
    ASSERT_NE(w, nullptr);
    const size_t n = w->shape[0], k = w->shape[1];
    const TensorRef b = c.bias ? ref(std::string(c.w) + ".b") : TensorRef{};
    for (Epi op : {Epi::store, Epi::gelu, Epi::add, Epi::gated_add}) {
      if (op == Epi::gated_add && c.y == Buf::mod) continue;  // the gate rows live in mod: never an output there
      fill_phase(std::max(phase_of(c.x), phase_of(c.y)), 100 + static_cast<uint32_t>(op));
      const View gate = op == Epi::gated_add ? View{Buf::mod, 2 * D_, 0} : View{};
      for (Backend* be : {cpu_.get(), static_cast<Backend*>(gl_.get())})
        be->linear(View{c.x, 0, k}, c.m, TensorRef{w, 0}, b, op, gate, View{c.y, 0, n});
      expect_match(c.y, std::string(c.w) + " epilogue " + std::to_string(static_cast<int>(op)) + " m " +
                            std::to_string(c.m));
    }
  }
  // a strided operand: x = the K block of qkv (row stride 3E), y into a wider buffer with a row stride
  fill_phase(0, 200);
  for (Backend* be : {cpu_.get(), static_cast<Backend*>(gl_.get())})
    be->linear(View{Buf::enc_qkv, E_, 3 * E_}, Pe_ - 1, ref("enc.0.proj.w"), ref("enc.0.proj.b"), Epi::add, View{},
               View{Buf::enc_mlp, 1, cfg_.encoder.mlp});
  expect_match(Buf::enc_mlp, "strided linear");
}

TEST_P(GlesOps, LinearRowCountsAcrossTiles) {
  // m from 1 to more than one 64-row tile (enc_mlp is [Pe][Fe], read as [m][E] rows)
  const auto* w = t("enc.0.proj.w");
  ASSERT_NE(w, nullptr);
  const size_t rows_fit = lewam::model::buffer_floats(cfg_, Buf::enc_mlp) / E_;
  const size_t rows_y = lewam::model::buffer_floats(cfg_, Buf::enc_qkv) / E_;
  // the CPU backend stages bf16 activations for at most the graph's largest row count
  const size_t graph_rows = std::max({Pe_, P_, H_, size_t{cfg_.schedule.steps} + 1});
  const bool bf16 = cfg_.weight_dtype == WeightDtype::bf16;
  for (size_t m : {size_t{1}, size_t{15}, size_t{16}, size_t{17}, size_t{40}, size_t{65}}) {
    if (m > rows_fit || m > rows_y || (bf16 && m > graph_rows)) continue;
    fill_phase(0, 300 + static_cast<uint32_t>(m));
    for (Backend* be : {cpu_.get(), static_cast<Backend*>(gl_.get())})
      be->linear(View{Buf::enc_mlp, 0, E_}, m, TensorRef{w, 0}, ref("enc.0.proj.b"), Epi::gelu, View{},
                 View{Buf::enc_qkv, 0, E_});
    expect_match(Buf::enc_qkv, "m = " + std::to_string(m));
  }
}

TEST_P(GlesOps, ComparisonSeesAWrongEpilogue) {
  fill_phase(0, 17);
  // The comparison can fail: GELU on one side and a plain store on the other must be far apart.
  const auto* w = t("enc.0.fc1.w");
  ASSERT_NE(w, nullptr);
  cpu_->linear(View{Buf::enc_a, 0, E_}, Pe_, TensorRef{w, 0}, ref("enc.0.fc1.b"), Epi::store, View{},
               View{Buf::enc_mlp, 0, w->shape[0]});
  gl_->linear(View{Buf::enc_a, 0, E_}, Pe_, TensorRef{w, 0}, ref("enc.0.fc1.b"), Epi::gelu, View{},
              View{Buf::enc_mlp, 0, w->shape[0]});
  EXPECT_GT(gt::rel_err(get(*gl_, Buf::enc_mlp), get(*cpu_, Buf::enc_mlp)), 1e-2);
}

TEST_P(GlesOps, GeluIsTheExactErfForm) {
  fill_phase(0, 17);
  // Pre-activations over [-12, 12]: the GLES GELU against the double-precision exact-erf GELU of the same values,
  // per element, and the tanh form must miss the same bound (so the bound tells the two apart).
  const auto* w = t("enc.0.fc1.w");
  ASSERT_NE(w, nullptr);
  const size_t n = w->shape[0];
  fill(Buf::enc_a, 5, -12.0f, 12.0f);
  gl_->linear(View{Buf::enc_a, 0, E_}, Pe_, TensorRef{w, 0}, TensorRef{}, Epi::store, View{}, View{Buf::enc_mlp, 0, n});
  const auto v = get(*gl_, Buf::enc_mlp);
  gl_->linear(View{Buf::enc_a, 0, E_}, Pe_, TensorRef{w, 0}, TensorRef{}, Epi::gelu, View{}, View{Buf::enc_mlp, 0, n});
  const auto y = get(*gl_, Buf::enc_mlp);
  ASSERT_EQ(v.size(), y.size());
  double worst = 0.0, worst_tanh = 0.0, vmax = 0.0;
  for (size_t i = 0; i < Pe_ * n; ++i) {
    const double x = v[i];
    const double exact = 0.5 * x * (1.0 + std::erf(x / std::sqrt(2.0)));
    const double tanh_form = 0.5 * x * (1.0 + std::tanh(std::sqrt(2.0 / M_PI) * (x + 0.044715 * x * x * x)));
    const double bound = 1e-6 * std::max(1.0, std::fabs(x));
    worst = std::max(worst, std::fabs(y[i] - exact) / bound);
    worst_tanh = std::max(worst_tanh, std::fabs(tanh_form - exact) / bound);
    vmax = std::max(vmax, std::fabs(x));
  }
  EXPECT_GT(vmax, 4.0) << "the pre-activations must reach the tails";
  EXPECT_LE(worst, 1.0) << "GELU error above 1e-6·max(1, |x|)";
  EXPECT_GT(worst_tanh, 10.0) << "the tanh form would pass: the test cannot tell the forms apart";
}

TEST_P(GlesOps, AddTable) {
  fill_phase(0, 17);
  for (Backend* be : {cpu_.get(), static_cast<Backend*>(gl_.get())}) be->add_table(View{Buf::enc_h, 0, E_}, Pe_, E_, ref("enc.pos"));
  expect_match(Buf::enc_h, "add_table");
}

TEST_P(GlesOps, LayernormAffineModulatedInPlace) {
  const float eps_e = cfg_.encoder.ln_eps, eps = cfg_.predictor.norm_eps, attn_eps = cfg_.predictor.attn_ln_eps;
  fill_phase(0, 20);
  fill(Buf::enc_h, 21, 1.0f, 5.0f);  // a mean far from 0: the centring matters
  for (Backend* be : {cpu_.get(), static_cast<Backend*>(gl_.get())})
    be->layernorm(View{Buf::enc_h, 0, E_}, View{Buf::enc_a, 0, E_}, Pe_, E_, eps_e, ref("enc.0.ln1.w"),
                  ref("enc.0.ln1.b"), View{}, View{});
  expect_match(Buf::enc_a, "affine LN");
  fill_phase(2, 22);
  const size_t mrow = 6 * D_;
  for (Backend* be : {cpu_.get(), static_cast<Backend*>(gl_.get())})
    be->layernorm(View{Buf::act_h, 0, D_}, View{Buf::act_n, 0, D_}, H_, D_, eps, TensorRef{}, TensorRef{},
                  View{Buf::mod, mrow, 0}, View{Buf::mod, mrow + D_, 0});
  expect_match(Buf::act_n, "modulated LN");
  for (Backend* be : {cpu_.get(), static_cast<Backend*>(gl_.get())})
    be->layernorm(View{Buf::act_n, 0, D_}, View{Buf::act_n, 0, D_}, H_, D_, attn_eps, ref("pred.0.attn_ln.w"),
                  ref("pred.0.attn_ln.b"), View{}, View{});
  expect_match(Buf::act_n, "in-place affine LN");
  fill_phase(1, 23);
  for (Backend* be : {cpu_.get(), static_cast<Backend*>(gl_.get())})
    be->layernorm(View{Buf::vis_x, 0, D_}, View{Buf::vis_n, 0, D_}, P_, D_, eps, ref("pred.norm.w"), TensorRef{},
                  View{Buf::mod, 4 * D_, 0}, View{Buf::mod, 3 * D_, 0});
  expect_match(Buf::vis_n, "affine without bias, then modulated");
}

TEST_P(GlesOps, FuseAccumulate) {
  fill_phase(0, 17);
  if (!cfg_.predictor.fusion_enabled) GTEST_SKIP() << "no fusion";
  const float eps = cfg_.predictor.fuse_eps;
  for (size_t l = 0; l < cfg_.encoder.layers; ++l) {
    for (Backend* be : {cpu_.get(), static_cast<Backend*>(gl_.get())})
      be->fuse_accumulate(View{Buf::enc_h, 0, E_}, View{Buf::fuse_acc, 0, E_}, Pe_, E_, eps, ref("fuse.weights", l * E_),
                          l == 0);
    expect_match(Buf::fuse_acc, "fuse layer " + std::to_string(l));
    fill(Buf::enc_h, 40 + static_cast<uint32_t>(l), -3.0f, 6.0f);
  }
}

TEST_P(GlesOps, CondEmbed) {
  fill_phase(-1, 17);
  const size_t rows = cfg_.schedule.steps + 1u;
  const size_t task = cfg_.predictor.num_tasks - 1;
  for (Backend* be : {cpu_.get(), static_cast<Backend*>(gl_.get())})
    be->cond_embed(View{Buf::cond, 0, D_}, rows, D_, ref("time.emb"), ref("task_embed", task * D_));
  expect_match(Buf::cond, "cond_embed");
}

TEST_P(GlesOps, Patchify) {
  fill_phase(0, 17);
  for (Backend* be : {cpu_.get(), static_cast<Backend*>(gl_.get())})
    be->patchify(View{Buf::enc_input, 0, S_}, View{Buf::patches, 0, 3 * cfg_.encoder.patch_size * cfg_.encoder.patch_size});
  EXPECT_EQ(get(*gl_, Buf::patches), get(*cpu_, Buf::patches)) << "im2col is a copy";
}

TEST_P(GlesOps, EncoderSelfAttention) {
  fill_phase(0, 17);
  const size_t dh = E_ / He_;
  const float scale = 1.0f / std::sqrt(static_cast<float>(dh));
  for (Backend* be : {cpu_.get(), static_cast<Backend*>(gl_.get())})
    be->self_attention(View{Buf::enc_qkv, 0, 3 * E_}, Pe_, He_, dh, scale, View{Buf::enc_a, 0, E_});
  expect_match(Buf::enc_a, "self_attention");
}

TEST_P(GlesOps, QkNormRopeVisionAndActions) {
  const float eps = cfg_.predictor.qk_norm_eps;
  fill_phase(1, 30);
  for (Backend* be : {cpu_.get(), static_cast<Backend*>(gl_.get())})
    be->qk_norm_rope(View{Buf::vis_qkv, 0, 3 * I_}, P_, eps, ref("pred.0.q_norm.w"), ref("pred.0.k_norm.w"), 0);
  expect_match(Buf::vis_qkv, "qk_norm_rope vision");
  fill_phase(2, 31);
  for (Backend* be : {cpu_.get(), static_cast<Backend*>(gl_.get())})
    be->qk_norm_rope(View{Buf::act_qkv, 0, 3 * I_}, H_, eps, ref("pred.1.q_norm.w"), ref("pred.1.k_norm.w"), P_);
  expect_match(Buf::act_qkv, "qk_norm_rope actions");
}

TEST_P(GlesOps, CachedAttentionPrefixThenCausalActions) {
  for (size_t l = 0; l < cfg_.predictor.depth; ++l) {
    fill_phase(1, 50 + static_cast<uint32_t>(l));
    for (Backend* be : {cpu_.get(), static_cast<Backend*>(gl_.get())}) {
      be->kv_write(l, View{Buf::vis_qkv, 0, 3 * I_}, P_, 0);
      be->cached_attention(l, View{Buf::vis_qkv, 0, 3 * I_}, P_, 0, View{Buf::vis_attn, 0, I_});
    }
    expect_match(Buf::vis_attn, "vision prefix attention, layer " + std::to_string(l));
    for (int step = 0; step < 2; ++step) {  // the action K/V are rewritten every step
      fill_phase(2, 60 + static_cast<uint32_t>(step + 2 * l));
      for (Backend* be : {cpu_.get(), static_cast<Backend*>(gl_.get())}) {
        be->kv_write(l, View{Buf::act_qkv, 0, 3 * I_}, H_, P_);
        be->cached_attention(l, View{Buf::act_qkv, 0, 3 * I_}, H_, P_, View{Buf::act_attn, 0, I_});
      }
      expect_match(Buf::act_attn, "causal action attention, layer " + std::to_string(l));
    }
  }
}

TEST_P(GlesOps, EulerUpdates) {
  fill_phase(2, 17);
  const float dt = -0.111f;
  for (Backend* be : {cpu_.get(), static_cast<Backend*>(gl_.get())}) be->axpy(View{Buf::act_x, 0, A_}, View{Buf::act_v, 0, A_}, H_ * A_, dt);
  expect_match(Buf::act_x, "axpy");
  // guided: some rows with weight 0 (plain update), the rest with weights in (0, 1]
  std::vector<float> w(H_);
  for (size_t r = 0; r < H_; ++r) w[r] = r % 3 == 2 ? 0.0f : 1.0f / static_cast<float>(r + 1);
  for (Backend* be : {cpu_.get(), static_cast<Backend*>(gl_.get())}) {
    be->upload(View{Buf::guide_weight, 0, 1}, w.data(), H_, 1);
    be->guided_update(View{Buf::act_x, 0, A_}, View{Buf::act_v, 0, A_}, View{Buf::guide_target, 0, A_},
                      View{Buf::guide_weight, 0, 1}, H_, A_, 0.889f, 7.5f, dt);
  }
  expect_match(Buf::act_x, "guided_update");
}

TEST_P(GlesOps, PreprocessMatchesTheCpuPreprocessor) {
  fill_phase(0, 17);
  const int w = 64, h = 48, w2 = 40, h2 = 30;
  std::mt19937 g(9);
  std::vector<uint8_t> a(static_cast<size_t>(w) * h * 3), b(static_cast<size_t>(w2) * h2 * 3), c(b.size());
  for (auto* v : {&a, &b, &c})
    for (auto& x : *v) x = static_cast<uint8_t>(g() & 0xff);
  const lewam::ImageView head{a.data(), w, h, 3 * w}, left{b.data(), w2, h2, 3 * w2}, right{c.data(), w2, h2, 3 * w2};
  for (Backend* be : {cpu_.get(), static_cast<Backend*>(gl_.get())})
    be->preprocess(head, left, right, View{Buf::enc_input, 0, S_});
  EXPECT_EQ(get(*gl_, Buf::enc_input), get(*cpu_, Buf::enc_input));
}

TEST_P(GlesOps, OutOfBoundsViewsFailCleanly) {
  fill_phase(2, 17);
  gl_->linear(View{Buf::act_n, 0, D_}, H_ + 1, ref("pred.0.qkv.w"), TensorRef{}, Epi::store, View{},
              View{Buf::act_qkv, 0, 3 * I_});
  std::vector<float> x(1);
  EXPECT_FALSE(gl_->download(x.data(), View{Buf::act_x, 0, 1}, 1, 1));
  EXPECT_NE(gl_->failure().find("linear: operand x reaches float"), std::string::npos) << gl_->failure();
}

// The ops between two stage announcements are timed as the first one's stage; a preprocess announcement starts
// a new record, and collecting twice gives the same record.
TEST_P(GlesOps, StageTimingsCoverTheStagesRun) {
  using lewam::Stage;
  using lewam::model::gles::TimingMode;
  if (gl_->timing() == TimingMode::off) GTEST_SKIP() << "no timer queries on this driver";
  for (auto mode : {TimingMode::query, TimingMode::finish}) {
    ASSERT_TRUE(gl_->set_timing(mode));
    for (int record = 0; record < 2; ++record) {
      gl_->begin_stage(Stage::preprocess);
      gl_->begin_stage(Stage::encoder);
      gl_->patchify(View{Buf::enc_input, 0, S_},
                    View{Buf::patches, 0, 3 * cfg_.encoder.patch_size * cfg_.encoder.patch_size});
      gl_->begin_stage(Stage::adafuse);
      gl_->layernorm(View{Buf::enc_h, 0, E_}, View{Buf::fused, 0, E_}, Pe_, E_, 1e-5f, TensorRef{}, TensorRef{},
                     View{}, View{});
      for (int k = 0; k < 2; ++k) {
        gl_->begin_stage(Stage::steps, k);
        gl_->linear(View{Buf::act_x, 0, A_}, H_, ref("aproj.fc1.w"), ref("aproj.fc1.b"), Epi::gelu, View{},
                    View{Buf::act_mlp, 0, 4 * D_});
        gl_->axpy(View{Buf::act_x, 0, A_}, View{Buf::act_v, 0, A_}, H_ * A_, 0.1f);
        ASSERT_TRUE(gl_->sync()) << gl_->failure();
      }
      const lewam::GpuStageTimings st = gl_->gpu_stage_timings();
      EXPECT_TRUE(st.valid);
      EXPECT_NE(std::string(st.method).find(mode == TimingMode::query ? "queries" : "glFinish"), std::string::npos)
          << st.method;
      EXPECT_EQ(st.steps, 2);
      EXPECT_GT(st.at(Stage::encoder), 0);
      EXPECT_GT(st.at(Stage::adafuse), 0);
      EXPECT_GT(st.at(Stage::steps), 0);
      EXPECT_GT(st.step_ns[0], 0);
      EXPECT_GT(st.step_ns[1], 0);
      EXPECT_EQ(st.at(Stage::prefill), 0);
      EXPECT_EQ(st.at(Stage::future), 0);
      EXPECT_EQ(st.step_ns[0] + st.step_ns[1], st.at(Stage::steps));
      int64_t sum = 0;
      for (int64_t v : st.stage_ns) sum += v;
      EXPECT_EQ(st.total_ns, sum);
      const lewam::GpuStageTimings again = gl_->gpu_stage_timings();
      EXPECT_EQ(again.total_ns, st.total_ns) << "collecting again recomputes the same record";
      EXPECT_EQ(again.steps, 2);
    }
  }
  ASSERT_TRUE(gl_->set_timing(TimingMode::off));
  gl_->begin_stage(Stage::preprocess);
  gl_->axpy(View{Buf::act_x, 0, A_}, View{Buf::act_v, 0, A_}, H_ * A_, 0.1f);
  ASSERT_TRUE(gl_->sync()) << gl_->failure();
  EXPECT_FALSE(gl_->gpu_stage_timings().valid);
}

// A segment's time ends at the host wait that completed it: the host's idle time before the next stage is not
// counted in it (with timestamps: the segment's own end marker, not the next segment's start).
TEST_P(GlesOps, StageTimesLeaveOutTheIdleTimeAfterAWait) {
  using lewam::Stage;
  using lewam::model::gles::TimingMode;
  if (gl_->timing() == TimingMode::off) GTEST_SKIP() << "no timer queries on this driver";
  for (auto mode : {TimingMode::query, TimingMode::finish}) {
    ASSERT_TRUE(gl_->set_timing(mode));
    gl_->begin_stage(Stage::preprocess);
    gl_->begin_stage(Stage::encoder);
    gl_->axpy(View{Buf::act_x, 0, A_}, View{Buf::act_v, 0, A_}, H_ * A_, 0.1f);
    ASSERT_TRUE(gl_->sync()) << gl_->failure();
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
    gl_->begin_stage(Stage::steps, 0);
    gl_->axpy(View{Buf::act_x, 0, A_}, View{Buf::act_v, 0, A_}, H_ * A_, 0.1f);
    ASSERT_TRUE(gl_->sync()) << gl_->failure();
    const lewam::GpuStageTimings st = gl_->gpu_stage_timings();
    ASSERT_TRUE(st.valid) << st.method;
    EXPECT_GT(st.at(Stage::encoder), 0);
    EXPECT_LT(st.at(Stage::encoder), 100'000'000) << st.method << ": the 200 ms sleep after the wait was counted";
  }
}

// A kernel's argument list gives both sides: the struct's values land in the slots the shader's #defines name.
TEST(GlesKernelArgs, OneListGivesTheStructAndTheShaderDefines) {
  namespace g = lewam::model::gles;
  g::PackedArgs p;
  g::GemmArgs{.M = 1, .N = 2, .K = 3, .KP = 4, .X_OFF = 5, .LDX = 6, .Y_OFF = 7, .LDY = 8, .GATE_OFF = 9,
              .BIAS_OFF = g::kNone, .OP = Epi::gated_add}
      .pack(p);
  ASSERT_EQ(p.nu, 11);
  EXPECT_EQ(p.nf, 0);
  for (uint32_t i = 0; i < 9; ++i) EXPECT_EQ(p.u[i], i + 1);
  EXPECT_EQ(p.u[9], g::kNone);
  EXPECT_EQ(p.u[10], static_cast<uint32_t>(Epi::gated_add));
  const std::string gemm = g::kernel_arg_defines(g::GemmArgs::names());
  EXPECT_NE(gemm.find("uniform uint u[16];\n#define M u[0]\n#define N u[1]\n"), std::string::npos) << gemm;
  EXPECT_NE(gemm.find("#define OP u[10]\n"), std::string::npos) << gemm;
  EXPECT_EQ(gemm.find("uf"), std::string::npos) << "no float arguments, no float uniforms: " << gemm;

  g::PackedArgs q;
  g::GuidedArgs{.ROWS = 7, .COLS = 1, .X_OFF = 2, .LDX = 3, .V_OFF = 4, .LDV = 5, .Y_OFF = 6, .LDY = 7, .W_OFF = 0,
                .SIGMA = 0.5f, .G = 2.0f, .DT = -0.1f}
      .pack(q);
  ASSERT_EQ(q.nu, 9);
  ASSERT_EQ(q.nf, 3);
  EXPECT_EQ(q.u[0], 7u);
  EXPECT_EQ(q.u[8], 0u);
  EXPECT_EQ(q.f[0], 0.5f);
  EXPECT_EQ(q.f[1], 2.0f);
  EXPECT_EQ(q.f[2], -0.1f);
  const std::string guided = g::kernel_arg_defines(g::GuidedArgs::names());
  EXPECT_NE(guided.find("#define W_OFF u[8]\nuniform float uf[4];\n#define SIGMA uf[0]\n#define G uf[1]\n"
                        "#define DT uf[2]\n"),
            std::string::npos)
      << guided;

  // every kernel names its argument list, and the GEMM variants share one
  for (size_t k = 0; k < g::kKernelCount; ++k)
    EXPECT_NE(g::kernel_source(static_cast<g::Kernel>(k)).args, nullptr)
        << g::kernel_source(static_cast<g::Kernel>(k)).name;
  EXPECT_EQ(g::kernel_source(g::Kernel::gemm_bf16_m16).args, g::kernel_source(g::Kernel::gemm_f32_m64).args);
}

INSTANTIATE_TEST_SUITE_P(Files, GlesOps,
                         ::testing::Values(Variant{"tiny_f32", false, WeightDtype::f32},
                                           Variant{"tiny_bf16", false, WeightDtype::bf16},
                                           Variant{"odd_f32", true, WeightDtype::f32},
                                           Variant{"odd_bf16", true, WeightDtype::bf16}),
                         [](const ::testing::TestParamInfo<Variant>& i) { return std::string(i.param.name); });

}  // namespace
