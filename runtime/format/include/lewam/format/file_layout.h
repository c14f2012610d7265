// Byte layout of a .lwm file (docs/format.md is the prose version of this header). Everything is little-endian.
//
//   [0, 128)                   header (fixed size in major version 1; written last by the writer)
//   [128, 128 + config_bytes)  config block: ModelConfig encoded field by field (encode_config below)
//   zero padding to 4096
//   tensor data                each tensor starts at a multiple of 4096, zero padding between tensors
//   directory                  tensor_count entries of 128 bytes, right after the last tensor (8-aligned)
//
// Exposed so tests and tools can build or patch files; the runtime only needs WeightFile.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "lewam/format/model_config.h"
#include "lewam/status.h"

namespace lewam::format {

constexpr uint16_t kVersionMajor = 1;
// The newest minor this reader understands. 1.1 adds int8 weight files (weight_dtype 2, dtype code 2, the i8
// PANEL16 quads, the .w_scale tensors); a writer stamps 1.1 on int8 files only, so f32 and bf16 files stay 1.0,
// byte for byte, and load in 1.0 readers. 1.2 adds the optional world-model tensors (future.*; older readers refuse
// such a file, naming the tensors as unexpected). 1.3 appends the task names to the config block
// (encode_task_names; older readers load such a file as before, ignoring the names). A writer stamps the lowest
// minor that has every part the file uses.
constexpr uint16_t kVersionMinor = 3;
inline uint16_t version_minor_for(WeightDtype d) { return d == WeightDtype::int8 ? 1 : 0; }
constexpr uint16_t kWorldModelMinor = 2;
constexpr uint16_t kTaskNamesMinor = 3;
inline uint16_t version_minor_for(WeightDtype d, bool world_model) {
  return world_model ? kWorldModelMinor : version_minor_for(d);
}
// The minor a writer stamps: the lowest that has every feature the file uses.
inline uint16_t file_version_minor(WeightDtype d, bool task_names, bool world_model) {
  return task_names ? kTaskNamesMinor : version_minor_for(d, world_model);
}
constexpr uint32_t kMaxTaskNameBytes = 64;
constexpr std::array<char, 8> kMagic = {'L', 'E', 'W', 'A', 'M', 'L', 'W', 'M'};
constexpr uint32_t kEndianMarker = 0x01020304u;  // stored as bytes 04 03 02 01
constexpr uint32_t kAlignment = 4096;
constexpr uint32_t kHeaderBytes = 128;
constexpr uint32_t kDirEntryBytes = 128;
constexpr uint32_t kMaxNameBytes = 64;  // including the terminating NUL
constexpr uint32_t kMaxTensors = 1u << 20;

// Header field offsets.
namespace hdr {
constexpr size_t magic = 0;             // u8[8]
constexpr size_t version_major = 8;     // u16
constexpr size_t version_minor = 10;    // u16
constexpr size_t endian = 12;           // u32
constexpr size_t header_bytes = 16;     // u32
constexpr size_t config_bytes = 20;     // u32
constexpr size_t config_offset = 24;    // u64
constexpr size_t directory_offset = 32; // u64
constexpr size_t directory_bytes = 40;  // u64
constexpr size_t tensor_count = 48;     // u32
constexpr size_t alignment = 52;        // u32
constexpr size_t data_offset = 56;      // u64 first tensor byte (= round_up(config end, 4096))
constexpr size_t file_bytes = 64;       // u64 total file size
constexpr size_t config_crc = 72;       // u32 CRC32C of the config block
constexpr size_t directory_crc = 76;    // u32 CRC32C of the directory
constexpr size_t body_crc = 80;         // u32 CRC32C of bytes [128, file_bytes): the whole file after the header
constexpr size_t task_names_bytes = 84; // u32, 1.3: bytes of the task-name section at config block + kConfigBytesV1
                                        // (0: none); read only in files of minor >= 3
// [88, 124) reserved, zero in 1.0 (a newer minor may use it; older readers ignore it)
constexpr size_t header_crc = 124;      // u32 CRC32C of bytes [0, 124)
}  // namespace hdr

// Directory entry field offsets (entry is kDirEntryBytes long).
namespace ent {
constexpr size_t name = 0;      // char[64], NUL-terminated, NUL-padded
constexpr size_t dtype = 64;    // u32 DType
constexpr size_t layout = 68;   // u32 Layout (panel16.h)
constexpr size_t ndim = 72;     // u32 1..4
constexpr size_t crc = 76;      // u32 CRC32C of the stored bytes
constexpr size_t shape = 80;    // u64[4], unused dims = 1
constexpr size_t offset = 112;  // u64
constexpr size_t nbytes = 120;  // u64
}  // namespace ent

// Size of the config block written by this version (minor 0). A file of a newer minor may carry a longer block;
// the reader decodes this many bytes and ignores the rest.
extern const uint32_t kConfigBytesV1;

std::vector<uint8_t> encode_config(const ModelConfig& cfg);

// The task-name section a 1.3 config block carries after its kConfigBytesV1 bytes (hdr::task_names_bytes long): u32 count (= num_tasks), then per
// task id in order a u16 byte length and that many UTF-8 bytes, zero padding to a multiple of 4.
// check_task_names: count = num_tasks, every name 1..kMaxTaskNameBytes bytes of printable ASCII other than space,
// not all digits (so "--task 12" always means an id), no duplicates; the message names the offending entry.
Status check_task_names(const std::vector<std::string>& names, uint32_t num_tasks);
std::vector<uint8_t> encode_task_names(const std::vector<std::string>& names);
// Decodes the section from [p, p + n) (n: the bytes after kConfigBytesV1) and checks it; the error says why.
Status decode_task_names(const uint8_t* p, size_t n, uint32_t num_tasks, std::vector<std::string>& names);
// n must be >= kConfigBytesV1; trailing bytes are ignored.
ModelConfig decode_config(const uint8_t* p, size_t n);

// RoPE head-dim split of docs/model.md §7.4 (upstream split_head_dim_for_3d_rope); error for dim_head < 6 or odd.
struct RopeSplit {
  uint32_t t = 0, h = 0, w = 0;
};
Result<RopeSplit> rope_split(uint32_t dim_head);

// Continue a CRC32C over a second block: crc32c(a ++ b) == crc32c_combine(crc32c(a), crc32c(b), len(b)).
uint32_t crc32c_combine(uint32_t crc_a, uint32_t crc_b, uint64_t len_b);
// Which CRC32C implementation runs on this CPU ("sse4.2", "armv8-crc", "table").
const char* crc32c_impl();
uint32_t crc32c_table(const void* data, size_t n, uint32_t seed = 0);

// Little-endian helpers.
inline uint16_t load_u16(const uint8_t* p) { return static_cast<uint16_t>(p[0] | (p[1] << 8)); }
inline uint32_t load_u32(const uint8_t* p) {
  return static_cast<uint32_t>(p[0]) | (static_cast<uint32_t>(p[1]) << 8) | (static_cast<uint32_t>(p[2]) << 16) |
         (static_cast<uint32_t>(p[3]) << 24);
}
inline uint64_t load_u64(const uint8_t* p) {
  return static_cast<uint64_t>(load_u32(p)) | (static_cast<uint64_t>(load_u32(p + 4)) << 32);
}
inline void store_u16(uint8_t* p, uint16_t v) {
  p[0] = static_cast<uint8_t>(v);
  p[1] = static_cast<uint8_t>(v >> 8);
}
inline void store_u32(uint8_t* p, uint32_t v) {
  for (int i = 0; i < 4; ++i) p[i] = static_cast<uint8_t>(v >> (8 * i));
}
inline void store_u64(uint8_t* p, uint64_t v) {
  for (int i = 0; i < 8; ++i) p[i] = static_cast<uint8_t>(v >> (8 * i));
}

// Recompute the header CRC of a header buffer in place (tests patch headers with this).
void reseal_header(uint8_t* header128);

}  // namespace lewam::format
