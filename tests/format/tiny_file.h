// Test helpers: a tiny valid config, a valid .lwm written through WeightFileWriter with seeded contents, and byte-level
// patching of files (directory entries, header fields) with checksums re-sealed so a specific check is exercised.
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "lewam/format/file_layout.h"
#include "lewam/format/weight_file.h"

namespace lewam::format::test {

ModelConfig tiny_config(WeightDtype dtype = WeightDtype::f32);

// Writes every tensor of expected_tensors(cfg) with seeded bytes (and the task names, if any; the optional
// world-model group only when asked); returns the stored bytes per tensor name.
std::map<std::string, std::vector<uint8_t>> write_tiny_file(const std::string& path, const ModelConfig& cfg,
                                                            uint64_t seed = 1,
                                                            const std::vector<std::string>& task_names = {},
                                                            bool world_model = false);

std::string temp_path(const std::string& stem);
std::vector<uint8_t> read_bytes(const std::string& path);
void write_bytes(const std::string& path, const std::vector<uint8_t>& b);

// Offset of directory entry i inside the file bytes.
size_t entry_offset(const std::vector<uint8_t>& f, uint32_t i);
// Index of the directory entry with this name (aborts the test if absent).
uint32_t entry_index(const std::vector<uint8_t>& f, const std::string& name);
// Recompute config, directory and header CRCs (not the body or tensor CRCs).
void reseal_metadata(std::vector<uint8_t>& f);
// Recompute every checksum (tensor CRCs, directory, config, body, header): a file whose tensor bytes were patched
// looks intact, so only the semantic checks can catch the patch.
void reseal_all(std::vector<uint8_t>& f);

}  // namespace lewam::format::test
