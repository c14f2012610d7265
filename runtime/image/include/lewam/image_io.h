// Camera images for lewam-infer: encoded PNG bytes → 8-bit RGB cv::Mat → ImageView for Policy::infer.
// Every refusal is a Status naming the image (role and path) and what was expected; nothing here aborts.
#pragma once

#include <opencv2/core.hpp>

#include <cstddef>
#include <cstdint>
#include <string>

#include "lewam/image_view.h"
#include "lewam/status.h"

namespace lewam::image {

// Largest encoded file load_rgb reads (a 4096×4096 RGB PNG stored uncompressed is ≈ 48 MiB).
constexpr size_t kMaxEncodedBytes = size_t{64} << 20;

// Decodes an 8-bit, 3-channel PNG from memory into RGB (OpenCV decodes BGR; converted here). Refuses anything else:
// not a PNG, wider/taller than the runtime's camera limits (checked from the IHDR before decoding, so a hostile
// header cannot make the decoder allocate gigabytes), undecodable data, 16-bit samples, grayscale or alpha, not 4:3.
// `what` names the image in messages (e.g. "head image H.png").
Status decode_rgb(const uint8_t* bytes, size_t n, const std::string& what, cv::Mat& rgb);

// Reads a regular file (no FIFO or device: refused before a blocking open) and decode_rgb's it.
// role is "head", "left" or "right".
Status load_rgb(const std::string& path, const char* role, cv::Mat& rgb);

// The view Policy::infer takes, over a continuous or strided 8-bit RGB matrix (valid while rgb lives).
inline ImageView view_of(const cv::Mat& rgb) {
  return {rgb.data, rgb.cols, rgb.rows, static_cast<int>(rgb.step[0])};
}

}  // namespace lewam::image
