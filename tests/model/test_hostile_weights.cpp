// Weight files that pass every checksum but carry hostile numbers (NaN/Inf in a table or a norm weight, a zero or
// negative action std), and a weight file that changes under a running policy. The policy must refuse the chunk
// (InferStatus::non_finite) on EVERY kernel path — the AVX-512 exp once clamped NaN into a finite value — or refuse
// the file at load; and it must keep working, with the same numbers, when its file is truncated, rewritten or deleted.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "../format/tiny_file.h"
#include "lewam/exporter/export.h"
#include "lewam/format/file_layout.h"
#include "lewam/kernels/kernels.h"
#include "lewam/policy.h"

namespace lf = lewam::format;
namespace lk = lewam::kernels;

namespace {

std::string temp_path(const std::string& name) {
  return ::testing::TempDir() + "lewam_hostile_" + std::to_string(::getpid()) + "_" + name;
}

// A tiny exported model (cached per dtype), as bytes.
const std::vector<uint8_t>& tiny_bytes(lewam::WeightDtype dt) {
  static std::vector<uint8_t> cache[2];
  auto& b = cache[static_cast<int>(dt)];
  if (b.empty()) {
    const std::string p = temp_path(dt == lewam::WeightDtype::bf16 ? "bf16.lwm" : "f32.lwm");
    auto ck = lewam::exporter::make_synthetic_checkpoint(lewam::exporter::SyntheticKind::tiny, 5);
    lewam::exporter::ExportOptions o;
    o.dtype = dt;
    auto r = lewam::exporter::export_model(ck, p, o);
    EXPECT_TRUE(r.is_ok()) << r.message();
    b = lf::test::read_bytes(p);
    std::filesystem::remove(p);
  }
  return b;
}

// Overwrites f32 element `index` of tensor `name` and re-seals every checksum.
std::vector<uint8_t> patched(lewam::WeightDtype dt, const std::string& name, size_t index, float value) {
  std::vector<uint8_t> f = tiny_bytes(dt);
  const size_t e = lf::test::entry_offset(f, lf::test::entry_index(f, name));
  const uint64_t off = lf::load_u64(f.data() + e + lf::ent::offset);
  EXPECT_EQ(lf::load_u32(f.data() + e + lf::ent::dtype), 0u) << name << " is not f32";
  std::memcpy(f.data() + off + 4 * index, &value, 4);
  lf::test::reseal_all(f);
  return f;
}

struct Images {
  std::vector<uint8_t> px[3];
  Images() {
    std::mt19937 g(3);
    for (auto& v : px) {
      v.resize(320 * 240 * 3);
      for (auto& b : v) b = static_cast<uint8_t>(g());
    }
  }
  lewam::ImageView view(int i) const { return {px[i].data(), 320, 240, 960}; }
};

std::vector<lk::Isa> isas() {
  const lk::IsaList l = lk::supported_isas();
  return std::vector<lk::Isa>(l.begin(), l.end());
}
struct IsaGuard {
  ~IsaGuard() { lk::set_isa(lk::detected_isa()); }
};

lewam::InferStatus infer_file(const std::string& path, std::vector<float>* out = nullptr) {
  auto p = lewam::Policy::create(path, {});
  EXPECT_TRUE(p.is_ok()) << p.message();
  if (!p) return lewam::InferStatus::bad_image;
  Images im;
  std::vector<float> noise(static_cast<size_t>((*p)->horizon() * (*p)->action_dim()), 0.5f);
  std::vector<float> a(noise.size());
  const auto st = (*p)->infer(im.view(0), im.view(1), im.view(2), 1, noise.data(), a.data());
  if (out) *out = a;
  return st;
}

struct Case {
  const char* tensor;
  size_t index;
  float value;
};

}  // namespace

TEST(HostileWeights, NanOrInfInTablesAndNormWeightsIsNonFiniteOnEveryIsa) {
  IsaGuard guard;
  const float nan = std::numeric_limits<float>::quiet_NaN(), inf = std::numeric_limits<float>::infinity();
  // rope.cos row 0 (a vision token) and an action row; q_norm / k_norm scales; the final norm.
  const Case cases[] = {{"rope.cos", 0, nan}, {"rope.cos", 1, inf},     {"rope.sin", 17, nan},
                        {"pred.0.q_norm.w", 0, nan}, {"pred.0.k_norm.w", 3, -inf}, {"pred.0.attn_ln.w", 2, nan},
                        {"enc.0.ln1.w", 1, nan}, {"time.emb", 5, nan}};
  for (auto dt : {lewam::WeightDtype::f32, lewam::WeightDtype::bf16}) {
    for (const Case& c : cases) {
      const std::string path = temp_path("patched.lwm");
      lf::test::write_bytes(path, patched(dt, c.tensor, c.index, c.value));
      for (lk::Isa isa : isas()) {
        lk::set_isa(isa);
        EXPECT_EQ(infer_file(path), lewam::InferStatus::non_finite)
            << c.tensor << "[" << c.index << "] = " << c.value << ", " << (dt == lewam::WeightDtype::bf16 ? "bf16" : "f32")
            << " file, ISA " << lk::isa_name(isa);
      }
      std::filesystem::remove(path);
    }
  }
}

