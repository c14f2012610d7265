#include <algorithm>
#include <cmath>
#include <cstdio>
#include <vector>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "lewam/control/timing_plot.h"

namespace lewam::control {

namespace {

// One recorded RGB frame as a BGR Mat of size w × h (OpenCV's area resize, like a camera preview).
cv::Mat frame_bgr(const RecordData& r, int i, int w, int h) {
  const ImageView v = r.view(i);
  cv::Mat rgb(v.height, v.width, CV_8UC3, const_cast<uint8_t*>(v.data), static_cast<size_t>(v.stride_bytes));
  cv::Mat bgr, out;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  cv::resize(bgr, out, cv::Size(w, h), 0, 0, cv::INTER_AREA);
  return out;
}

}  // namespace

Status write_monitor_map(const RecordData& r, const CanvasConfig& c, const std::string& path) {
  if (!r.scored || r.map_h <= 0 || r.map_w <= 0 ||
      r.patch_map.size() != static_cast<size_t>(r.map_h) * static_cast<size_t>(r.map_w)) {
    return Status::error(path + ": the record has no per-patch surprise map");
  }
  const int W = static_cast<int>(c.canvas_w), H = static_cast<int>(c.canvas_h);
  const int hw = static_cast<int>(c.head_w), hh = static_cast<int>(c.head_h);
  const int ww = static_cast<int>(c.wrist_w), wh = static_cast<int>(c.wrist_h);
  if (W <= 0 || H <= 0 || hh + wh > H || hw > W || 2 * ww > W) return Status::error(path + ": inconsistent canvas layout");
  std::vector<uchar> png;
  try {
    cv::Mat canvas(H, W, CV_8UC3, cv::Scalar(0, 0, 0));
    frame_bgr(r, 0, hw, hh).copyTo(canvas(cv::Rect(0, 0, hw, hh)));
    frame_bgr(r, 1, ww, wh).copyTo(canvas(cv::Rect(0, hh, ww, wh)));
    frame_bgr(r, 2, ww, wh).copyTo(canvas(cv::Rect(ww, hh, ww, wh)));
    // The map scaled to 0..255 by its own maximum (the title gives the numbers), one cell per patch.
    float mx = 0;
    for (float v : r.patch_map) mx = std::max(mx, std::isfinite(v) ? v : 0.0f);
    cv::Mat cells(r.map_h, r.map_w, CV_8UC1);
    for (int y = 0; y < r.map_h; ++y) {
      for (int x = 0; x < r.map_w; ++x) {
        const float v = r.patch_map[static_cast<size_t>(y * r.map_w + x)];
        cells.at<uchar>(y, x) = static_cast<uchar>(mx > 0 && std::isfinite(v) ? std::lround(255.0f * v / mx) : 0);
      }
    }
    cv::Mat big, colour, blend;
    cv::resize(cells, big, cv::Size(W, H), 0, 0, cv::INTER_NEAREST);
    cv::applyColorMap(big, colour, cv::COLORMAP_JET);
    cv::addWeighted(canvas, 0.55, colour, 0.45, 0.0, blend);
    for (int x = 1; x < r.map_w; ++x) {
      const int px = x * W / r.map_w;
      cv::line(blend, cv::Point(px, 0), cv::Point(px, H - 1), cv::Scalar(255, 255, 255), 1);
    }
    for (int y = 1; y < r.map_h; ++y) {
      const int py = y * H / r.map_h;
      cv::line(blend, cv::Point(0, py), cv::Point(W - 1, py), cv::Scalar(255, 255, 255), 1);
    }
    // Title strip above the canvas: request, surprise, k, and the colour scale's top.
    cv::Mat out(H + 40, W, CV_8UC3, cv::Scalar(255, 255, 255));
    blend.copyTo(out(cv::Rect(0, 40, W, H)));
    char line[160];
    std::snprintf(line, sizeof(line), "request %u: surprise %.4g (k %d%s)", r.request, static_cast<double>(r.surprise),
                  r.monitor_k, r.comparable ? "" : ", not comparable");
    cv::putText(out, line, cv::Point(4, 16), cv::FONT_HERSHEY_SIMPLEX, 0.42, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
    std::snprintf(line, sizeof(line), "patch map: blue 0 .. red %.4g", static_cast<double>(mx));
    cv::putText(out, line, cv::Point(4, 34), cv::FONT_HERSHEY_SIMPLEX, 0.42, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
    if (!cv::imencode(".png", out, png)) return Status::error(path + ": cannot encode the map");
  } catch (const std::exception& e) {
    return Status::error(path + ": cannot draw the map: " + e.what());
  }
  return write_file(path, png.data(), png.size());
}

}  // namespace lewam::control
