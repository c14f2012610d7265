// The three cameras (head, left wrist, right wrist). Each runs its own capture thread that writes RGB frames into a
// preallocated triple buffer together with the capture time; readers never wait for a camera. A camera that stops
// delivering is detected from the age of its newest frame (newest_stamp_ns()).
//
// Source strings (CameraSpec::source):
//   "synthetic"            moving test pattern with a frame counter / timestamp, paced at fps
//   "/dev/videoN" or "N"   V4L2 device (path or index), opened with the requested width/height/fps
//   a directory            image folder (png/jpg/bmp, sorted by name), replayed at fps, looping
//   any other path         a video file, replayed at fps, looping
// A source that delivers another resolution than width×height, or a non-3-channel image, fails at start-up with an
// error naming the camera and both sizes.
#pragma once

#include <array>
#include <atomic>
#include <cstdint>
#include <memory>
#include <string>
#include <thread>

#include <opencv2/core.hpp>

#include "lewam/control/triple_buffer.h"
#include "lewam/policy.h"
#include "lewam/status.h"

namespace lewam::control {

enum class CameraId : int { head = 0, left = 1, right = 2 };
const char* to_string(CameraId id) noexcept;

struct CameraSpec {
  std::string source = "synthetic";
  int width = 320;
  int height = 240;
  double fps = 30.0;
};

// Produces frames of exactly width×height RGB into a caller-provided Mat (CV_8UC3, preallocated).
class FrameSource {
 public:
  virtual ~FrameSource() = default;
  // Opens the source and checks the first frame's geometry (start-up error on mismatch).
  virtual Status open() = 0;
  // Blocks until the next frame is due/available; fills rgb (already width×height CV_8UC3).
  // Returns false on end of stream or a device error (the camera then goes stale).
  virtual bool grab(cv::Mat& rgb, int64_t& stamp_ns) = 0;
  virtual std::string describe() const = 0;
};

std::unique_ptr<FrameSource> make_frame_source(CameraId id, const CameraSpec& spec);

struct Frame {
  cv::Mat rgb;            // width×height CV_8UC3, continuous, allocated once
  int64_t stamp_ns = 0;   // CLOCK_MONOTONIC capture time
  uint64_t seq = 0;
};

class CameraRig {
 public:
  // Opens the three sources (validating geometry) but does not start capturing.
  static Result<std::unique_ptr<CameraRig>> open(const std::array<CameraSpec, 3>& specs);
  static Result<std::unique_ptr<CameraRig>> open(std::array<std::unique_ptr<FrameSource>, 3> sources, int width,
                                                 int height);
  ~CameraRig();

  // Starts the capture threads and waits (bounded) for the first frame of each camera.
  Status start(int64_t first_frame_timeout_ns = 3'000'000'000);
  void stop();

  // Reader side (one reader: the inference thread). Takes the newest frame of each camera (if newer).
  // Returns views valid until the next take_latest() call.
  bool take_latest(std::array<ImageView, 3>& views, std::array<int64_t, 3>& stamps) noexcept;

  // Any thread: newest published capture time of camera i (0 before the first frame), and the oldest of the three.
  int64_t newest_stamp_ns(int i) const noexcept { return cams_[static_cast<size_t>(i)]->newest.load(std::memory_order_acquire); }
  int64_t oldest_newest_stamp_ns() const noexcept;
  uint64_t frames(int i) const noexcept { return cams_[static_cast<size_t>(i)]->count.load(std::memory_order_relaxed); }
  // Frames camera i could not deliver (unreadable or undecodable file, a device read that failed, a frame whose size
  // changed): skipped, and counted so a summary can say so.
  uint64_t failed_frames(int i) const noexcept { return cams_[static_cast<size_t>(i)]->failures.load(std::memory_order_relaxed); }

  // Test hook: camera i stops publishing (its thread keeps running, frames are discarded), like a dead USB camera.
  void inject_stall(int i, bool stalled) noexcept { cams_[static_cast<size_t>(i)]->stalled.store(stalled); }

  int width() const noexcept { return width_; }
  int height() const noexcept { return height_; }
  std::string describe() const;

 private:
  struct Cam {
    std::unique_ptr<FrameSource> source;
    TripleBuffer<Frame> buffer;
    std::atomic<int64_t> newest{0};
    std::atomic<uint64_t> count{0};
    std::atomic<bool> stalled{false};
    std::atomic<bool> failed{false};
    std::atomic<uint64_t> failures{0};
    std::thread thread;
  };
  CameraRig() = default;
  void capture_loop(Cam& cam) noexcept;

  std::array<std::unique_ptr<Cam>, 3> cams_;
  std::atomic<bool> running_{false};
  int width_ = 0, height_ = 0;
};

}  // namespace lewam::control
