// The world-model monitor (docs/deployment.md §World-model monitor): after each chunk is published the inference
// worker asks the policy's future head for the features of the frame the next inference will encode; when that
// inference has run, its own encoder output is the target, and the distance between the two is the chunk's surprise.
// Pure functions here (offset choice, score, split-conformal threshold, the threshold file); the worker, the loop
// and the tools call them.
//
// Score: upstream trains the future head on targets made exactly like observed_features() (final-layer I-JEPA
// features through a LayerNorm without affine parameters); its repository ships no training loop. Of the JEPA
// family's losses on such targets (I-JEPA: squared distance; V-JEPA and its action-conditioned world model: L1,
// averaged over patches and channels) the monitor uses L1, the action-conditioned one: per patch the mean absolute
// difference over the encoder channels, then the mean over the patches (docs/deployment.md §World-model monitor).
// A trained head has made that number small on its training distribution, so a large one says the scene did not
// evolve as the model expected under the executed actions; with random weights it says nothing.
#pragma once

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "lewam/status.h"

namespace lewam::control {

// off: no future pass; log: scores in the telemetry and recorder, over-threshold chunks are events; hold: also the
// arms hold (latched) at the first over-threshold score; stop: also the rollout stops (the stop sequence).
enum class MonitorMode : uint8_t { off = 0, log = 1, hold = 2, stop = 3 };
const char* to_string(MonitorMode m) noexcept;
bool parse_monitor_mode(std::string_view text, MonitorMode& out) noexcept;

constexpr int kMonitorGrid = 16;                               // patches per side of the I-JEPA grid
constexpr int kMonitorPatches = kMonitorGrid * kMonitorGrid;   // the per-patch map's cells

// What the worker knows when it chooses k for a chunk it has just published.
struct OffsetInputs {
  bool sync = false;            // the chunk answers a sync request: it executes from action 0 at its arrival
  int64_t period_ns = 33'333'333;
  int execute_steps = 0;        // E
  int horizon = 0;              // k is clamped to [1, horizon]
  int64_t t_obs_ns = 0;         // async: action 0's time (the chunk's observation)
  int64_t t_ready_ns = 0;       // async: when the chunk was published
  int64_t lead_ns = 0;          // async: the loop's request lead (p90 latency + lead margin)
  int64_t t_grid_ns = 0;        // async: a time on the loop's tick grid (the request's; 0: requests at any time)
  int64_t obs_age_ns = 0;       // async: how old the observation is when a request is handled (the last one's)
  int64_t settle_ns = 0;        // sync: from the end of the E actions to the next observation, both on the cameras'
                                // frame grid (the frame at the arrival tick + E·P .. the next observation)
};

struct OffsetChoice {
  int k = 1;                    // action rows after action 0 (1..horizon)
  int64_t expected_offset_ns = 0;  // when the next observation is expected, from action 0's time (before rounding)
};

// async: the loop asks again at the first tick at which the chunk's end (t_obs + E·P − P/2) is within the lead,
// and not before the tick that sees this chunk: request ≈ the first grid tick >= max(t_obs + E·P − P/2 − lead,
// t_ready); the observation is the newest camera triplet then, obs_age_ns older.
// sync: the chunk's E actions run from its arrival, then the arms hold: offset = E·P + settle_ns (at least 0).
// k = the offset in periods, rounded, clamped to [1, horizon].
OffsetChoice choose_offset(const OffsetInputs& in) noexcept;

// The next observation is scored against a prediction only when its actual offset from action 0 is within half a
// period of k·P (otherwise the prediction was for another frame than the one encoded).
inline bool offset_comparable(int k, int64_t actual_offset_ns, int64_t period_ns) noexcept {
  const int64_t d = actual_offset_ns - static_cast<int64_t>(k) * period_ns;
  return (d < 0 ? -d : d) <= period_ns / 2;
}

// sync: the settle after a chunk's E actions varies from chunk to chunk by a tick or more (how far the arms lag their
// last target), so one k would miss the frame the next inference encodes. While the arms execute, the worker is idle
// for E·P, and it predicts up to n offsets around the expected k, in the order k, k+1, k−1, k+2, k−2, … (clamped to
// [1, horizon], no repeats); the score takes the one nearest to the actual offset. Returns how many were written
// to out (1..n; at most kMaxMonitorCandidates).
constexpr int kMaxMonitorCandidates = 5;
int candidate_offsets(int k, int horizon, int n, int* out) noexcept;
// The index of the candidate whose k·P is nearest to the actual offset (the first of a tie); -1 for n <= 0.
int nearest_candidate(const int* ks, int n, int64_t actual_offset_ns, int64_t period_ns) noexcept;

// Mean over patches of the per-patch mean |predicted − observed| over dim channels ([patches][dim], row-major).
// patch_map (null: not written) gets the per-patch values. A non-finite input gives NaN (never a threshold crossing
// that means nothing: the worker counts it as not scored).
double surprise_score(const float* predicted, const float* observed, int patches, int dim, float* patch_map) noexcept;

// Split conformal threshold from n calibration scores (one per rollout: its largest comparable chunk score):
// the ⌈(n+1)(1−α)⌉-th smallest. A new good rollout's score exceeds it with probability at most α when the
// calibration rollouts and the new one are exchangeable. Errors: α outside (0, 1), a non-finite score, or too few
// scores for α (⌈(n+1)(1−α)⌉ > n, i.e. n < 1/α − 1; the message says how many are needed).
struct ConformalThreshold {
  double threshold = 0;
  size_t n = 0;
  size_t rank = 0;  // 1-based rank of the threshold among the sorted scores
};
Result<ConformalThreshold> conformal_threshold(std::vector<double> scores, double alpha);

// The threshold file (JSON, written by lewam-replay --calibrate, read by lewam-run --monitor-threshold):
//   {"format": "lewam-monitor-threshold", "version": 1, "threshold": T, "alpha": A, "calibration_rollouts": n,
//    "rank": r, "score": "surprise_l1_rollout_max",
//    "weights": {"bytes": B, "body_crc32c": "xxxxxxxx", "header_crc32c": "xxxxxxxx"}}
// The weights identify the file the scores came from: loading the threshold with another weight file is refused.
struct MonitorThreshold {
  double threshold = 0;
  double alpha = 0;
  uint64_t calibration_rollouts = 0, rank = 0;
  uint64_t weights_bytes = 0;
  uint32_t weights_body_crc32c = 0, weights_header_crc32c = 0;
};
Status write_monitor_threshold(const std::string& path, const MonitorThreshold& t);
// Strict: duplicate keys, a missing or malformed field (the weights' checksums included), a non-finite or negative
// threshold are refused with the file's name and the field.
Result<MonitorThreshold> read_monitor_threshold(const std::string& path);
// Refuses a threshold calibrated with other weights (size and both CRCs of the .lwm header must match).
Status check_threshold_weights(const MonitorThreshold& t, const std::string& weights_path);

// Calibration from flight recordings of good rollouts (lewam-replay --calibrate). Each directory is one rollout:
// its manifest and every record are read and checked whole (check_recording), and its score is the largest
// comparable surprise among its records. The threshold is conformal over those per-rollout maxima, so n is the
// number of rollouts: the guarantee is then about whole rollouts (a good rollout raises a false alarm somewhere with
// probability <= alpha), which is what a stop or hold acts on; per-chunk scores of one rollout are neither
// exchangeable with each other nor is their per-chunk rate the quantity an operator cares about. Refused: a
// recording of other weights than the first one, a recording without a comparable score (recorded without the
// monitor or before record version 3), too few rollouts for alpha.
struct Calibration {
  MonitorThreshold threshold;
  std::vector<double> rollout_scores;  // per directory, in the order given
  std::vector<size_t> comparable;      // comparable scores per directory
};
Result<Calibration> calibrate_from_recordings(const std::vector<std::string>& dirs, double alpha);

}  // namespace lewam::control
