// The rollout against time as a PNG (lewam_control_plot, linked by the tools; the runtime itself draws nothing):
// one panel per arm (commanded vs measured joints, chunk boundaries as vertical lines, hold / settle / sync-wait
// shaded, the schedule mode as a strip along the top), tick lateness, and inference latency per chunk at its ready
// time (with the async budget), and the world-model surprise per scored chunk (with the monitor's threshold) when
// the rollout has any. Drawn from a stopped Telemetry's series (TelemetryOptions::keep_series).
#pragma once

#include <string>

#include "lewam/control/recorder.h"
#include "lewam/control/telemetry.h"
#include "lewam/format/model_config.h"
#include "lewam/status.h"

namespace lewam::control {

// Writes the plot to `path` (PNG). The error names the path and the reason (libpng's, or errno's).
Status write_timing_plot(const Telemetry& telemetry, const std::string& path);

// The per-patch surprise map of a record (RecordData::patch_map) over the policy's camera canvas: the head frame on
// top (canvas.head_w × canvas.head_h), the left and right wrist frames below, the map stretched over the whole
// canvas (the encoder's patch grid covers it) as a colour overlay with the patch grid. The error names the path.
Status write_monitor_map(const RecordData& record, const CanvasConfig& canvas, const std::string& path);

}  // namespace lewam::control
