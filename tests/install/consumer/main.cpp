// lewam_consumer_policy MODEL.lwm: what an outside program does with lewam::lewam. Creates a Policy from the file,
// runs one infer() on three synthetic 4:3 RGB images, checks the status and that every action is finite, and prints
// the chunk's shape. Exit 0 only if all of that worked.
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <vector>

#include "lewam/policy.h"

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: lewam_consumer_policy MODEL.lwm\n");
    return 2;
  }
  lewam::PolicyOptions options;
  options.threads = 2;
  auto created = lewam::Policy::create(argv[1], options);
  if (!created) {
    std::fprintf(stderr, "lewam_consumer_policy: %s\n", created.message().c_str());
    return 1;
  }
  lewam::Policy& policy = *created.value();

  // Head, left wrist, right wrist: 320 x 240 gradients, a different one per camera.
  constexpr int kW = 320, kH = 240;
  std::vector<uint8_t> pixels[3];
  lewam::ImageView views[3];
  for (int c = 0; c < 3; ++c) {
    pixels[c].resize(static_cast<size_t>(kW) * kH * 3);
    for (int y = 0; y < kH; ++y)
      for (int x = 0; x < kW; ++x)
        for (int ch = 0; ch < 3; ++ch)
          pixels[c][(static_cast<size_t>(y) * kW + x) * 3 + ch] =
              static_cast<uint8_t>((x + 2 * y + 60 * c + 85 * ch) % 256);
    views[c] = lewam::ImageView{pixels[c].data(), kW, kH, 3 * kW};
  }

  const int horizon = policy.horizon(), dim = policy.action_dim();
  std::vector<float> actions(static_cast<size_t>(horizon) * dim);
  const lewam::InferStatus st = policy.infer(views[0], views[1], views[2], 0, nullptr, actions.data());
  if (st != lewam::InferStatus::ok) {
    std::fprintf(stderr, "lewam_consumer_policy: infer: %s\n", lewam::to_string(st));
    return 1;
  }
  for (float a : actions) {
    if (!std::isfinite(a)) {
      std::fprintf(stderr, "lewam_consumer_policy: infer returned ok with a non-finite action\n");
      return 1;
    }
  }
  std::printf("lewam_consumer_policy: %s: chunk %d x %d (horizon x action_dim), first action %.6f ... %.6f\n",
              argv[1], horizon, dim, static_cast<double>(actions[0]),
              static_cast<double>(actions[static_cast<size_t>(dim) - 1]));
  return 0;
}
