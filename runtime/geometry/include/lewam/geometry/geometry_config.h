// The safety-geometry config file (lewam-run --safety FILE.json) and the --workspace override. Start-up only
// (allocates, throws nothing): every error names the field. Schema and defaults: docs/hal.md §7.2.
//
// {
//   "workspace": [XMIN, XMAX, YMIN, YMAX, ZMIN, ZMAX],        both arms, each in its own base frame (m)
//   "left_workspace": [...], "right_workspace": [...],       per-arm (override "workspace")
//   "table_height": 0.0, "table_margin": 0.0,                world z of the table surface, extra margin (m)
//   "clearance": 0.05,                                       min left-right capsule surface distance (m)
//   "tool_length": 0.13,                                     flange -> finger tips (m)
//   "link_radii": {"base": .., "upper_arm": .., "forearm": .., "wrist": .., "tool": ..},   (m)
//   "left_base":  {"xyz": [x, y, z], "rpy": [roll, pitch, yaw]},   world pose of the base frame (m, rad)
//   "right_base": {"xyz": [...], "rpy": [...]},
//   "max_consecutive_rejections": 15
// }
// Every key is optional (missing: the default); unknown keys, wrong types, wrong array lengths, NaN/Inf and
// inconsistent values (inverted box, negative radius) are errors.
#pragma once

#include <string>
#include <string_view>

#include "lewam/geometry/arm_geometry.h"
#include "lewam/status.h"

namespace lewam::geometry {

// Parses JSON text on top of `base` (the defaults). `origin` prefixes error messages (e.g. the file name).
Result<GeometryConfig> parse_geometry_config(std::string_view json_text, const GeometryConfig& base = {},
                                             const std::string& origin = "safety config");
Result<GeometryConfig> load_geometry_config(const std::string& path, const GeometryConfig& base = {});

// "XMIN,XMAX,YMIN,YMAX,ZMIN,ZMAX" (metres, strict numbers) -> a box. Errors name `flag`.
Result<Box> parse_workspace(std::string_view flag, std::string_view text);

// The effective config as JSON (for docs and `lewam-run --print-safety`).
std::string to_json(const GeometryConfig& c);

}  // namespace lewam::geometry
