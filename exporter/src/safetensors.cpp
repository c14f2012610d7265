#include "lewam/exporter/safetensors.h"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <nlohmann/json.hpp>

#include "lewam/format/panel16.h"
#include "strict_io.h"

namespace lewam::exporter {
namespace {

// Element size of the safetensors dtypes we know; 0 = unknown string.
uint64_t st_elem_bytes(const std::string& d) {
  if (d == "F64" || d == "I64" || d == "U64") return 8;
  if (d == "F32" || d == "I32" || d == "U32") return 4;
  if (d == "F16" || d == "BF16" || d == "I16" || d == "U16") return 2;
  if (d == "I8" || d == "U8" || d == "BOOL" || d == "F8_E4M3" || d == "F8_E5M2") return 1;
  return 0;
}

}  // namespace

float f16_to_f32(uint16_t h) {
  const uint32_t sign = (h & 0x8000u) << 16;
  uint32_t exp = (h >> 10) & 0x1f;
  uint32_t mant = h & 0x3ffu;
  uint32_t u;
  if (exp == 0x1f) {
    u = sign | 0x7f800000u | (mant << 13);
  } else if (exp != 0) {
    u = sign | ((exp + 112) << 23) | (mant << 13);
  } else if (mant == 0) {
    u = sign;
  } else {  // subnormal half: mant * 2^-24, exact in fp32
    const float m = std::ldexp(static_cast<float>(mant), -24);
    return sign ? -m : m;
  }
  float f;
  std::memcpy(&f, &u, 4);
  return f;
}

SafetensorsFile::~SafetensorsFile() {
  if (map_) munmap(map_, size_);
}

const StTensor* SafetensorsFile::find(std::string_view name) const {
  auto it = index_.find(std::string(name));
  return it == index_.end() ? nullptr : &tensors_[it->second];
}

namespace {

// One header entry as a tensor inside the data area [data0, data0 + data_size) of the map at base. Empty: t is set;
// else the reason it is refused (without the tensor's name, which the caller prefixes).
std::string parse_entry(const std::string& name, const nlohmann::json& v, const uint8_t* base, uint64_t data0,
                        uint64_t data_size, StTensor& t) {
  if (!v.is_object() || !v.contains("dtype") || !v["dtype"].is_string() || !v.contains("shape") ||
      !v["shape"].is_array() || !v.contains("data_offsets") || !v["data_offsets"].is_array() ||
      v["data_offsets"].size() != 2)
    return "header entry needs string dtype, array shape and data_offsets [begin, end]";
  t.name = name;
  t.dtype = v["dtype"].get<std::string>();
  t.convertible = t.dtype == "F32" || t.dtype == "BF16" || t.dtype == "F16";
  for (const auto& d : v["shape"]) {
    if (!d.is_number_unsigned()) return "shape entries must be non-negative integers";
    const uint64_t n = d.get<uint64_t>();
    if (n > (uint64_t(1) << 40) || (n && t.elements > (uint64_t(1) << 50) / n)) return "shape too large";
    t.shape.push_back(n);
    t.elements *= n;
  }
  const auto& off = v["data_offsets"];
  if (!off[0].is_number_unsigned() || !off[1].is_number_unsigned()) return "data_offsets must be non-negative integers";
  const uint64_t b = off[0].get<uint64_t>(), e = off[1].get<uint64_t>();
  if (b > e || e > data_size)
    return "data_offsets [" + std::to_string(b) + ", " + std::to_string(e) + ") lie outside the data area of " +
           std::to_string(data_size) + " bytes (file truncated?)";
  t.nbytes = e - b;
  t.data = base + data0 + b;
  const uint64_t eb = st_elem_bytes(t.dtype);
  if (eb && t.nbytes != t.elements * eb)
    return "data_offsets span " + std::to_string(t.nbytes) + " bytes, but " + t.dtype + " shape needs " +
           std::to_string(t.elements * eb);
  return {};
}

// No two tensors may share bytes: aliasing offsets would export one tensor's data under two names. Empty when none
// do; data: the start of the data area (offsets in the message are relative to it).
std::string find_overlap(const std::vector<StTensor>& tensors, const uint8_t* data) {
  std::vector<const StTensor*> by_off;
  for (const auto& t : tensors)
    if (t.nbytes) by_off.push_back(&t);
  std::sort(by_off.begin(), by_off.end(), [](const StTensor* a, const StTensor* b) { return a->data < b->data; });
  for (size_t i = 1; i < by_off.size(); ++i) {
    const StTensor& a = *by_off[i - 1];
    const StTensor& b = *by_off[i];
    if (b.data < a.data + a.nbytes) {
      const uint64_t ab = static_cast<uint64_t>(a.data - data), bb = static_cast<uint64_t>(b.data - data);
      return "tensors '" + a.name + "' data_offsets [" + std::to_string(ab) + ", " + std::to_string(ab + a.nbytes) +
             ") and '" + b.name + "' [" + std::to_string(bb) + ", " + std::to_string(bb + b.nbytes) +
             ") overlap: each tensor must own its bytes";
    }
  }
  return {};
}

}  // namespace

Result<std::unique_ptr<SafetensorsFile>> SafetensorsFile::open(const std::string& path) {
  using R = Result<std::unique_ptr<SafetensorsFile>>;
  auto fail = [&](const std::string& m) { return R::failure(path + ": " + m); };
  uint64_t size = 0;
  std::string open_err;
  const int fd = detail::open_regular(path, size, open_err);  // a FIFO is refused before it can block
  if (fd < 0) return fail(open_err);
  if (size < 8) {
    ::close(fd);
    return fail("truncated safetensors file: " + std::to_string(size) + " bytes, the header length alone needs 8");
  }
  void* map = mmap(nullptr, size, PROT_READ, MAP_PRIVATE, fd, 0);
  ::close(fd);
  if (map == MAP_FAILED) return fail(std::string("mmap failed: ") + std::strerror(errno));
  std::unique_ptr<SafetensorsFile> f(new SafetensorsFile());
  f->path_ = path;
  f->map_ = map;
  f->size_ = size;
  const uint8_t* base = static_cast<const uint8_t*>(map);
  uint64_t hlen = 0;
  for (int i = 0; i < 8; ++i) hlen |= static_cast<uint64_t>(base[i]) << (8 * i);
  if (hlen > size - 8 || hlen > (uint64_t(100) << 20))
    return fail("header length " + std::to_string(hlen) + " exceeds the file (" + std::to_string(size) +
                " bytes) or the 100 MB limit: truncated or not a safetensors file");
  nlohmann::json header;
  std::string json_err;
  if (!detail::parse_json_strict(reinterpret_cast<const char*>(base + 8), reinterpret_cast<const char*>(base + 8 + hlen),
                                 header, json_err))
    return fail("malformed safetensors JSON header: " + json_err);
  if (!header.is_object()) return fail("safetensors header is not a JSON object");
  const uint64_t data0 = 8 + hlen;
  for (auto it = header.begin(); it != header.end(); ++it) {
    if (it.key() == "__metadata__") continue;
    StTensor t;
    if (std::string e = parse_entry(it.key(), it.value(), base, data0, size - data0, t); !e.empty())
      return fail("tensor '" + it.key() + "': " + e);
    f->index_.emplace(t.name, f->tensors_.size());
    f->tensors_.push_back(std::move(t));
  }
  if (std::string e = find_overlap(f->tensors_, base + data0); !e.empty()) return fail(e);
  return R(std::move(f));
}

void SafetensorsFile::to_f32(const StTensor& t, float* dst) {
  const uint8_t* p = t.data;
  if (t.dtype == "F32") {
    std::memcpy(dst, p, t.elements * 4);  // little-endian host (checked at build time by the format's marker)
  } else if (t.dtype == "BF16") {
    for (uint64_t i = 0; i < t.elements; ++i)
      dst[i] = format::bf16_to_f32(static_cast<uint16_t>(p[2 * i] | (p[2 * i + 1] << 8)));
  } else if (t.dtype == "F16") {
    for (uint64_t i = 0; i < t.elements; ++i) dst[i] = f16_to_f32(static_cast<uint16_t>(p[2 * i] | (p[2 * i + 1] << 8)));
  }
}

void SafetensorsFile::release(const StTensor& t) const {
  const long page = sysconf(_SC_PAGESIZE);
  const uintptr_t b = reinterpret_cast<uintptr_t>(t.data);
  const uintptr_t start = (b + page - 1) / page * page;  // only pages fully inside the tensor
  const uintptr_t end = (b + t.nbytes) / page * page;
  if (end > start) madvise(reinterpret_cast<void*>(start), end - start, MADV_DONTNEED);
}

}  // namespace lewam::exporter
