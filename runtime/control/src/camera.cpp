#include "lewam/control/camera.h"

#include <algorithm>
#include <cctype>
#include <filesystem>
#include <string>
#include <vector>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include "lewam/cli.h"
#include "lewam/control/realtime.h"
#include "lewam/regular_file.h"

namespace lewam::control {

const char* to_string(CameraId id) noexcept {
  switch (id) {
    case CameraId::head: return "head";
    case CameraId::left: return "left";
    case CameraId::right: return "right";
  }
  return "?";
}

namespace {

std::string size_str(int w, int h) { return std::to_string(w) + "x" + std::to_string(h); }

Status geometry_error(CameraId id, const std::string& what, int w, int h, int ch, const CameraSpec& spec) {
  return Status::error(std::string("camera ") + to_string(id) + " (" + what + "): delivers " + size_str(w, h) + " with " +
                       std::to_string(ch) + " channel(s), expected " + size_str(spec.width, spec.height) +
                       " 3-channel (set --camera-size WxH to match the source, or fix the source)");
}

bool has_image_extension(const std::string& path) {
  std::string ext = std::filesystem::path(path).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return ext == ".png" || ext == ".jpg" || ext == ".jpeg" || ext == ".bmp";
}

// Decodes one image of a folder. The file is read through open_regular_file, never by name in OpenCV: a FIFO put in
// the folder would block imread forever, and the camera thread with it (and the join at stop). The buffer is the
// source's own and keeps its capacity, so steady replay does not reallocate it.
bool decode_image_file(const std::string& path, int flags, std::vector<uint8_t>& buf, cv::Mat& out, std::string& why) {
  uint64_t size = 0;
  const int fd = open_regular_file(path, size, why);
  if (fd < 0) return false;
  bool ok = size > 0 && size <= (uint64_t(256) << 20);
  if (!ok) why = size == 0 ? "empty file" : "larger than 256 MiB";
  if (ok) {
    buf.resize(static_cast<size_t>(size));
    ok = read_exact(fd, buf.data(), buf.size(), why);
  }
  ::close(fd);
  if (!ok) return false;
  out = cv::imdecode(cv::Mat(1, static_cast<int>(buf.size()), CV_8UC1, buf.data()), flags);
  if (out.empty()) why = "cannot decode it as an image";
  return !out.empty();
}

// Paces replay sources on the absolute monotonic grid.
struct Pacer {
  int64_t period_ns;
  int64_t next_ns = 0;
  explicit Pacer(double fps) : period_ns(static_cast<int64_t>(1e9 / (fps > 0 ? fps : 30.0))) {}
  int64_t wait() {
    const int64_t now = mono_ns();
    if (next_ns == 0 || next_ns < now - 10 * period_ns) next_ns = now;
    sleep_until_ns(next_ns);
    const int64_t t = next_ns;
    next_ns += period_ns;
    return t;
  }
};

class SyntheticSource final : public FrameSource {
 public:
  SyntheticSource(CameraId id, const CameraSpec& spec) : id_(id), spec_(spec), pacer_(spec.fps) {}
  Status open() override {
    if (spec_.width <= 0 || spec_.height <= 0) return geometry_error(id_, "synthetic", spec_.width, spec_.height, 3, spec_);
    return Status::ok();
  }
  bool grab(cv::Mat& rgb, int64_t& stamp_ns) override {
    stamp_ns = pacer_.wait();
    const int w = rgb.cols, h = rgb.rows;
    const int shift = static_cast<int>(n_ * 3);
    const int tint = static_cast<int>(id_) * 80;
    for (int y = 0; y < h; ++y) {
      uint8_t* row = rgb.ptr<uint8_t>(y);
      for (int x = 0; x < w; ++x) {
        row[3 * x + 0] = static_cast<uint8_t>((x + shift) & 0xff);
        row[3 * x + 1] = static_cast<uint8_t>((y * 2 + tint) & 0xff);
        row[3 * x + 2] = static_cast<uint8_t>(((x ^ y) + tint + shift / 2) & 0xff);
      }
    }
    // A moving disc and the frame counter / timestamp make motion and staleness visible in recordings.
    const int cx = static_cast<int>((n_ * 4) % static_cast<uint64_t>(w));
    cv::circle(rgb, cv::Point(cx, h / 2), h / 6, cv::Scalar(255, 255, 255), cv::FILLED);
    snprintf(text_, sizeof(text_), "%s %llu t=%.3f", to_string(id_), static_cast<unsigned long long>(n_),
             static_cast<double>(stamp_ns) * 1e-9);
    cv::putText(rgb, text_, cv::Point(4, 14), cv::FONT_HERSHEY_PLAIN, 0.9, cv::Scalar(0, 0, 0), 1);
    ++n_;
    return true;
  }
  std::string describe() const override { return "synthetic " + size_str(spec_.width, spec_.height); }

