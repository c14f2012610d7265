#include "tiny_file.h"

#include <unistd.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <stdexcept>

#include "lewam/format/panel16.h"
#include "temp_files.h"

namespace lewam::format::test {

ModelConfig tiny_config(WeightDtype dtype) {
  ModelConfig c;
  c.weight_dtype = dtype;
  c.execute_steps = 3;
  c.encoder.image_size = 28;
  c.encoder.patch_size = 14;
  c.encoder.hidden = 16;
  c.encoder.layers = 1;
  c.encoder.heads = 2;
  c.encoder.mlp = 32;
  auto& p = c.predictor;
  p.token_dim = 16;
  p.heads = 2;
  p.dim_head = 8;
  p.mlp = 24;
  p.depth = 1;
  p.action_dim = 3;
  p.horizon = 4;
  p.num_tasks = 2;
  p.context_length = 4;
  p.grid_h = p.grid_w = 2;
  auto split = rope_split(8);
  p.rope_dt = split->t;
  p.rope_dh = split->h;
  p.rope_dw = split->w;
  p.fusion_enabled = 1;
  p.fusion_layers = 1;
  c.schedule.steps = 3;
  c.arena_bytes = 12345;
  return c;
}

std::map<std::string, std::vector<uint8_t>> write_tiny_file(const std::string& path, const ModelConfig& cfg,
                                                            uint64_t seed, const std::vector<std::string>& task_names,
                                                            bool world_model) {
  std::map<std::string, std::vector<uint8_t>> out;
  auto w = WeightFileWriter::create(path, cfg, task_names);
  if (!w) throw std::runtime_error(w.message());
  uint64_t s = seed * 0x9E3779B97F4A7C15ull + 1;
  for (const auto& spec : expected_tensors(cfg)) {
    if (spec.optional && !world_model) continue;
    uint64_t bytes;
    if (spec.layout == Layout::panel16)
      bytes = packed_bytes(spec.shape[0], spec.shape[1], dtype_bytes(spec.dtype));
    else {
      bytes = dtype_bytes(spec.dtype);
      for (auto d : spec.shape) bytes *= d;
    }
    std::vector<uint8_t> data(bytes);
    for (auto& b : data) {
      s = s * 6364136223846793005ull + 1442695040888963407ull;
      b = static_cast<uint8_t>(s >> 56);
    }
    if (spec.name == "action.std" || spec.name == "action.mean") {  // the reader checks these: finite, std > 0
      for (size_t i = 0; i + 4 <= data.size(); i += 4) {
        const float v = 0.25f + static_cast<float>(data[i]) / 64.0f;
        std::memcpy(data.data() + i, &v, 4);
      }
    }
    if (Status st = (*w)->add(spec.name, spec.dtype, spec.layout, spec.shape, data.data(), bytes); !st)
      throw std::runtime_error(st.message());
    out[spec.name] = std::move(data);
  }
  if (Status st = (*w)->finish(); !st) throw std::runtime_error(st.message());
  return out;
}

std::string temp_path(const std::string& stem) {
  static int counter = 0;
  std::string p = (std::filesystem::temp_directory_path() /
                   ("lewam_" + stem + "_" + std::to_string(getpid()) + "_" + std::to_string(counter++) + ".lwm"))
                      .string();
  lewam::test::remove_at_exit(p);
  return p;
}

std::vector<uint8_t> read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::vector<uint8_t>((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

void write_bytes(const std::string& path, const std::vector<uint8_t>& b) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
}

size_t entry_offset(const std::vector<uint8_t>& f, uint32_t i) {
  return static_cast<size_t>(load_u64(f.data() + hdr::directory_offset)) + size_t(i) * kDirEntryBytes;
}

uint32_t entry_index(const std::vector<uint8_t>& f, const std::string& name) {
  const uint32_t n = load_u32(f.data() + hdr::tensor_count);
  for (uint32_t i = 0; i < n; ++i)
    if (std::strncmp(reinterpret_cast<const char*>(f.data() + entry_offset(f, i)), name.c_str(), kMaxNameBytes) == 0)
      return i;
  throw std::runtime_error("no entry " + name);
}

void reseal_metadata(std::vector<uint8_t>& f) {
  if (f.size() < kHeaderBytes) return;
  uint8_t* h = f.data();
  const uint32_t cb = load_u32(h + hdr::config_bytes);
  if (cb <= f.size() - kHeaderBytes) store_u32(h + hdr::config_crc, crc32c(h + kHeaderBytes, cb));
  const uint64_t doff = load_u64(h + hdr::directory_offset), dbytes = load_u64(h + hdr::directory_bytes);
  if (doff <= f.size() && dbytes <= f.size() - doff) store_u32(h + hdr::directory_crc, crc32c(h + doff, dbytes));
  reseal_header(h);
}

}  // namespace lewam::format::test

namespace lewam::format::test {

void reseal_all(std::vector<uint8_t>& f) {
  if (f.size() < kHeaderBytes) return;
  uint8_t* h = f.data();
  const uint32_t n = load_u32(h + hdr::tensor_count);
  const uint64_t doff = load_u64(h + hdr::directory_offset);
  for (uint32_t i = 0; i < n; ++i) {
    uint8_t* e = h + doff + uint64_t(i) * kDirEntryBytes;
    const uint64_t off = load_u64(e + ent::offset), nb = load_u64(e + ent::nbytes);
    if (off <= f.size() && nb <= f.size() - off) store_u32(e + ent::crc, crc32c(h + off, nb));
  }
  reseal_metadata(f);  // directory CRC (entries changed) before the body CRC, which covers the directory
  store_u32(h + hdr::body_crc, crc32c(h + kHeaderBytes, f.size() - kHeaderBytes));
  reseal_header(h);
}

}  // namespace lewam::format::test
