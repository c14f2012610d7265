// JSON that a safety or data file may not be ambiguous about. nlohmann::json keeps the last of two equal keys
// silently ({"clearance":0.5,"clearance":0.0} reads as 0.0), nests as deep as the input does (and dump() then
// recurses that deep), and an error that echoes a value echoes all of it. parse_json_strict() refuses duplicate keys
// at any depth and nesting deeper than max_depth; json_excerpt() is what an error message may quote of a value.
// Header-only: the caller links nlohmann_json.
#pragma once

#include <cstddef>
#include <string>
#include <string_view>
#include <unordered_set>
#include <vector>

#include <nlohmann/json.hpp>

namespace lewam {

inline constexpr int kJsonMaxDepth = 64;

// At most max_chars of a value's JSON text for an error message ("..., 1048576 chars" when cut); invalid UTF-8 in a
// string shows as U+FFFD instead of throwing.
inline std::string json_excerpt(const nlohmann::json& j, size_t max_chars = 60) {
  using nlohmann::json;
  std::string s;
  if (j.is_string() && j.get_ref<const std::string&>().size() > max_chars) {
    const std::string& v = j.get_ref<const std::string&>();
    s = json(v.substr(0, max_chars)).dump(-1, ' ', false, json::error_handler_t::replace);
    return s + "... (a string of " + std::to_string(v.size()) + " bytes)";
  }
  s = j.dump(-1, ' ', false, json::error_handler_t::replace);
  if (s.size() > max_chars) s = s.substr(0, max_chars) + "... (" + std::to_string(s.size()) + " chars)";
  return s;
}

// Parses text into out. On failure returns false and sets err to the parser's message, "duplicate key \"K\" in object
// PATH (JSON readers disagree on which one wins)" (PATH: (top level) or ["a"]["b"], the keys of the objects around
// it) or "nested deeper than N levels".
inline bool parse_json_strict(std::string_view text, nlohmann::json& out, std::string& err,
                              int max_depth = kJsonMaxDepth) {
  using nlohmann::json;
  struct Refused {};
  std::vector<std::unordered_set<std::string>> open;  // keys of each open object or array (arrays: none)
  std::vector<std::string> path;  // the key each open object or array is the value of ("" for array elements, root)
  std::string pending;            // the last key: the name of a value about to open
  auto cb = [&](int depth, json::parse_event_t ev, json& parsed) -> bool {
    switch (ev) {
      case json::parse_event_t::object_start:
      case json::parse_event_t::array_start:
        if (depth >= max_depth) {
          err = "nested deeper than " + std::to_string(max_depth) + " levels";
          throw Refused{};
        }
        open.emplace_back();
        path.push_back(pending);
        pending.clear();
        break;
      case json::parse_event_t::object_end:
      case json::parse_event_t::array_end:
        if (!open.empty()) open.pop_back();
        if (!path.empty()) path.pop_back();
        pending.clear();
        break;
      case json::parse_event_t::key: {
        std::string k = parsed.get_ref<const std::string&>();
        if (!open.empty() && !open.back().insert(k).second) {
          std::string where;
          for (size_t i = 1; i < path.size(); ++i)
            if (!path[i].empty()) where += "[" + json_excerpt(json(path[i]), 40) + "]";
          err = "duplicate key " + json_excerpt(json(k), 40) + " in object " +
                (where.empty() ? std::string("(top level)") : where) + " (JSON readers disagree on which one wins)";
          throw Refused{};
        }
        pending = std::move(k);
        break;
      }
      case json::parse_event_t::value:
        pending.clear();
        break;
    }
    return true;
  };
  try {
    out = json::parse(text.begin(), text.end(), cb);
  } catch (const Refused&) {
    return false;
  } catch (const std::exception& e) {
    err = e.what();  // quotes the last token read, which can be the whole of a huge string
    if (err.size() > 200) err = err.substr(0, 200) + "...";
    return false;
  }
  return true;
}

}  // namespace lewam
