#include "lewam/control/monitor.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>

#include <nlohmann/json.hpp>

#include "lewam/control/recorder.h"
#include "lewam/control/telemetry.h"
#include "lewam/regular_file.h"
#include "lewam/strict_json.h"

namespace lewam::control {

const char* to_string(MonitorMode m) noexcept {
  switch (m) {
    case MonitorMode::off: return "off";
    case MonitorMode::log: return "log";
    case MonitorMode::hold: return "hold";
    case MonitorMode::stop: return "stop";
  }
  return "unknown";
}

bool parse_monitor_mode(std::string_view text, MonitorMode& out) noexcept {
  for (MonitorMode m : {MonitorMode::off, MonitorMode::log, MonitorMode::hold, MonitorMode::stop}) {
    if (text == to_string(m)) {
      out = m;
      return true;
    }
  }
  return false;
}

OffsetChoice choose_offset(const OffsetInputs& in) noexcept {
  OffsetChoice c;
  const int64_t P = in.period_ns > 0 ? in.period_ns : 1;
  const int64_t e = static_cast<int64_t>(std::max(in.execute_steps, 0)) * P;
  if (in.sync) {
    c.expected_offset_ns = std::max<int64_t>(e + in.settle_ns, 0);
  } else {
    const int64_t earliest = std::max(in.t_obs_ns + e - P / 2 - in.lead_ns, in.t_ready_ns);
    int64_t t_request = earliest;
    if (in.t_grid_ns > 0) {
      const int64_t d = earliest - in.t_grid_ns;
      const int64_t n = d >= 0 ? (d + P - 1) / P : -((-d) / P);  // ceil(d / P)
      t_request = in.t_grid_ns + n * P;
    }
    c.expected_offset_ns = std::max<int64_t>(t_request - std::max<int64_t>(in.obs_age_ns, 0) - in.t_obs_ns, 0);
  }
  const int64_t k = (2 * c.expected_offset_ns + P) / (2 * P);  // round half up (the offset is >= 0 here)
  c.k = static_cast<int>(std::clamp<int64_t>(k, 1, std::max(in.horizon, 1)));
  return c;
}

int candidate_offsets(int k, int horizon, int n, int* out) noexcept {
  const int h = std::max(horizon, 1);
  n = std::clamp(n, 1, kMaxMonitorCandidates);
  int m = 0;
  for (int step = 0; m < n && step <= 2 * h; ++step) {
    const int d = (step + 1) / 2;                      // 0, 1, 1, 2, 2, ...
    const int c = std::clamp(step % 2 == 1 ? k + d : k - d, 1, h);
    if (std::find(out, out + m, c) == out + m) out[m++] = c;
  }
  return m;
}

int nearest_candidate(const int* ks, int n, int64_t actual_offset_ns, int64_t period_ns) noexcept {
  int best = -1;
  int64_t best_d = 0;
  for (int i = 0; i < n; ++i) {
    int64_t d = actual_offset_ns - static_cast<int64_t>(ks[i]) * period_ns;
    if (d < 0) d = -d;
    if (best < 0 || d < best_d) {
      best = i;
      best_d = d;
    }
  }
  return best;
}

double surprise_score(const float* predicted, const float* observed, int patches, int dim, float* patch_map) noexcept {
  if (!predicted || !observed || patches <= 0 || dim <= 0) return std::numeric_limits<double>::quiet_NaN();
  double total = 0;
  for (int p = 0; p < patches; ++p) {
    const float* a = predicted + static_cast<size_t>(p) * static_cast<size_t>(dim);
    const float* b = observed + static_cast<size_t>(p) * static_cast<size_t>(dim);
    double s = 0;
    for (int c = 0; c < dim; ++c) s += std::fabs(static_cast<double>(a[c]) - static_cast<double>(b[c]));
    const double m = s / dim;
    if (patch_map) patch_map[p] = static_cast<float>(m);
    total += m;
  }
  const double score = total / patches;
  return std::isfinite(score) ? score : std::numeric_limits<double>::quiet_NaN();
}

Result<ConformalThreshold> conformal_threshold(std::vector<double> scores, double alpha) {
  if (!(alpha > 0 && alpha < 1)) return Status::error("monitor calibration: alpha must lie in (0, 1)");
  for (double s : scores) {
    if (!std::isfinite(s)) return Status::error("monitor calibration: a calibration score is not finite");
  }
  const size_t n = scores.size();
  const double r = std::ceil(static_cast<double>(n + 1) * (1.0 - alpha) - 1e-9);
  if (n == 0 || r > static_cast<double>(n)) {
    // The smallest n with ceil((n+1)(1-alpha)) <= n.
    size_t need = 1;
    while (std::ceil(static_cast<double>(need + 1) * (1.0 - alpha) - 1e-9) > static_cast<double>(need)) ++need;
    char a[32];
    std::snprintf(a, sizeof(a), "%g", alpha);
    return Status::error("monitor calibration: alpha " + std::string(a) + " needs at least " + std::to_string(need) +
                         " calibration rollouts, got " + std::to_string(n) +
                         " (the ceil((n+1)(1-alpha))-th smallest score must exist)");
  }
  std::sort(scores.begin(), scores.end());
  ConformalThreshold t;
  t.n = n;
  t.rank = static_cast<size_t>(std::max(r, 1.0));
  t.threshold = scores[t.rank - 1];
  return t;
}

namespace {

std::string hex8(uint32_t v) {
  char b[16];
  std::snprintf(b, sizeof(b), "%08x", v);
  return b;
}

uint32_t parse_hex8(const nlohmann::json& w, const char* key) {
  const auto it = w.find(key);
  if (it == w.end()) throw std::runtime_error(std::string("weights.") + key + ": missing (the weights' checksum)");
  if (!it->is_string()) throw std::runtime_error(std::string("weights.") + key + ": expected 8 hex digits");
  const std::string& s = it->get_ref<const std::string&>();
  char* end = nullptr;
  const unsigned long x = std::strtoul(s.c_str(), &end, 16);
  if (s.size() != 8 || end != s.c_str() + 8) throw std::runtime_error(std::string("weights.") + key + ": not 8 hex digits");
  return static_cast<uint32_t>(x);
}

uint64_t parse_count(const nlohmann::json& j, const char* key) {
  const auto it = j.find(key);
  if (it == j.end()) throw std::runtime_error(std::string(key) + ": missing");
  if (!it->is_number_unsigned()) throw std::runtime_error(std::string(key) + ": expected a non-negative integer");
  return it->get<uint64_t>();
}

double parse_number(const nlohmann::json& j, const char* key) {
  const auto it = j.find(key);
  if (it == j.end()) throw std::runtime_error(std::string(key) + ": missing");
  if (!it->is_number()) throw std::runtime_error(std::string(key) + ": expected a number, got " + json_excerpt(*it));
  return it->get<double>();
}

}  // namespace

Status write_monitor_threshold(const std::string& path, const MonitorThreshold& t) {
  if (!std::isfinite(t.threshold) || t.threshold < 0) return Status::error(path + ": the threshold must be finite and >= 0");
  nlohmann::json j;
  j["format"] = "lewam-monitor-threshold";
  j["version"] = 1;
  j["threshold"] = t.threshold;
  j["alpha"] = t.alpha;
  j["calibration_rollouts"] = t.calibration_rollouts;
  j["rank"] = t.rank;
  j["score"] = "surprise_l1_rollout_max";
  j["weights"] = {{"bytes", t.weights_bytes},
                  {"body_crc32c", hex8(t.weights_body_crc32c)},
                  {"header_crc32c", hex8(t.weights_header_crc32c)}};
  const std::string text = j.dump(2) + "\n";
  return write_file(path, text.data(), text.size());
}

Result<MonitorThreshold> read_monitor_threshold(const std::string& path) {
  std::string text, why;
  if (!read_small_regular_file(path, 1 << 16, text, why)) return Status::error(path + ": " + why);
  nlohmann::json j;
  if (std::string err; !parse_json_strict(text, j, err)) return Status::error(path + ": not valid JSON: " + err);
  MonitorThreshold t;
  try {
    if (!j.is_object()) throw std::runtime_error("expected a JSON object");
    const auto f = j.find("format");
    if (f == j.end() || !f->is_string() || f->get<std::string>() != "lewam-monitor-threshold")
      throw std::runtime_error("format is not lewam-monitor-threshold");
    if (parse_count(j, "version") != 1) throw std::runtime_error("version " + json_excerpt(j["version"]) + " (this build reads 1)");
    const auto s = j.find("score");
    if (s == j.end() || !s->is_string() || s->get<std::string>() != "surprise_l1_rollout_max")
      throw std::runtime_error("score: not surprise_l1_rollout_max (another score's threshold is meaningless here)");
    t.threshold = parse_number(j, "threshold");
    if (!std::isfinite(t.threshold) || t.threshold < 0) throw std::runtime_error("threshold: must be finite and >= 0");
    t.alpha = parse_number(j, "alpha");
    if (!(t.alpha > 0 && t.alpha < 1)) throw std::runtime_error("alpha: must lie in (0, 1)");
    t.calibration_rollouts = parse_count(j, "calibration_rollouts");
    t.rank = parse_count(j, "rank");
    const auto w = j.find("weights");
    if (w == j.end()) throw std::runtime_error("weights: missing (the checksum of the weight file it was calibrated with)");
    if (!w->is_object()) throw std::runtime_error("weights: expected an object");
    t.weights_bytes = parse_count(*w, "bytes");
    t.weights_body_crc32c = parse_hex8(*w, "body_crc32c");
    t.weights_header_crc32c = parse_hex8(*w, "header_crc32c");
  } catch (const std::exception& e) {
    return Status::error(path + ": " + e.what());
  }
  return t;
}

Status check_threshold_weights(const MonitorThreshold& t, const std::string& weights_path) {
  Manifest m;
  if (Status s = read_weights_identity(weights_path, m); !s) return s;
  if (m.weights_bytes != t.weights_bytes || m.weights_body_crc32c != t.weights_body_crc32c ||
      m.weights_header_crc32c != t.weights_header_crc32c) {
    return Status::error("monitor threshold: calibrated with another weight file (" + std::to_string(t.weights_bytes) +
                         " bytes, body CRC32C " + hex8(t.weights_body_crc32c) + "), not " + weights_path + " (" +
                         std::to_string(m.weights_bytes) + " bytes, body CRC32C " + hex8(m.weights_body_crc32c) +
                         "): calibrate again with these weights");
  }
  return Status::ok();
}

namespace {

// One recording's largest comparable score (and how many there were), every record verified.
Status rollout_max_score(const std::string& dir, const Manifest& m, double& max_score, size_t& comparable) {
  auto names = list_records(dir);
  if (!names) return names.status();
  std::vector<RecordData> records;
  for (const std::string& n : *names) {
    auto r = read_record(n);
    if (!r) return r.status();
    records.push_back(std::move(r.value()));
  }
  std::string notes;
  if (Status s = check_recording(m, records, false, notes); !s) return s;
  max_score = -1;
  comparable = 0;
  for (const RecordData& r : records) {
    if (!r.scored || !r.comparable) continue;
    ++comparable;
    max_score = std::max(max_score, static_cast<double>(r.surprise));
  }
  if (comparable == 0) {
    return Status::error(dir + ": no comparable world-model score in its " + std::to_string(records.size()) +
                         " records (recorded without the monitor, with a file without the world-model head, or "
                         "before record version 3)");
  }
  return Status::ok();
}

}  // namespace

Result<Calibration> calibrate_from_recordings(const std::vector<std::string>& dirs, double alpha) {
  if (dirs.empty()) return Status::error("monitor calibration: no recording named");
  Calibration c;
  for (size_t i = 0; i < dirs.size(); ++i) {
    auto m = read_manifest(dirs[i]);
    if (!m) return m.status();
    if (i == 0) {
      c.threshold.weights_bytes = m->weights_bytes;
      c.threshold.weights_body_crc32c = m->weights_body_crc32c;
      c.threshold.weights_header_crc32c = m->weights_header_crc32c;
    } else if (m->weights_bytes != c.threshold.weights_bytes ||
               m->weights_body_crc32c != c.threshold.weights_body_crc32c ||
               m->weights_header_crc32c != c.threshold.weights_header_crc32c) {
      return Status::error(dirs[i] + ": recorded with another weight file (" + m->weights_path + ", body CRC32C " +
                           hex8(m->weights_body_crc32c) + ") than " + dirs[0] + " (body CRC32C " +
                           hex8(c.threshold.weights_body_crc32c) + "): one calibration is for one weight file");
    }
    double score = 0;
    size_t n = 0;
    if (Status s = rollout_max_score(dirs[i], *m, score, n); !s) return s;
    c.rollout_scores.push_back(score);
    c.comparable.push_back(n);
  }
  auto t = conformal_threshold(c.rollout_scores, alpha);
  if (!t) return t.status();
  c.threshold.threshold = t->threshold;
  c.threshold.alpha = alpha;
  c.threshold.calibration_rollouts = t->n;
  c.threshold.rank = t->rank;
  return c;
}

}  // namespace lewam::control
