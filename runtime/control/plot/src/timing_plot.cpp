#include "lewam/control/timing_plot.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <vector>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

namespace lewam::control {

namespace {

// A "nice" grid step (1, 2, 5 × 10^n) giving about `target` intervals over span.
double nice_step(double span, int target) {
  if (!(span > 0)) return 1.0;
  const double raw = span / std::max(target, 1);
  const double p = std::pow(10.0, std::floor(std::log10(raw)));
  for (double m : {1.0, 2.0, 5.0, 10.0}) {
    if (m * p >= raw) return m * p;
  }
  return 10.0 * p;
}

// Layout: title + legend, left arm, right arm, tick lateness, inference latency, and the world-model surprise when
// the rollout scored any; one shared time axis (s).
constexpr int kW = 1500, kL = 80, kR = 30;
constexpr int kArmH = 250, kSmallH = 150, kGap = 58, kTop0 = 92;
constexpr int kH = kTop0 + 2 * (kArmH + kGap) + 2 * (kSmallH + kGap) + 10;
constexpr int kHMonitor = kH + kSmallH + kGap;

// BGR colours.
const cv::Scalar kBlack(0, 0, 0), kGrid(225, 225, 225), kTextGray(90, 90, 90);
const cv::Scalar kHold(200, 200, 255), kSettle(170, 235, 250), kWait(250, 225, 190);
const cv::Scalar kAsync(120, 190, 120), kSync(200, 120, 170), kBoundary(150, 150, 150);
const cv::Scalar kJoint[6] = {cv::Scalar(180, 100, 30), cv::Scalar(40, 130, 240), cv::Scalar(60, 160, 60),
                              cv::Scalar(50, 50, 210), cv::Scalar(170, 90, 150), cv::Scalar(60, 90, 140)};
cv::Scalar pale(const cv::Scalar& c) { return c * 0.35 + cv::Scalar(165, 165, 165); }

struct TimingPlot {
  using PlotTick = Telemetry::PlotTick;
  const std::vector<PlotTick>& ticks;
  const std::vector<std::pair<float, float>>& latency;  // (t_ready s, latency ms)
  const std::vector<std::pair<float, float>>& surprise;  // (t_ready s, comparable score)
  int64_t period_ns = 0, async_budget_ns = 0;
  double threshold = -1;
  cv::Mat img;
  double t_end = 1.0, t_step = 1.0, half_tick = 0;
  char buf[256] = {};

  TimingPlot(const Telemetry& t)
      : ticks(t.plot_ticks()), latency(t.plot_latency()), surprise(t.plot_surprise()),
        period_ns(t.options().period_ns), async_budget_ns(t.options().async_budget_ns),
        threshold(t.options().monitor_threshold),
        img(surprise.empty() ? kH : kHMonitor, kW, CV_8UC3, cv::Scalar(255, 255, 255)) {
    double end = 0;
    for (const auto& p : ticks) end = std::max(end, static_cast<double>(p.t_s));
    for (const auto& p : latency) end = std::max(end, static_cast<double>(p.first));
    if (end > 0) t_end = end;
    t_step = nice_step(t_end, 12);
    half_tick = static_cast<double>(period_ns) * 0.5e-9;
  }

  void put(const std::string& t, int x, int y, double scale = 0.5, const cv::Scalar& c = kBlack) {
    cv::putText(img, t, cv::Point(x, y), cv::FONT_HERSHEY_SIMPLEX, scale, c, 1, cv::LINE_AA);
  }
  int xof(double t) const {
    return kL + static_cast<int>(std::lround((kW - kR - kL) * std::clamp(t / t_end, 0.0, 1.0)));
  }
  // The horizontal span of one tick.
  std::pair<int, int> tick_span(const PlotTick& p) const {
    const int x0 = xof(p.t_s - half_tick);
    return {x0, std::max(xof(p.t_s + half_tick), x0 + 1)};
  }

