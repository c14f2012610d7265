#include "lewam/geometry/geometry_config.h"

// GCC 12 -O3 reports a false -Wrestrict inside std::string concatenation (GCC bug 105329).
#if defined(__GNUC__) && !defined(__clang__) && __GNUC__ == 12
#pragma GCC diagnostic ignored "-Wrestrict"
#endif

#include <cmath>

#include <nlohmann/json.hpp>

#include "lewam/cli.h"
#include "lewam/regular_file.h"
#include "lewam/strict_json.h"

namespace lewam::geometry {

namespace {

using json = nlohmann::json;

struct Bad {
  std::string msg;
};

double number(const json& j, const std::string& field) {
  if (!j.is_number()) throw Bad{field + ": expected a number, got " + json_excerpt(j)};
  const double v = j.get<double>();
  if (!std::isfinite(v)) throw Bad{field + ": expected a finite number"};
  return v;
}

template <size_t N>
std::array<double, N> numbers(const json& j, const std::string& field) {
  if (!j.is_array()) throw Bad{field + ": expected an array of " + std::to_string(N) + " numbers, got " + json_excerpt(j)};
  if (j.size() != N) {
    throw Bad{field + ": expected " + std::to_string(N) + " numbers, got " + std::to_string(j.size())};
  }
  std::array<double, N> out{};
  for (size_t i = 0; i < N; ++i) out[i] = number(j[i], field + "[" + std::to_string(i) + "]");
  return out;
}

Box box_from(const std::array<double, 6>& v) {
  Box b;
  b.lo = {v[0], v[2], v[4]};
  b.hi = {v[1], v[3], v[5]};
  return b;
}

void check_keys(const json& j, const std::string& field, std::initializer_list<const char*> keys) {
  if (!j.is_object()) throw Bad{field + ": expected an object, got " + json_excerpt(j)};
  for (auto it = j.begin(); it != j.end(); ++it) {
    bool known = false;
    for (const char* k : keys) known = known || it.key() == k;
    if (!known) {
      std::string list;
      for (const char* k : keys) list += std::string(list.empty() ? "" : ", ") + k;
      throw Bad{(field.empty() ? "" : field + ".") + (it.key().size() > 40 ? it.key().substr(0, 40) + "..." : it.key()) + ": unknown key (expected one of " + list + ")"};
    }
  }
}

Pose pose_from(const json& j, const std::string& field, Pose p) {
  check_keys(j, field, {"xyz", "rpy"});
  if (j.contains("xyz")) {
    const auto v = numbers<3>(j["xyz"], field + ".xyz");
    p.xyz = {v[0], v[1], v[2]};
  }
  if (j.contains("rpy")) {
    const auto v = numbers<3>(j["rpy"], field + ".rpy");
    p.rpy = {v[0], v[1], v[2]};
  }
  return p;
}

}  // namespace

Result<GeometryConfig> parse_geometry_config(std::string_view text, const GeometryConfig& base,
                                             const std::string& origin) {
  json j;
  if (std::string err; !parse_json_strict(text, j, err)) return Status::error(origin + ": not valid JSON: " + err);
  GeometryConfig c = base;
  try {
    check_keys(j, "", {"workspace", "left_workspace", "right_workspace", "table_height", "table_margin", "clearance",
                       "tool_length", "link_radii", "left_base", "right_base", "max_consecutive_rejections"});
    if (j.contains("workspace")) c.workspace[0] = c.workspace[1] = box_from(numbers<6>(j["workspace"], "workspace"));
    if (j.contains("left_workspace")) c.workspace[0] = box_from(numbers<6>(j["left_workspace"], "left_workspace"));
    if (j.contains("right_workspace")) c.workspace[1] = box_from(numbers<6>(j["right_workspace"], "right_workspace"));
    if (j.contains("table_height")) c.table_height = number(j["table_height"], "table_height");
    if (j.contains("table_margin")) c.table_margin = number(j["table_margin"], "table_margin");
    if (j.contains("clearance")) c.clearance = number(j["clearance"], "clearance");
    if (j.contains("tool_length")) c.tool_length = number(j["tool_length"], "tool_length");
    if (j.contains("link_radii")) {
      const json& r = j["link_radii"];
      check_keys(r, "link_radii", {"base", "upper_arm", "forearm", "wrist", "tool"});
      for (int l = 0; l < kNumLinks; ++l) {
        if (r.contains(link_name(l))) {
          c.radius[static_cast<size_t>(l)] = number(r[link_name(l)], std::string("link_radii.") + link_name(l));
        }
      }
    }
    if (j.contains("left_base")) c.base[0] = pose_from(j["left_base"], "left_base", c.base[0]);
    if (j.contains("right_base")) c.base[1] = pose_from(j["right_base"], "right_base", c.base[1]);
    if (j.contains("max_consecutive_rejections")) {
      const json& m = j["max_consecutive_rejections"];
      if (!m.is_number_integer()) throw Bad{"max_consecutive_rejections: expected an integer, got " + json_excerpt(m)};
      const long long v = m.get<long long>();
      if (v < 1 || v > 1'000'000) throw Bad{"max_consecutive_rejections: expected an integer in [1, 1000000]"};
      c.max_consecutive_rejections = static_cast<int>(v);
    }
  } catch (const Bad& b) {
    return Status::error(origin + ": " + b.msg);
  } catch (const json::exception& e) {
    return Status::error(origin + ": " + e.what());
  }
  if (std::string err = c.validate(); !err.empty()) return Status::error(origin + ": " + err);
  return c;
}

Result<GeometryConfig> load_geometry_config(const std::string& path, const GeometryConfig& base) {
  std::string text, why;  // a FIFO must not hang the start-up; a safety config is a few hundred bytes
  if (!read_small_regular_file(path, 1 << 20, text, why)) return Status::error("safety config " + path + ": " + why);
  return parse_geometry_config(text, base, "safety config " + path);
}

Result<Box> parse_workspace(std::string_view flag, std::string_view text) {
  std::array<double, 6> v{};
  std::string err;
  if (!cli::parse_doubles(flag, text, v.data(), v.size(), -100.0, 100.0, err)) return Status::error(err);
  Box b = box_from(v);
  static const char* axis[3] = {"x", "y", "z"};
  for (int k = 0; k < 3; ++k) {
    if (!(b.lo[k] < b.hi[k])) {
      return Status::error(std::string(flag) + ": inverted or empty " + axis[k] + " range (expected " + axis[k] +
                           "min < " + axis[k] + "max), got '" + std::string(text) + "'");
    }
  }
  return b;
}

std::string to_json(const GeometryConfig& c) {
  auto box = [](const Box& b) { return json::array({b.lo.x(), b.hi.x(), b.lo.y(), b.hi.y(), b.lo.z(), b.hi.z()}); };
  auto pose = [](const Pose& p) {
    return json{{"xyz", {p.xyz.x(), p.xyz.y(), p.xyz.z()}}, {"rpy", {p.rpy.x(), p.rpy.y(), p.rpy.z()}}};
  };
  json r = json::object();
  for (int l = 0; l < kNumLinks; ++l) r[link_name(l)] = c.radius[static_cast<size_t>(l)];
  json j{{"left_workspace", box(c.workspace[0])}, {"right_workspace", box(c.workspace[1])},
         {"table_height", c.table_height}, {"table_margin", c.table_margin}, {"clearance", c.clearance},
         {"tool_length", c.tool_length}, {"link_radii", r}, {"left_base", pose(c.base[0])},
         {"right_base", pose(c.base[1])}, {"max_consecutive_rejections", c.max_consecutive_rejections}};
  return j.dump(2);
}

}  // namespace lewam::geometry
