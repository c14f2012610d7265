// Minimal safetensors reader: 8-byte little-endian header length, JSON header, raw little-endian data.
// The file is mmapped; every entry's offsets are checked against the data area. `__metadata__` is ignored.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <unordered_map>
#include <vector>

#include "lewam/status.h"

namespace lewam::exporter {

struct StTensor {
  std::string name;
  std::string dtype;        // as written in the file ("F32", "BF16", "F16", "I64", ...)
  bool convertible = false; // F32, BF16 or F16: to_f32() can read it
  std::vector<uint64_t> shape;
  uint64_t elements = 1;
  const uint8_t* data = nullptr;
  uint64_t nbytes = 0;
};

class SafetensorsFile {
 public:
  static Result<std::unique_ptr<SafetensorsFile>> open(const std::string& path);
  ~SafetensorsFile();
  SafetensorsFile(const SafetensorsFile&) = delete;
  SafetensorsFile& operator=(const SafetensorsFile&) = delete;

  const std::vector<StTensor>& tensors() const { return tensors_; }
  const StTensor* find(std::string_view name) const;
  const std::string& path() const { return path_; }
  // Widens F32/BF16/F16 data to fp32 (dst holds t.elements floats). Unaligned data is fine.
  static void to_f32(const StTensor& t, float* dst);
  // Drops the tensor's pages from this process (keeps peak RSS low while streaming a multi-GB checkpoint).
  void release(const StTensor& t) const;

 private:
  SafetensorsFile() = default;
  std::string path_;
  void* map_ = nullptr;
  size_t size_ = 0;
  std::vector<StTensor> tensors_;
  std::unordered_map<std::string, size_t> index_;
};

float f16_to_f32(uint16_t h);

}  // namespace lewam::exporter
