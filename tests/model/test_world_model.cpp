// The world-model monitor's model side on a tiny synthetic model: predict_future / observed_features statuses, a
// file without the head, zero allocations per call, no effect on the next infer(), and the properties of the future
// pass that follow from the upstream mask (the grid at offset k depends on the first k clean actions only). Its
// values are checked against the PyTorch oracle by the parity tests (tests/parity, --future).
#include <gtest/gtest.h>

#include <unistd.h>

#include <cmath>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include "alloc_counter.h"
#include "temp_files.h"
#include "without_head.h"
#include "lewam/exporter/export.h"
#include "lewam/policy.h"

namespace {

using lewam::InferStatus;

std::string temp_path(const std::string& name) {
  return ::testing::TempDir() + "lewam_world_model_test_" + std::to_string(::getpid()) + "_" + name;
}

using lewam::test::WithoutHead;


std::string tiny_model(lewam::WeightDtype dtype, bool head) {
  const std::string p = temp_path(std::string(dtype == lewam::WeightDtype::bf16   ? "bf16"
                                              : dtype == lewam::WeightDtype::int8 ? "int8"
                                                                                   : "f32") +
                                  (head ? "_head.lwm" : "_nohead.lwm"));
  if (::access(p.c_str(), R_OK) == 0) return p;
  lewam::test::remove_at_exit(p);
  auto ck = lewam::exporter::make_synthetic_checkpoint(lewam::exporter::SyntheticKind::tiny, 7);
  if (!head) ck.tensors = std::make_unique<WithoutHead>(std::move(ck.tensors));
  lewam::exporter::ExportOptions opt;
  opt.dtype = dtype;
  auto r = lewam::exporter::export_model(ck, p, opt);
  EXPECT_TRUE(r.is_ok()) << r.message();
  return p;
}

std::unique_ptr<lewam::Policy> make(lewam::WeightDtype dt, bool head,
                                    lewam::model::BackendKind be = lewam::model::BackendKind::cpu) {
  lewam::PolicyOptions o;
  o.backend = be;
  o.min_parallel_work = 0;  // every region through the pool's partitioning
  auto r = lewam::Policy::create(tiny_model(dt, head), o);
  EXPECT_TRUE(r.is_ok()) << r.message();
  return r.is_ok() ? std::move(r.value()) : nullptr;
}

struct Images {
  std::vector<uint8_t> px[3];
  explicit Images(uint32_t seed) {
    std::mt19937 g(seed);
    for (auto& v : px) {
      v.resize(320 * 240 * 3);
      for (auto& b : v) b = static_cast<uint8_t>(g() & 0xff);
    }
  }
  lewam::ImageView view(int i) const { return {px[i].data(), 320, 240, 3 * 320}; }
};

std::vector<float> noise(const lewam::Policy& p, uint32_t seed) {
  std::mt19937 g(seed);
  std::normal_distribution<float> d;
  std::vector<float> n(static_cast<size_t>(p.horizon() * p.action_dim()));
  for (auto& x : n) x = d(g);
  return n;
}

size_t feature_floats(const lewam::Policy& p) {
  const auto& e = p.config().encoder;
  const size_t grid = e.image_size / e.patch_size;
  return grid * grid * e.hidden;
}

InferStatus run(lewam::Policy& p, const Images& im, int task, const std::vector<float>& n, std::vector<float>& out) {
  out.assign(static_cast<size_t>(p.horizon() * p.action_dim()), 0.0f);
  return p.infer(im.view(0), im.view(1), im.view(2), task, n.data(), out.data());
}

double max_abs_diff(const std::vector<float>& a, const std::vector<float>& b) {
  double m = 0;
  for (size_t i = 0; i < a.size(); ++i) m = std::max(m, std::fabs(double(a[i]) - double(b[i])));
  return m;
}

}  // namespace

