// A camera image as the runtime reads it: borrowed 8-bit interleaved RGB rows. Shared by the public Policy API, the
// backends' preprocessing and the image loaders, none of which owns the pixels.
#pragma once

#include <cstdint>

namespace lewam {

// An 8-bit interleaved RGB image (R, G, B order; OpenCV's BGR must be converted by the caller).
struct ImageView {
  const uint8_t* data = nullptr;
  int width = 0;
  int height = 0;
  int stride_bytes = 0;  // bytes per row; >= 3 * width
};

}  // namespace lewam
