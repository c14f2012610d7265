// The .lwm weight file: one reader shared by exporter and runtime, and the writer the exporter uses.
// docs/format.md is the byte-level specification. The reader mmaps the file, validates every header field, offset,
// size and shape against the config, verifies checksums, and turns any malformed input into a Status that names the
// field; it never crashes or reads out of bounds.
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "lewam/format/model_config.h"
#include "lewam/format/panel16.h"
#include "lewam/status.h"

namespace lewam::format {

enum class DType : uint32_t { f32 = 0, bf16 = 1, i8 = 2 };
size_t dtype_bytes(DType d);

constexpr uint32_t kMaxDims = 4;

// One row of the tensor directory, resolved against the mapping.
struct TensorView {
  std::string name;
  DType dtype = DType::f32;
  Layout layout = Layout::row_major;
  uint32_t ndim = 0;
  uint64_t shape[kMaxDims] = {1, 1, 1, 1};
  uint64_t offset = 0;   // from the start of the file, multiple of 4096
  uint64_t nbytes = 0;   // stored bytes (packed size for PANEL16)
  uint32_t crc32c = 0;
  const void* data = nullptr;  // into the mapping

  uint64_t elements() const;  // product of the logical shape
  const float* f32() const { return static_cast<const float*>(data); }
  const uint16_t* bf16() const { return static_cast<const uint16_t*>(data); }
  const int8_t* i8() const { return static_cast<const int8_t*>(data); }
};

// What the architecture needs: every tensor of the config with its logical shape, dtype and layout (the table in
// model_config.h). Used by the exporter to build the file and by the reader to validate it.
// optional: a member of the world-model group (future.*): a file carries all of the group or none of it.
struct TensorSpec {
  std::string name;
  DType dtype;  // what the exporter writes
  Layout layout;
  std::vector<uint64_t> shape;
  bool optional = false;
  // A second dtype a reader also accepts (int8 files: action ends in f32, as the first int8 exporter wrote them).
  std::optional<DType> also = std::nullopt;
  bool accepts(DType d) const { return d == dtype || (also && d == *also); }
};
std::vector<TensorSpec> expected_tensors(const ModelConfig& cfg);

// Config values that cannot work (grid_h·grid_w ≠ context_length, fusion layers ≠ encoder layers, odd dim_head,
// RoPE split not summing to dim_head, canvas geometry inconsistent, ...). The message names the field(s).
Status validate_config(const ModelConfig& cfg);

struct OpenOptions {
  bool verify_checksums = true;  // per-tensor CRC32C + whole-file CRC32C
  bool lock_memory = false;      // mlock the mapping (best effort; WeightFile::locked() tells)
};

class WeightFile {
 public:
  static Result<std::unique_ptr<WeightFile>> open(const std::string& path, const OpenOptions& options = {});
  // The same validation on bytes already in memory, without reading or copying them (the fuzzer's path; also for
  // weights embedded in a program). The bytes are borrowed: they must stay valid and unchanged for the WeightFile's
  // life, and tensor data points into them (4096-byte aligned bytes keep every tensor aligned, as open()'s copy).
  // name stands for the path in messages. lock_memory is ignored.
  static Result<std::unique_ptr<WeightFile>> view_bytes(const void* data, size_t size, const std::string& name,
                                                        const OpenOptions& options = {});
  ~WeightFile();
  WeightFile(const WeightFile&) = delete;
  WeightFile& operator=(const WeightFile&) = delete;

  const ModelConfig& config() const { return config_; }
  uint16_t version_major() const { return major_; }
  uint16_t version_minor() const { return minor_; }
  // Task id → name, from a 1.3 file's task-name section; empty for files without one (numeric tasks only).
  const std::vector<std::string>& task_names() const { return task_names_; }
  const std::vector<TensorView>& tensors() const { return tensors_; }
  // nullptr when absent. The reader already checked every expected tensor is present with the right shape/dtype.
  const TensorView* find(std::string_view name) const;
  size_t file_bytes() const { return size_; }
  bool locked() const { return locked_; }
  const std::string& path() const { return path_; }

 private:
  WeightFile() = default;
  std::string path_;
  ModelConfig config_{};
  uint16_t major_ = 0, minor_ = 0;
  std::vector<std::string> task_names_;
  std::vector<TensorView> tensors_;
  static Result<std::unique_ptr<WeightFile>> parse(std::unique_ptr<WeightFile> wf, const OpenOptions& options);
  void* map_ = nullptr;
  size_t size_ = 0;
  bool locked_ = false;
  bool owned_ = true;  // false: view_bytes() borrowed the caller's bytes
};

// Streaming writer: tensors are written in the order given, each aligned to 4096 bytes, then the directory and the
// header (with checksums) are finalised. Data never needs to be held in memory all at once. The bytes go to an
// exclusive, randomly named temporary next to the destination (".NAME.tmp-XXXXXX"), renamed over it by finish();
// a destination that exists and is not a regular file is refused; a writer destroyed unfinished deletes it.
class WeightFileWriter {
 public:
  // task_names (checked by check_task_names): stored in the config block, which makes the file 1.3; empty: none.
  static Result<std::unique_ptr<WeightFileWriter>> create(const std::string& path, const ModelConfig& cfg,
                                                          const std::vector<std::string>& task_names = {});
  ~WeightFileWriter();
  // data holds nbytes in the stored layout (already packed / converted by the caller).
  Status add(const std::string& name, DType dtype, Layout layout, const std::vector<uint64_t>& shape,
             const void* data, uint64_t nbytes);
  // Checks that exactly expected_tensors(cfg) was written, writes directory + header + file checksum, closes.
  Status finish();

 private:
  WeightFileWriter() = default;
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// A --task argument: a task id ("3", checked against num_tasks) or, for a file with task names, a name ("beat_block_
// hammer"). An unknown name's error lists the known ones; a name for a file without names says to pass an id.
Result<int> resolve_task(const std::string& arg, const std::vector<std::string>& names, uint32_t num_tasks);

// Deletes the temporaries of every unfinished WeightFileWriter. Async-signal-safe: meant for SIGINT/SIGTERM handlers
// of tools that write weight files (lewam-export), which then re-raise the signal.
void remove_unfinished_outputs() noexcept;

// CRC32C (Castagnoli), hardware-accelerated where the CPU has it (SSE4.2 / ARMv8 CRC), portable otherwise.
uint32_t crc32c(const void* data, size_t n, uint32_t seed = 0);

}  // namespace lewam::format