 private:
  CameraId id_;
  CameraSpec spec_;
  Pacer pacer_;
  uint64_t n_ = 0;
  char text_[96] = {};
};

class CaptureSource final : public FrameSource {
 public:
  // device: V4L2 (path or index), live; otherwise a video file replayed at fps.
  CaptureSource(CameraId id, const CameraSpec& spec, bool device) : id_(id), spec_(spec), device_(device), pacer_(spec.fps) {}
  Status open() override {
    bool ok = false;
    const std::string& s = spec_.source;
    if (device_) {
      const bool index = !s.empty() && std::all_of(s.begin(), s.end(), [](char c) { return std::isdigit(static_cast<unsigned char>(c)); });
      long long n = 0;
      std::string err;
      if (index && !cli::parse_int(std::string("camera ") + to_string(id_), s, 0, 1023, n, err))
        return Status::error(err + " (a V4L2 device index, as in /dev/videoN)");
      if (!index) {
        struct stat st {};  // a FIFO or a file under /dev/ would block or confuse the V4L2 open
        const int e = ::stat(s.c_str(), &st) != 0 ? errno : 0;
        if (e != 0 || !S_ISCHR(st.st_mode))
          return Status::error(std::string("camera ") + to_string(id_) + ": '" + s + "' " +
                               (e != 0 ? std::string("cannot be opened: ") + std::strerror(e)
                                       : std::string("is ") + file_kind(st.st_mode)) +
                               ", expected a V4L2 device");
      }
      ok = index ? cap_.open(static_cast<int>(n), cv::CAP_V4L2) : cap_.open(s, cv::CAP_V4L2);
      if (ok) {
        cap_.set(cv::CAP_PROP_FRAME_WIDTH, spec_.width);
        cap_.set(cv::CAP_PROP_FRAME_HEIGHT, spec_.height);
        cap_.set(cv::CAP_PROP_FPS, spec_.fps);
      }
    } else {
      std::error_code ec;
      if (!std::filesystem::is_regular_file(s, ec)) {
        return Status::error(std::string("camera ") + to_string(id_) + ": '" + s +
                             "' is neither 'synthetic', a V4L2 device, an image folder nor an existing video file");
      }
      if (has_image_extension(s)) {  // OpenCV would open it as a one-frame video that then stops delivering
        return Status::error(std::string("camera ") + to_string(id_) + ": '" + s +
                             "' is a single image; a camera needs a folder of images, a video file or a device");
      }
      ok = cap_.open(s);
    }
    if (!ok) {
      return Status::error(std::string("camera ") + to_string(id_) + ": cannot open " + (device_ ? "V4L2 device '" : "video file '") +
                           s + "'");
    }
    if (!cap_.read(bgr_) || bgr_.empty()) {
      return Status::error(std::string("camera ") + to_string(id_) + ": '" + s + "' delivered no first frame");
    }
    if (bgr_.cols != spec_.width || bgr_.rows != spec_.height || bgr_.channels() != 3 || bgr_.depth() != CV_8U) {
      return geometry_error(id_, s, bgr_.cols, bgr_.rows, bgr_.channels(), spec_);
    }
    have_first_ = true;
    return Status::ok();
  }
  bool grab(cv::Mat& rgb, int64_t& stamp_ns) override {
    if (!device_) stamp_ns = pacer_.wait();
    if (!have_first_) {
      if (!cap_.read(bgr_) || bgr_.empty()) {
        if (device_) return false;
        cap_.set(cv::CAP_PROP_POS_FRAMES, 0);  // replay: loop
        if (!cap_.read(bgr_) || bgr_.empty()) return false;
      }
    }
    have_first_ = false;
    if (device_) stamp_ns = mono_ns();
    if (bgr_.cols != rgb.cols || bgr_.rows != rgb.rows || bgr_.type() != CV_8UC3) return false;  // changed mid-run
    cv::cvtColor(bgr_, rgb, cv::COLOR_BGR2RGB);
    return true;
  }
  std::string describe() const override {
    return std::string(device_ ? "V4L2 " : "video ") + spec_.source + " " + size_str(spec_.width, spec_.height);
  }

