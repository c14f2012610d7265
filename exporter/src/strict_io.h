// Internal to the exporter: reading checkpoint files without trusting their type or their JSON, through the
// runtime's own readers (lewam/regular_file.h, lewam/strict_json.h).
//  - open_regular(): O_NONBLOCK + fstat before any read, so a FIFO (which blocks an open() until a writer comes) or
//    a device is refused at once and a directory is called one.
//  - parse_json_strict(): nlohmann::json keeps the LAST of two equal keys silently; in a safetensors header that
//    exports one tensor's bytes under another's name. Any duplicate key, at any depth, is an error.
#pragma once

#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <string_view>

#include "lewam/regular_file.h"
#include "lewam/strict_json.h"

namespace lewam::exporter::detail {

// Opens path read-only after checking it is a regular file (lewam::open_regular_file). Returns the fd (>= 0) and its
// size, or -1 with err set to "is a directory, expected a regular file" / "is a FIFO, ..." / "cannot open: ...".
inline int open_regular(const std::string& path, uint64_t& size, std::string& err) {
  return open_regular_file(path, size, err);
}

// Reads a whole regular file of at most max_bytes (a config: 256 MB).
inline bool read_regular_file(const std::string& path, std::string& out, std::string& err,
                              uint64_t max_bytes = uint64_t(256) << 20) {
  return read_small_regular_file(path, max_bytes, out, err);
}

// JSON parse that refuses duplicate object keys at any depth (lewam::parse_json_strict, which names the object).
inline bool parse_json_strict(const char* begin, const char* end, nlohmann::json& out, std::string& err) {
  return lewam::parse_json_strict(std::string_view(begin, static_cast<size_t>(end - begin)), out, err);
}

}  // namespace lewam::exporter::detail