TEST(WorldModel, StatusesBeforeInferAndForBadOffsets) {
  auto p = make(lewam::WeightDtype::f32, true);
  ASSERT_TRUE(p);
  ASSERT_TRUE(p->has_world_model());
  std::vector<float> f(feature_floats(*p), 0.0f);
  EXPECT_EQ(p->predict_future(1, f.data()), InferStatus::no_world_model) << "before any infer()";
  EXPECT_EQ(p->observed_features(f.data()), InferStatus::no_world_model) << "before any infer()";
  Images im(1);
  std::vector<float> acts;
  ASSERT_EQ(run(*p, im, 0, noise(*p, 2), acts), InferStatus::ok);
  const int H = p->horizon();
  EXPECT_EQ(p->predict_future(0, f.data()), InferStatus::bad_offset);
  EXPECT_EQ(p->predict_future(-1, f.data()), InferStatus::bad_offset);
  EXPECT_EQ(p->predict_future(H + 1, f.data()), InferStatus::bad_offset);
  EXPECT_EQ(p->predict_future(1, nullptr), InferStatus::bad_offset);
  EXPECT_EQ(p->observed_features(nullptr), InferStatus::bad_offset);
  EXPECT_EQ(p->predict_future(H, f.data()), InferStatus::ok);
  EXPECT_EQ(p->predict_future(1, f.data()), InferStatus::ok);
  // An infer() refused before it computes anything leaves the last chunk's state usable; one that computes and
  // fails does not (here: a bad image is refused up front).
  const lewam::ImageView bad{nullptr, 320, 240, 960};
  EXPECT_EQ(p->infer(bad, im.view(1), im.view(2), 0, nullptr, acts.data()), InferStatus::bad_image);
  EXPECT_EQ(p->predict_future(1, f.data()), InferStatus::ok);
}

TEST(WorldModel, FileWithoutTheHeadLoadsWithoutAWorldModel) {
  auto p = make(lewam::WeightDtype::f32, false);
  ASSERT_TRUE(p);
  EXPECT_FALSE(p->has_world_model());
  Images im(1);
  std::vector<float> acts, f(feature_floats(*p), 0.0f);
  ASSERT_EQ(run(*p, im, 1, noise(*p, 2), acts), InferStatus::ok);
  EXPECT_EQ(p->predict_future(1, f.data()), InferStatus::no_world_model);
  EXPECT_EQ(p->observed_features(f.data()), InferStatus::no_world_model);
  // and the head's presence does not change the chunk (the same weights otherwise)
  auto q = make(lewam::WeightDtype::f32, true);
  ASSERT_TRUE(q);
  std::vector<float> acts_q;
  ASSERT_EQ(run(*q, im, 1, noise(*q, 2), acts_q), InferStatus::ok);
  EXPECT_EQ(acts, acts_q);
  EXPECT_GT(q->arena_bytes(), p->arena_bytes()) << "the future pass's buffers are planned only with the head";
}

// The observed features are the encoder's final LayerNorm output: what the capture's last encoder layer holds.
TEST(WorldModel, ObservedFeaturesAreTheEncodersLastLayer) {
  for (auto dt : {lewam::WeightDtype::f32, lewam::WeightDtype::bf16, lewam::WeightDtype::int8}) {
    auto p = make(dt, true);
    ASSERT_TRUE(p);
    const auto& e = p->config().encoder;
    const size_t n = feature_floats(*p);
    std::vector<float> layers(e.layers * n), obs(n);
    lewam::StageCapture cap;
    cap.encoder_layers = layers.data();
    Images im(3);
    const auto nz = noise(*p, 4);
    std::vector<float> acts(static_cast<size_t>(p->horizon() * p->action_dim()));
    ASSERT_EQ(p->infer(im.view(0), im.view(1), im.view(2), 0, nz.data(), acts.data(), &cap), InferStatus::ok);
    ASSERT_EQ(p->observed_features(obs.data()), InferStatus::ok);
    EXPECT_EQ(0, std::memcmp(obs.data(), layers.data() + (e.layers - 1) * n, n * sizeof(float)));
  }
}