 private:
  CameraId id_;
  CameraSpec spec_;
  bool device_;
  Pacer pacer_;
  cv::VideoCapture cap_;
  cv::Mat bgr_;
  bool have_first_ = false;
};

class FolderSource final : public FrameSource {
 public:
  FolderSource(CameraId id, const CameraSpec& spec) : id_(id), spec_(spec), pacer_(spec.fps) {}
  Status open() override {
    std::error_code ec;
    for (const auto& e : std::filesystem::directory_iterator(spec_.source, ec)) {
      std::error_code kind;
      if (has_image_extension(e.path().string()) && e.is_regular_file(kind)) files_.push_back(e.path().string());
    }
    if (ec) return Status::error(std::string("camera ") + to_string(id_) + ": cannot list '" + spec_.source + "': " + ec.message());
    if (files_.empty()) return Status::error(std::string("camera ") + to_string(id_) + ": no png/jpg/bmp images in '" + spec_.source + "'");
    std::sort(files_.begin(), files_.end());
    cv::Mat first;
    if (std::string why; !decode_image_file(files_[0], cv::IMREAD_UNCHANGED, buf_, first, why))
      return Status::error(std::string("camera ") + to_string(id_) + ": '" + files_[0] + "': " + why);
    if (first.cols != spec_.width || first.rows != spec_.height || first.channels() != 3 || first.depth() != CV_8U) {
      return geometry_error(id_, files_[0], first.cols, first.rows, first.channels(), spec_);
    }
    return Status::ok();
  }
  bool grab(cv::Mat& rgb, int64_t& stamp_ns) override {
    stamp_ns = pacer_.wait();
    std::string why;
    const bool ok = decode_image_file(files_[next_ % files_.size()], cv::IMREAD_COLOR, buf_, bgr_, why);
    ++next_;
    if (!ok || bgr_.cols != rgb.cols || bgr_.rows != rgb.rows) return false;
    cv::cvtColor(bgr_, rgb, cv::COLOR_BGR2RGB);
    return true;
  }
  std::string describe() const override {
    return "images " + spec_.source + " (" + std::to_string(files_.size()) + ") " + size_str(spec_.width, spec_.height);
  }

