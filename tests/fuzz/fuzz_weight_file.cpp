// fuzz-weight-file: bytes → WeightFile::view_bytes (the validation of WeightFile::open — header, config, directory,
// tensors, checksums — on the input in memory; open() only adds the file-type check and the read) → the graph's binding
// check (model::check_graph_bindings: what Policy::create verifies before it creates a backend). The backend's own
// allocation is left out on purpose: it depends on the config alone (fuzz-checkpoint-config sizes every buffer) and
// made each execution ~6x slower.
// The input is resealed first (every CRC recomputed where its range lies in the input), so mutations reach the
// structural and semantic checks instead of stopping at a checksum mismatch.
// Invariants: an opened file's tensors all lie inside the mapping, start on the 4096 grid, hold at least the bytes
// their shape, dtype and layout need, and are the input's bytes; every tensor the config needs is present with its
// shape; a file that opens either binds or is refused with a message.
#include <cstring>
#include <vector>

#include "fuzz_support.h"
#include "lewam/format/file_layout.h"
#include "lewam/format/weight_file.h"
#include "lewam/kernels/pack.h"
#include "lewam/model/graph.h"

namespace {

using namespace lewam::format;

// Recompute tensor CRCs, then directory, config, body and header CRCs, each only where its range is in bounds.
void reseal(std::vector<uint8_t>& f) {
  if (f.size() < kHeaderBytes) return;
  uint8_t* h = f.data();
  const size_t n = f.size();
  auto in_bounds = [n](uint64_t off, uint64_t len) { return off <= n && len <= n - off; };
  const uint64_t doff = load_u64(h + hdr::directory_offset), dbytes = load_u64(h + hdr::directory_bytes);
  const uint32_t count = load_u32(h + hdr::tensor_count);
  for (uint64_t i = 0; i < count; ++i) {
    const uint64_t e = doff + i * kDirEntryBytes;
    if (!in_bounds(e, kDirEntryBytes)) break;
    const uint64_t off = load_u64(h + e + ent::offset), nb = load_u64(h + e + ent::nbytes);
    if (in_bounds(off, nb)) store_u32(h + e + ent::crc, crc32c(h + off, nb));
  }
  if (in_bounds(doff, dbytes)) store_u32(h + hdr::directory_crc, crc32c(h + doff, dbytes));
  const uint32_t cb = load_u32(h + hdr::config_bytes);
  const uint64_t coff = load_u64(h + hdr::config_offset);
  if (in_bounds(coff, cb)) store_u32(h + hdr::config_crc, crc32c(h + coff, cb));
  store_u32(h + hdr::body_crc, crc32c(h + kHeaderBytes, n - kHeaderBytes));
  reseal_header(h);
}

uint64_t needed_bytes(const TensorView& t) {
  if (t.layout == lewam::kernels::Layout::panel16)
    return lewam::kernels::packed_bytes(t.shape[0], t.shape[1], dtype_bytes(t.dtype));
  return t.elements() * dtype_bytes(t.dtype);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  // One buffer reused across executions: a file round trip per input (memfd write, then open()'s read into fresh
  // pages) cost most of each execution. Validation does not depend on the buffer's alignment.
  static std::vector<uint8_t> bytes;
  bytes.assign(data, data + size);
  reseal(bytes);
  {
    auto wf = WeightFile::view_bytes(bytes.data(), bytes.size(), "fuzz.lwm");
    if (!wf) {
      FUZZ_CHECK(!wf.message().empty(), "a refused file must say why");
      return 0;
    }
    const WeightFile& w = **wf;
    FUZZ_CHECK(w.file_bytes() == bytes.size(), "file_bytes %zu, input %zu", w.file_bytes(), bytes.size());
    const uint8_t* base = nullptr;
    for (const TensorView& t : w.tensors()) {
      FUZZ_CHECK(t.offset <= bytes.size() && t.nbytes <= bytes.size() - t.offset,
                 "tensor %s [%llu, +%llu) outside the %zu-byte mapping", t.name.c_str(),
                 static_cast<unsigned long long>(t.offset), static_cast<unsigned long long>(t.nbytes), bytes.size());
      FUZZ_CHECK(t.offset % kAlignment == 0, "tensor %s offset %llu not 4096-aligned", t.name.c_str(),
                 static_cast<unsigned long long>(t.offset));
      FUZZ_CHECK(t.nbytes >= needed_bytes(t), "tensor %s holds %llu bytes, its shape needs %llu", t.name.c_str(),
                 static_cast<unsigned long long>(t.nbytes), static_cast<unsigned long long>(needed_bytes(t)));
      const uint8_t* b = static_cast<const uint8_t*>(t.data) - t.offset;
      if (!base) base = b;
      FUZZ_CHECK(b == base && b == bytes.data(), "tensor %s data pointer is not the input + offset", t.name.c_str());
      FUZZ_CHECK(std::memcmp(t.data, bytes.data() + t.offset, t.nbytes) == 0, "tensor %s bytes differ from the file",
                 t.name.c_str());
    }
    // the optional world-model group is all or none
    bool world_model = false;
    for (const TensorSpec& spec : expected_tensors(w.config()))
      world_model = world_model || (spec.optional && w.find(spec.name));
    for (const TensorSpec& spec : expected_tensors(w.config())) {
      const TensorView* t = w.find(spec.name);
      if (!t && spec.optional && !world_model) continue;
      FUZZ_CHECK(t != nullptr, "expected tensor %s missing from an accepted file", spec.name.c_str());
      FUZZ_CHECK(spec.accepts(t->dtype) && t->layout == spec.layout && t->ndim == spec.shape.size(),
                 "tensor %s dtype/layout/rank differ from the config's table", spec.name.c_str());
      for (size_t d = 0; d < spec.shape.size(); ++d)
        FUZZ_CHECK(t->shape[d] == spec.shape[d], "tensor %s dim %zu", spec.name.c_str(), d);
    }
    // Bind: the graph validates the config and binds every tensor it reads.
    const lewam::Status bound = lewam::model::check_graph_bindings(w);
    if (!bound) FUZZ_CHECK(!bound.message().empty(), "a refused bind must say why");
  }
  return 0;
}