TEST(WorldModel, PredictFutureAllocatesNothingAndLeavesTheNextInferUnchanged) {
  for (auto dt : {lewam::WeightDtype::f32, lewam::WeightDtype::bf16, lewam::WeightDtype::int8}) {
    auto a = make(dt, true), b = make(dt, true);
    ASSERT_TRUE(a && b);
    const int H = a->horizon();
    std::vector<float> f(feature_floats(*a)), acts_a, acts_b;
    namespace alloc = lewam::test::alloc;
    // three observations in sequence; a calls the future pass (every offset) between them, b never does
    for (int obs = 0; obs < 3; ++obs) {
      Images im(10 + obs);
      const auto nz = noise(*a, 20 + obs);
      ASSERT_EQ(run(*a, im, obs % 2, nz, acts_a), InferStatus::ok);
      ASSERT_EQ(run(*b, im, obs % 2, nz, acts_b), InferStatus::ok);
      EXPECT_EQ(acts_a, acts_b) << "observation " << obs << ": the future pass changed the next chunk";
      alloc::Window w(alloc::Scope::all_threads);
      for (int k = 1; k <= H; ++k) EXPECT_EQ(a->predict_future(k, f.data()), InferStatus::ok);
      EXPECT_EQ(a->observed_features(f.data()), InferStatus::ok);
      w.stop();
      EXPECT_EQ(w.count(), 0u) << "heap allocations inside predict_future / observed_features";
      for (float v : f) ASSERT_TRUE(std::isfinite(v));
    }
  }
}

// Properties of the upstream mask, checked on the runtime itself: the same call twice is bit-identical (and one
// at another offset in between changes nothing); offsets differ; the noise, i.e. the chunk, matters.
TEST(WorldModel, FuturePassIsDeterministicAndDependsOnTheOffsetAndTheChunk) {
  auto p = make(lewam::WeightDtype::f32, true);
  ASSERT_TRUE(p);
  const int H = p->horizon();
  ASSERT_GE(H, 2);
  Images im(5);
  std::vector<float> acts, f1(feature_floats(*p)), f1b(f1.size()), fh(f1.size()), f1n(f1.size());
  ASSERT_EQ(run(*p, im, 0, noise(*p, 6), acts), InferStatus::ok);
  ASSERT_EQ(p->predict_future(1, f1.data()), InferStatus::ok);
  ASSERT_EQ(p->predict_future(H, fh.data()), InferStatus::ok);
  ASSERT_EQ(p->predict_future(1, f1b.data()), InferStatus::ok);
  EXPECT_EQ(f1, f1b);
  EXPECT_GT(max_abs_diff(f1, fh), 1e-4);
  ASSERT_EQ(run(*p, im, 0, noise(*p, 7), acts), InferStatus::ok);
  ASSERT_EQ(p->predict_future(1, f1n.data()), InferStatus::ok);
  EXPECT_GT(max_abs_diff(f1, f1n), 1e-5) << "the grid at offset 1 sees the first clean action";
}

// The same future features from 1 and 2 threads (static partitions: the thread count changes no result).
TEST(WorldModel, ThreadCountChangesNothing) {
  for (auto dt : {lewam::WeightDtype::f32, lewam::WeightDtype::bf16}) {
    std::vector<float> out[2];
    for (int t = 1; t <= 2; ++t) {
      lewam::PolicyOptions o;
      o.backend = lewam::model::BackendKind::cpu;
      o.threads = t;
      o.min_parallel_work = 0;
      auto r = lewam::Policy::create(tiny_model(dt, true), o);
      ASSERT_TRUE(r.is_ok()) << r.message();
      auto& p = *r.value();
      Images im(8);
      std::vector<float> acts;
      ASSERT_EQ(run(p, im, 1, noise(p, 9), acts), InferStatus::ok);
      out[t - 1].resize(feature_floats(p));
      ASSERT_EQ(p.predict_future(p.horizon() / 2 + 1, out[t - 1].data()), InferStatus::ok);
    }
    EXPECT_EQ(out[0], out[1]);
  }
}