 private:
  CameraId id_;
  CameraSpec spec_;
  Pacer pacer_;
  std::vector<std::string> files_;
  size_t next_ = 0;
  std::vector<uint8_t> buf_;
  cv::Mat bgr_;
};

}  // namespace

std::unique_ptr<FrameSource> make_frame_source(CameraId id, const CameraSpec& spec) {
  const std::string& s = spec.source;
  if (s == "synthetic") return std::make_unique<SyntheticSource>(id, spec);
  const bool index = !s.empty() && std::all_of(s.begin(), s.end(), [](char c) { return std::isdigit(static_cast<unsigned char>(c)); });
  if (index || s.rfind("/dev/", 0) == 0) return std::make_unique<CaptureSource>(id, spec, true);
  std::error_code ec;
  if (std::filesystem::is_directory(s, ec)) return std::make_unique<FolderSource>(id, spec);
  return std::make_unique<CaptureSource>(id, spec, false);
}

Result<std::unique_ptr<CameraRig>> CameraRig::open(const std::array<CameraSpec, 3>& specs) {
  std::array<std::unique_ptr<FrameSource>, 3> sources;
  for (int i = 0; i < 3; ++i) {
    const CameraSpec& s = specs[static_cast<size_t>(i)];
    if (s.width != specs[0].width || s.height != specs[0].height) {
      return Status::error(std::string("camera ") + to_string(static_cast<CameraId>(i)) + ": size " +
                           size_str(s.width, s.height) + " differs from the head camera's " +
                           size_str(specs[0].width, specs[0].height) + " (all three must match)");
    }
    sources[static_cast<size_t>(i)] = make_frame_source(static_cast<CameraId>(i), s);
  }
  return open(std::move(sources), specs[0].width, specs[0].height);
}

Result<std::unique_ptr<CameraRig>> CameraRig::open(std::array<std::unique_ptr<FrameSource>, 3> sources, int width,
                                                   int height) {
  if (width <= 0 || height <= 0 || width * 3 != height * 4) {
    return Status::error("cameras: frame size " + size_str(width, height) +
                         " is not 4:3 (the policy's triplet canvas needs W·3 == H·4, e.g. 320x240)");
  }
  std::unique_ptr<CameraRig> rig(new CameraRig());
  rig->width_ = width;
  rig->height_ = height;
  for (size_t i = 0; i < 3; ++i) {
    if (!sources[i]) return Status::error(std::string("camera ") + to_string(static_cast<CameraId>(i)) + ": no source");
    if (Status s = sources[i]->open(); !s) return s;
    auto cam = std::make_unique<Cam>();
    cam->source = std::move(sources[i]);
    for (int b = 0; b < 3; ++b) cam->buffer.raw(b).rgb.create(height, width, CV_8UC3);
    rig->cams_[i] = std::move(cam);
  }
  return rig;
}

CameraRig::~CameraRig() { stop(); }

Status CameraRig::start(int64_t first_frame_timeout_ns) {
  running_.store(true);
  for (auto& c : cams_) {
    Cam* cam = c.get();
    cam->thread = std::thread([this, cam] { capture_loop(*cam); });
  }
  const int64_t deadline = mono_ns() + first_frame_timeout_ns;
  for (size_t i = 0; i < 3; ++i) {
    while (cams_[i]->newest.load() == 0 && mono_ns() < deadline) sleep_until_ns(mono_ns() + 2'000'000);
    if (cams_[i]->newest.load() == 0) {
      stop();
      return Status::error(std::string("camera ") + to_string(static_cast<CameraId>(i)) + " (" +
                           cams_[i]->source->describe() + "): no frame within " +
                           std::to_string(first_frame_timeout_ns / 1'000'000) + " ms of start");
    }
  }
  return Status::ok();
}

void CameraRig::stop() {
  running_.store(false);
  for (auto& c : cams_) {
    if (c && c->thread.joinable()) c->thread.join();
  }
}

void CameraRig::capture_loop(Cam& cam) noexcept {
  while (running_.load(std::memory_order_acquire)) {
    Frame& f = cam.buffer.write_buffer();
    int64_t stamp = 0;
    bool ok = false;
    try {
      ok = cam.source->grab(f.rgb, stamp);
    } catch (...) {
      ok = false;
    }
    if (!ok) {
      cam.failed.store(true);
      cam.failures.fetch_add(1, std::memory_order_relaxed);
      sleep_until_ns(mono_ns() + 10'000'000);
      continue;
    }
    if (cam.stalled.load(std::memory_order_relaxed)) continue;  // injected dead camera: frames go nowhere
    f.stamp_ns = stamp;
    f.seq = cam.count.fetch_add(1, std::memory_order_relaxed) + 1;
    cam.buffer.publish();
    cam.newest.store(stamp, std::memory_order_release);
  }
}

bool CameraRig::take_latest(std::array<ImageView, 3>& views, std::array<int64_t, 3>& stamps) noexcept {
  bool all = true;
  for (size_t i = 0; i < 3; ++i) {
    cams_[i]->buffer.update();
    const Frame& f = cams_[i]->buffer.read_buffer();
    views[i] = ImageView{f.rgb.data, f.rgb.cols, f.rgb.rows, static_cast<int>(f.rgb.step[0])};
    stamps[i] = f.stamp_ns;
    all = all && f.stamp_ns > 0;
  }
  return all;
}

int64_t CameraRig::oldest_newest_stamp_ns() const noexcept {
  int64_t m = INT64_MAX;
  for (const auto& c : cams_) m = std::min(m, c->newest.load(std::memory_order_acquire));
  return m;
}

std::string CameraRig::describe() const {
  std::string s;
  for (size_t i = 0; i < 3; ++i) {
    s += std::string(to_string(static_cast<CameraId>(i))) + ": " + cams_[i]->source->describe() + (i < 2 ? "; " : "");
  }
  return s;
}

}  // namespace lewam::control
