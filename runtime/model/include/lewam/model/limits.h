// Limits of the model runtime that callers check against (every backend honours them).
#pragma once

namespace lewam::model {

// Largest camera image the preprocessing accepts (its resize tables are sized for this once, at create()).
constexpr int kMaxCameraWidth = 4096;
constexpr int kMaxCameraHeight = 4096;
// Most CPU worker threads (caller included) a policy runs.
constexpr int kMaxThreads = 16;

}  // namespace lewam::model
