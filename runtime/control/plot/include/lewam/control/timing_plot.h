// The rollout against time as a PNG (lewam_control_plot, linked by the tools; the runtime itself draws nothing):
// one panel per arm (commanded vs measured joints, chunk boundaries as vertical lines, hold / settle / sync-wait
// shaded, the schedule mode as a strip along the top), tick lateness, and inference latency per chunk at its ready
// time (with the async budget). Drawn from a stopped Telemetry's series (TelemetryOptions::keep_series).
#pragma once

#include <string>

#include "lewam/control/telemetry.h"
#include "lewam/status.h"

namespace lewam::control {

// Writes the plot to `path` (PNG). The error names the path and the reason (libpng's, or errno's).
Status write_timing_plot(const Telemetry& telemetry, const std::string& path);

}  // namespace lewam::control
