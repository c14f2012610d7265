#include "lewam/image_io.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "lewam/model/limits.h"

namespace lewam::image {

namespace {

constexpr uint8_t kPngSignature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1A, '\n'};

uint32_t be32(const uint8_t* p) {
  return (uint32_t{p[0]} << 24) | (uint32_t{p[1]} << 16) | (uint32_t{p[2]} << 8) | uint32_t{p[3]};
}

}  // namespace

Status decode_rgb(const uint8_t* bytes, size_t n, const std::string& what, cv::Mat& rgb) {
  // PNG: 8-byte signature, then the IHDR chunk (length 13, "IHDR", width, height, ...), which must come first.
  if (n < 8 + 8 + 13 || std::memcmp(bytes, kPngSignature, 8) != 0)
    return Status::error(what + ": not a PNG file (expected an 8-bit RGB PNG)");
  if (std::memcmp(bytes + 12, "IHDR", 4) != 0)
    return Status::error(what + ": malformed PNG (the first chunk is not IHDR)");
  const uint32_t w = be32(bytes + 16), h = be32(bytes + 20);
  if (w > static_cast<uint32_t>(model::kMaxCameraWidth) || h > static_cast<uint32_t>(model::kMaxCameraHeight))
    return Status::error(what + ": " + std::to_string(w) + "x" + std::to_string(h) + " is too large (at most " +
                         std::to_string(model::kMaxCameraWidth) + "x" + std::to_string(model::kMaxCameraHeight) +
                         ")");
  cv::Mat m;
  try {
    m = cv::imdecode(cv::_InputArray(bytes, static_cast<int>(n)), cv::IMREAD_UNCHANGED);
  } catch (const cv::Exception& e) {
    return Status::error(what + ": cannot decode (" + e.what() + ")");
  }
  if (m.empty()) return Status::error(what + ": cannot decode (corrupt or truncated PNG)");
  if (m.depth() != CV_8U)
    return Status::error(what + ": " + (m.depth() == CV_16U ? "16-bit" : "non-8-bit") +
                         " samples, expected 8-bit RGB");
  if (m.channels() != 3) {
    // Named from the file's own colour type (IHDR byte 25): the decoder widens gray + alpha to 4 channels.
    const uint8_t colour = bytes[25];
    const char* kind = colour == 0 ? " (grayscale)" : colour == 4 ? " (grayscale with alpha)" : colour == 6 ? " (RGBA)" : "";
    return Status::error(what + ": " + std::to_string(m.channels()) + " channel(s) decoded" + kind +
                         ", expected 3 (RGB)");
  }
  if (static_cast<int64_t>(m.cols) * 3 != static_cast<int64_t>(m.rows) * 4)
    return Status::error(what + ": " + std::to_string(m.cols) + "x" + std::to_string(m.rows) +
                         " is not 4:3 (width·3 must equal height·4, e.g. 320x240)");
  cv::cvtColor(m, rgb, cv::COLOR_BGR2RGB);
  return Status::ok();
}

Status load_rgb(const std::string& path, const char* role, cv::Mat& rgb) {
  const std::string what = std::string(role) + " image " + path;
  // O_NONBLOCK: opening a FIFO must not wait for a writer; the type check below then refuses it.
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC | O_NONBLOCK);
  if (fd < 0) return Status::error(what + ": cannot read (" + std::strerror(errno) + ")");
  struct stat st {};
  if (::fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
    ::close(fd);
    return Status::error(what + ": not a regular file");
  }
  if (static_cast<uint64_t>(st.st_size) > kMaxEncodedBytes) {
    ::close(fd);
    return Status::error(what + ": " + std::to_string(st.st_size) + " bytes, more than any camera image (at most " +
                         std::to_string(kMaxEncodedBytes) + ")");
  }
  std::vector<uint8_t> buf(static_cast<size_t>(st.st_size));
  size_t got = 0;
  while (got < buf.size()) {
    const ssize_t r = ::read(fd, buf.data() + got, buf.size() - got);
    if (r < 0 && errno == EINTR) continue;
    if (r <= 0) break;
    got += static_cast<size_t>(r);
  }
  ::close(fd);
  if (got != buf.size()) return Status::error(what + ": cannot read (short read)");
  return decode_rgb(buf.data(), buf.size(), what, rgb);
}

}  // namespace lewam::image