  void shade_holds(int top, int bottom);
  void draw_boundaries(int top, int bottom);
  void frame(int top, int bottom, bool boundaries, const std::string& title);
  void yaxis(int top, int bottom, double lo, double hi, const char* unit);
  void title_and_legend();
  void arm_panel(int arm, int top);
  void lateness_panel(int top);
  void latency_panel(int top);
  void surprise_panel(int top);
};

void TimingPlot::shade_holds(int top, int bottom) {
  for (const PlotTick& p : ticks) {
    const TickState st = static_cast<TickState>(p.state);
    if (st == TickState::run || st == TickState::stop) continue;
    const cv::Scalar& c = st == TickState::settle ? kSettle : st == TickState::sync_wait ? kWait : kHold;
    const auto [x0, x1] = tick_span(p);
    cv::rectangle(img, cv::Point(x0, top), cv::Point(x1, bottom), c, cv::FILLED);
  }
}

void TimingPlot::draw_boundaries(int top, int bottom) {
  int32_t prev = 0;
  for (const PlotTick& p : ticks) {
    if (p.state != static_cast<uint8_t>(TickState::run) || p.chunk_id == prev || p.chunk_id == 0) continue;
    if (prev != 0) {
      const int x = xof(p.t_s - half_tick);
      cv::line(img, cv::Point(x, top), cv::Point(x, bottom), kBoundary, 1, cv::LINE_AA);
    }
    prev = p.chunk_id;
  }
}

// Background of one panel: the hold / settle / sync-wait spans, chunk boundaries, grid, time axis.
void TimingPlot::frame(int top, int bottom, bool boundaries, const std::string& title) {
  shade_holds(top, bottom);
  for (double t = 0; t <= t_end + 1e-9; t += t_step) {
    const int x = xof(t);
    cv::line(img, cv::Point(x, top), cv::Point(x, bottom), kGrid, 1);
    std::snprintf(buf, sizeof(buf), t_step < 1 ? "%.1f" : "%.0f", t);
    put(buf, x - 10, bottom + 16, 0.42, kTextGray);
  }
  if (boundaries) draw_boundaries(top, bottom);
  cv::rectangle(img, cv::Point(kL, top), cv::Point(kW - kR, bottom), kBlack, 1);
  put(title, kL, top - 10, 0.55);
  put("t [s]", kW - kR - 40, bottom + 32, 0.42, kTextGray);
}

void TimingPlot::yaxis(int top, int bottom, double lo, double hi, const char* unit) {
  const double step = nice_step(hi - lo, 5);
  for (double v = std::ceil(lo / step) * step; v <= hi + 1e-12; v += step) {
    const int y = bottom - static_cast<int>(std::lround((bottom - top) * (v - lo) / (hi - lo)));
    cv::line(img, cv::Point(kL, y), cv::Point(kL + 5, y), kBlack, 1);
    std::snprintf(buf, sizeof(buf), step < 0.1 ? "%.2f" : step < 1 ? "%.1f" : "%.0f", v);
    put(buf, 6, y + 4, 0.4, kBlack);
  }
  put(unit, 6, top - 10, 0.42, kTextGray);
}

void TimingPlot::title_and_legend() {
  std::snprintf(buf, sizeof(buf), "LeWAM rollout: %.1f s, %zu ticks, %zu chunk latencies", t_end, ticks.size(),
                latency.size());
  put(buf, kL, 24, 0.65);
  int lx = kL;
  auto legend_box = [&](const cv::Scalar& c, const char* what) {
    cv::rectangle(img, cv::Point(lx, 38), cv::Point(lx + 22, 52), c, cv::FILLED);
    put(what, lx + 28, 50, 0.45);
    lx += 36 + static_cast<int>(std::strlen(what)) * 9;
  };
  legend_box(kHold, "hold (no chunk action)");
  legend_box(kSettle, "sync: settling");
  legend_box(kWait, "sync: inference wait");
  legend_box(kAsync, "mode async");
  legend_box(kSync, "mode sync");
  cv::line(img, cv::Point(lx, 45), cv::Point(lx + 22, 45), kBoundary, 1);
  put("chunk boundary", lx + 28, 50, 0.45);
  lx += 160;
  cv::line(img, cv::Point(lx, 45), cv::Point(lx + 22, 45), kJoint[0], 1, cv::LINE_AA);
  cv::line(img, cv::Point(lx, 50), cv::Point(lx + 22, 50), pale(kJoint[0]), 4);
  put("commanded (thin), measured (wide, pale)", lx + 28, 50, 0.45);
}

void TimingPlot::arm_panel(int arm, int top) {
  const int bottom = top + kArmH;
  std::snprintf(buf, sizeof(buf), "%s arm: joints j1..j6, commanded vs measured [rad]", arm == 0 ? "left" : "right");
  frame(top, bottom, true, buf);
  for (const PlotTick& p : ticks) {  // mode strip along the top edge
    const auto [x0, x1] = tick_span(p);
    cv::rectangle(img, cv::Point(x0, top + 1), cv::Point(x1, top + 5), p.mode == 1 ? kSync : kAsync, cv::FILLED);
  }
  double lo = 1e300, hi = -1e300;
  for (const PlotTick& p : ticks) {
    for (int j = 0; j < 6; ++j) {
      for (float v : {p.cmd[arm * 6 + j], p.meas[arm * 6 + j]}) {
        if (!std::isfinite(v)) continue;
        lo = std::min(lo, static_cast<double>(v));
        hi = std::max(hi, static_cast<double>(v));
      }
    }
  }
  if (!(hi > lo)) {
    lo = (lo < 1e300 ? lo : 0.0) - 0.5;
    hi = lo + 1.0;
  }
  const double pad = 0.06 * (hi - lo);
  lo -= pad;
  hi += pad;
  yaxis(top + 6, bottom, lo, hi, "rad");
  auto yof = [&](double v) { return bottom - static_cast<int>(std::lround((bottom - top - 6) * (v - lo) / (hi - lo))); };
  std::vector<cv::Point> pts;
  pts.reserve(ticks.size());
  for (int pass = 0; pass < 2; ++pass) {  // measured (wide, pale) under commanded (thin)
    for (int j = 0; j < 6; ++j) {
      pts.clear();
      for (const PlotTick& p : ticks) {
        const float v = pass == 0 ? p.meas[arm * 6 + j] : p.cmd[arm * 6 + j];
        if (std::isfinite(v)) pts.emplace_back(xof(p.t_s), yof(v));
      }
      if (pts.empty()) continue;
      if (pass == 0) {
        cv::polylines(img, pts, false, pale(kJoint[j]), 4, cv::LINE_AA);
      } else {
        cv::polylines(img, pts, false, kJoint[j], 1, cv::LINE_AA);
      }
    }
  }
  for (int j = 0; j < 6; ++j) {
    std::snprintf(buf, sizeof(buf), "j%d", j + 1);
    put(buf, kW - kR - 6 * 34 + j * 34, top - 10, 0.45, kJoint[j]);
  }
}

// Tick lateness, scaled to the data (the period/2 line is drawn when it is inside the scale).
void TimingPlot::lateness_panel(int top) {
  const int bottom = top + kSmallH;
  double mx = 0;
  for (const PlotTick& p : ticks) mx = std::max(mx, static_cast<double>(p.lateness_ms));
  const double half_ms = static_cast<double>(period_ns) * 0.5e-6;
  const double ymax = std::max(0.5, mx * 1.15);
  std::snprintf(buf, sizeof(buf), "tick lateness [ms] (max %.3f ms; a tick is late past period/2 = %.1f ms%s)", mx,
                half_ms, half_ms <= ymax ? ", red line" : ", off this scale");
  frame(top, bottom, false, buf);
  yaxis(top, bottom, 0, ymax, "ms");
  auto yof = [&](double v) { return bottom - static_cast<int>(std::lround((bottom - top) * std::clamp(v / ymax, 0.0, 1.0))); };
  if (half_ms <= ymax) {
    const int yr = yof(half_ms);
    cv::line(img, cv::Point(kL, yr), cv::Point(kW - kR, yr), cv::Scalar(0, 0, 255), 1);
  }
  std::vector<cv::Point> pts;
  pts.reserve(ticks.size());
  for (const PlotTick& p : ticks) pts.emplace_back(xof(p.t_s), yof(p.lateness_ms));
  if (!pts.empty()) cv::polylines(img, pts, false, cv::Scalar(200, 80, 0), 1, cv::LINE_AA);
}

// Inference latency per chunk, at its ready time.
void TimingPlot::latency_panel(int top) {
  const int bottom = top + kSmallH;
  double mx = 0;
  for (const auto& p : latency) mx = std::max(mx, static_cast<double>(p.second));
  const double budget_ms = static_cast<double>(async_budget_ns) * 1e-6;
  const double ymax = std::max({1.0, mx * 1.1, budget_ms * 1.2});
  if (budget_ms > 0) {
    std::snprintf(buf, sizeof(buf), "inference latency per chunk [ms] at its ready time (max %.1f ms; red: async budget %.1f ms)", mx, budget_ms);
  } else {
    std::snprintf(buf, sizeof(buf), "inference latency per chunk [ms] at its ready time (max %.1f ms)", mx);
  }
  frame(top, bottom, false, buf);
  yaxis(top, bottom, 0, ymax, "ms");
  auto yof = [&](double v) { return bottom - static_cast<int>(std::lround((bottom - top) * std::clamp(v / ymax, 0.0, 1.0))); };
  if (budget_ms > 0) {
    const int yb = yof(budget_ms);
    cv::line(img, cv::Point(kL, yb), cv::Point(kW - kR, yb), cv::Scalar(0, 0, 255), 1);
  }
  for (const auto& p : latency) cv::circle(img, cv::Point(xof(p.first), yof(p.second)), 3, cv::Scalar(0, 140, 0), cv::FILLED, cv::LINE_AA);
}

// World-model surprise per scored chunk (comparable scores only), with the monitor's threshold.
void TimingPlot::surprise_panel(int top) {
  const int bottom = top + kSmallH;
  double mx = 0;
  for (const auto& p : surprise) mx = std::max(mx, static_cast<double>(p.second));
  const double ymax = std::max({1e-6, mx * 1.15, threshold * 1.2});
  if (threshold >= 0) {
    std::snprintf(buf, sizeof(buf), "world-model surprise per chunk at its ready time (max %.4g; red: threshold %.4g)", mx, threshold);
  } else {
    std::snprintf(buf, sizeof(buf), "world-model surprise per chunk at its ready time (max %.4g; no threshold)", mx);
  }
  frame(top, bottom, false, buf);
  yaxis(top, bottom, 0, ymax, "L1");
  auto yof = [&](double v) { return bottom - static_cast<int>(std::lround((bottom - top) * std::clamp(v / ymax, 0.0, 1.0))); };
  if (threshold >= 0) {
    const int yt = yof(threshold);
    cv::line(img, cv::Point(kL, yt), cv::Point(kW - kR, yt), cv::Scalar(0, 0, 255), 1);
  }
  for (const auto& p : surprise) {
    const bool over = threshold >= 0 && p.second > threshold;
    cv::circle(img, cv::Point(xof(p.first), yof(p.second)), 3, over ? cv::Scalar(0, 0, 220) : cv::Scalar(160, 80, 0),
               cv::FILLED, cv::LINE_AA);
  }
}

}  // namespace

Status write_timing_plot(const Telemetry& telemetry, const std::string& path) {
  std::vector<uchar> png;
  try {
    TimingPlot plot(telemetry);
    plot.title_and_legend();
    int top = kTop0;
    for (int arm = 0; arm < 2; ++arm, top += kArmH + kGap) plot.arm_panel(arm, top);
    plot.lateness_panel(top);
    plot.latency_panel(top + kSmallH + kGap);
    if (!plot.surprise.empty()) plot.surprise_panel(top + 2 * (kSmallH + kGap));
    // Encoded in memory, written by write_file: a failed write then names the path and errno (libpng's own file
    // output reports only "Write Error").
    if (!cv::imencode(".png", plot.img, png)) return Status::error("telemetry: cannot encode the plot '" + path + "'");
  } catch (const std::exception& e) {
    return Status::error("telemetry: cannot draw the plot '" + path + "': " + e.what());
  }
  return write_file(path, png.data(), png.size());
}

}  // namespace lewam::control