TEST(HostileWeights, ActionStdThatIsNotPositiveAndFiniteIsRefusedAtLoad) {
  const float nan = std::numeric_limits<float>::quiet_NaN(), inf = std::numeric_limits<float>::infinity();
  const Case cases[] = {{"action.std", 0, 0.0f},  {"action.std", 1, -1.0f}, {"action.std", 2, nan},
                        {"action.std", 0, inf},   {"action.mean", 1, nan},  {"action.mean", 0, -inf}};
  for (const Case& c : cases) {
    const std::string path = temp_path("stats.lwm");
    lf::test::write_bytes(path, patched(lewam::WeightDtype::f32, c.tensor, c.index, c.value));
    auto p = lewam::Policy::create(path, {});
    ASSERT_FALSE(p.is_ok()) << c.tensor << "[" << c.index << "] = " << c.value << " was accepted";
    EXPECT_NE(p.message().find(c.tensor), std::string::npos) << p.message();
    std::string idx = "[";
    idx += std::to_string(c.index);
    idx += ']';
    EXPECT_NE(p.message().find(idx), std::string::npos) << p.message();
    std::filesystem::remove(path);
  }
}

// The policy owns its weight bytes: truncating, rewriting in place (cp new.lwm live.lwm) or deleting the file while
// it runs changes nothing (a shared file mapping would SIGBUS on the truncated pages or silently use the new bytes).
TEST(HostileWeights, RunningPolicySurvivesItsFileBeingTruncatedRewrittenOrDeleted) {
  const std::string path = temp_path("live.lwm");
  const auto& good = tiny_bytes(lewam::WeightDtype::f32);
  const auto other = patched(lewam::WeightDtype::f32, "action.mean", 0, 123.0f);  // a different, valid file
  for (int what = 0; what < 3; ++what) {
    lf::test::write_bytes(path, good);
    lewam::PolicyOptions o;
    o.lock_memory = what == 1;  // with and without mlock
    auto p = lewam::Policy::create(path, o);
    ASSERT_TRUE(p.is_ok()) << p.message();
    Images im;
    std::vector<float> noise(static_cast<size_t>((*p)->horizon() * (*p)->action_dim()), 0.25f);
    std::vector<float> before(noise.size()), after(noise.size());
    ASSERT_EQ((*p)->infer(im.view(0), im.view(1), im.view(2), 0, noise.data(), before.data()),
              lewam::InferStatus::ok);
    if (what == 0) {
      ASSERT_EQ(::truncate(path.c_str(), 4096), 0);
    } else if (what == 1) {
      lf::test::write_bytes(path, other);  // O_TRUNC + write: same inode, new bytes
    } else {
      ASSERT_EQ(::truncate(path.c_str(), 0), 0);
      std::filesystem::remove(path);
    }
    ASSERT_EQ((*p)->infer(im.view(0), im.view(1), im.view(2), 0, noise.data(), after.data()),
              lewam::InferStatus::ok)
        << "case " << what;
    EXPECT_EQ(std::memcmp(before.data(), after.data(), before.size() * 4), 0) << "case " << what;
  }
  std::filesystem::remove(path);
}

// A hostile world-model tensor (the head's query tokens or its RoPE table) leaves the chunk alone and makes
// predict_future report non_finite rather than hand back NaN features.
TEST(HostileWeights, NanInAWorldModelTensorIsNonFiniteForTheFuturePassOnly) {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const Case cases[] = {{"future.query_pos", 3, nan}, {"future.mask_token", 0, nan}, {"future.rope.cos", 2, nan},
                        {"future.head.fc2.b", 1, nan}};
  for (const Case& c : cases) {
    const std::string path = temp_path("patched_future.lwm");
    lf::test::write_bytes(path, patched(lewam::WeightDtype::f32, c.tensor, c.index, c.value));
    auto p = lewam::Policy::create(path, {});
    ASSERT_TRUE(p.is_ok()) << p.message();
    ASSERT_TRUE((*p)->has_world_model());
    Images im;
    std::vector<float> noise(static_cast<size_t>((*p)->horizon() * (*p)->action_dim()), 0.5f), a(noise.size());
    EXPECT_EQ((*p)->infer(im.view(0), im.view(1), im.view(2), 1, noise.data(), a.data()), lewam::InferStatus::ok)
        << c.tensor;
    const auto& e = (*p)->config().encoder;
    std::vector<float> f(static_cast<size_t>(e.image_size / e.patch_size) * (e.image_size / e.patch_size) * e.hidden);
    EXPECT_EQ((*p)->predict_future(1, f.data()), lewam::InferStatus::non_finite) << c.tensor;
    std::filesystem::remove(path);
  }
}
