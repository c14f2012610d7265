// fuzz-image: lewam-infer's image path: PNG bytes → image::decode_rgb (IHDR size check, OpenCV decode, depth /
// channel / 4:3 checks, BGR→RGB) → ImageView → Policy::infer on a tiny synthetic model (triplet canvas, resize,
// normalisation, encoder, sampler).
// Invariants: an accepted image is 8-bit RGB, 4:3, within the camera limits, with a row stride ≥ 3·width; the policy
// accepts every image decode_rgb accepts (no bad_image after a successful decode) and returns finite actions.
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <string>
#include <vector>

#include "fuzz_support.h"
#include "lewam/exporter/export.h"
#include "lewam/image_io.h"
#include "lewam/model/limits.h"
#include "lewam/policy.h"

namespace {

lewam::Policy& tiny_policy() {
  static std::unique_ptr<lewam::Policy> policy = [] {
    char dir[] = "/tmp/lewam-fuzz-image-XXXXXX";
    if (!mkdtemp(dir)) std::abort();
    const std::string path = std::string(dir) + "/tiny.lwm";
    auto ck = lewam::exporter::make_synthetic_checkpoint(lewam::exporter::SyntheticKind::tiny, 1);
    auto rep = lewam::exporter::export_model(ck, path, {});
    FUZZ_CHECK(rep.is_ok(), "tiny export failed: %s", rep.message().c_str());
    lewam::PolicyOptions opt;
    opt.threads = 1;
    auto p = lewam::Policy::create(path, opt);
    FUZZ_CHECK(p.is_ok(), "tiny policy failed: %s", p.message().c_str());
    ::unlink(path.c_str());
    ::rmdir(dir);
    return std::move(*p);
  }();
  return *policy;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  lewam::Policy& policy = tiny_policy();
  cv::Mat rgb;
  const lewam::Status s = lewam::image::decode_rgb(data, size, "fuzz image", rgb);
  if (!s) {
    FUZZ_CHECK(!s.message().empty(), "a refused image must say why");
    return 0;
  }
  FUZZ_CHECK(rgb.type() == CV_8UC3, "accepted type %d", rgb.type());
  FUZZ_CHECK(static_cast<int64_t>(rgb.cols) * 3 == static_cast<int64_t>(rgb.rows) * 4, "accepted %dx%d", rgb.cols,
             rgb.rows);
  FUZZ_CHECK(rgb.cols <= lewam::model::kMaxCameraWidth && rgb.rows <= lewam::model::kMaxCameraHeight,
             "accepted %dx%d beyond the camera limits", rgb.cols, rgb.rows);
  const lewam::ImageView v = lewam::image::view_of(rgb);
  FUZZ_CHECK(v.data && v.stride_bytes >= 3 * v.width, "view stride %d for width %d", v.stride_bytes, v.width);
  const size_t n = static_cast<size_t>(policy.horizon()) * static_cast<size_t>(policy.action_dim());
  std::vector<float> noise(n, 0.5f), actions(n);
  const lewam::InferStatus st = policy.infer(v, v, v, 0, noise.data(), actions.data());
  FUZZ_CHECK(st == lewam::InferStatus::ok, "infer refused a decoded %dx%d image: %s", v.width, v.height,
             lewam::to_string(st));
  for (float a : actions) FUZZ_CHECK(std::isfinite(a), "non-finite action");
  return 0;
}
