// image::decode_rgb / load_rgb: what lewam-infer accepts as a camera image and how it refuses the rest.
#include <sys/stat.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "lewam/image_io.h"

namespace {

using lewam::image::decode_rgb;
using lewam::image::load_rgb;

std::vector<uint8_t> png(const cv::Mat& m) {
  std::vector<uint8_t> buf;
  EXPECT_TRUE(cv::imencode(".png", m, buf));
  return buf;
}
cv::Mat pattern(int rows, int cols) {  // BGR, as OpenCV holds it
  cv::Mat m(rows, cols, CV_8UC3);
  for (int y = 0; y < rows; ++y)
    for (int x = 0; x < cols; ++x) m.at<cv::Vec3b>(y, x) = cv::Vec3b(uint8_t(x * 9), uint8_t(y * 17), uint8_t(200 - x));
  return m;
}
std::string refusal(const std::vector<uint8_t>& bytes) {
  cv::Mat rgb;
  const lewam::Status s = decode_rgb(bytes.data(), bytes.size(), "head image h.png", rgb);
  EXPECT_FALSE(s.is_ok());
  EXPECT_NE(s.message().find("head image h.png"), std::string::npos) << s.message();
  return s.message();
}
std::string temp_path(const char* stem) {
  return std::string(::testing::TempDir()) + stem + std::to_string(::getpid());
}

TEST(ImageIo, DecodesRgbPngToRgbOrder) {
  const cv::Mat bgr = pattern(6, 8);
  const auto bytes = png(bgr);
  cv::Mat rgb;
  ASSERT_TRUE(decode_rgb(bytes.data(), bytes.size(), "head", rgb).is_ok());
  ASSERT_EQ(rgb.type(), CV_8UC3);
  ASSERT_EQ(rgb.cols, 8);
  ASSERT_EQ(rgb.rows, 6);
  for (int y = 0; y < 6; ++y)
    for (int x = 0; x < 8; ++x) {
      const cv::Vec3b b = bgr.at<cv::Vec3b>(y, x), r = rgb.at<cv::Vec3b>(y, x);
      ASSERT_EQ(r[0], b[2]);
      ASSERT_EQ(r[1], b[1]);
      ASSERT_EQ(r[2], b[0]);
    }
  const lewam::ImageView v = lewam::image::view_of(rgb);
  EXPECT_EQ(v.width, 8);
  EXPECT_EQ(v.height, 6);
  EXPECT_GE(v.stride_bytes, 24);
  EXPECT_EQ(v.data, rgb.data);
}

TEST(ImageIo, RefusesWhatIsNotAnRgbPng) {
  std::vector<uint8_t> jpeg;
  ASSERT_TRUE(cv::imencode(".jpg", pattern(6, 8), jpeg));
  EXPECT_NE(refusal(jpeg).find("not a PNG"), std::string::npos);
  EXPECT_NE(refusal({}).find("not a PNG"), std::string::npos);
  cv::Mat gray, rgba, deep, wide;
  cv::cvtColor(pattern(6, 8), gray, cv::COLOR_BGR2GRAY);
  cv::cvtColor(pattern(6, 8), rgba, cv::COLOR_BGR2BGRA);
  pattern(6, 8).convertTo(deep, CV_16UC3, 257.0);
  EXPECT_NE(refusal(png(gray)).find("grayscale"), std::string::npos);
  EXPECT_NE(refusal(png(rgba)).find("RGBA"), std::string::npos);
  EXPECT_NE(refusal(png(deep)).find("16-bit"), std::string::npos);
  EXPECT_NE(refusal(png(pattern(4, 8))).find("not 4:3"), std::string::npos);
  auto truncated = png(pattern(6, 8));
  truncated.resize(40);
  EXPECT_NE(refusal(truncated).find("cannot decode"), std::string::npos);
}

// A gray + alpha PNG (colour type 4), built by hand (OpenCV writes no 2-channel PNG): the decoder widens it to 4
// channels, and the refusal names what the file is, not RGBA.
uint32_t crc32_png(const uint8_t* p, size_t n) {
  uint32_t c = 0xffffffffu;
  for (size_t i = 0; i < n; ++i) {
    c ^= p[i];
    for (int k = 0; k < 8; ++k) c = (c >> 1) ^ (0xedb88320u & (0u - (c & 1u)));
  }
  return ~c;
}
void put32(std::vector<uint8_t>& v, uint32_t x) {
  for (int i = 3; i >= 0; --i) v.push_back(static_cast<uint8_t>(x >> (8 * i)));
}
void chunk(std::vector<uint8_t>& png, const char* type, const std::vector<uint8_t>& data) {
  put32(png, static_cast<uint32_t>(data.size()));
  std::vector<uint8_t> body(type, type + 4);
  body.insert(body.end(), data.begin(), data.end());
  png.insert(png.end(), body.begin(), body.end());
  put32(png, crc32_png(body.data(), body.size()));
}
std::vector<uint8_t> gray_alpha_png(uint32_t w, uint32_t h) {
  std::vector<uint8_t> raw;  // filter byte 0, then gray, alpha per pixel
  for (uint32_t y = 0; y < h; ++y) {
    raw.push_back(0);
    for (uint32_t x = 0; x < w; ++x) {
      raw.push_back(static_cast<uint8_t>(x * 20 + y));
      raw.push_back(255);
    }
  }
  std::vector<uint8_t> z = {0x78, 0x01, 0x01};  // zlib header, one stored deflate block (final)
  const uint16_t len = static_cast<uint16_t>(raw.size());
  z.push_back(static_cast<uint8_t>(len));
  z.push_back(static_cast<uint8_t>(len >> 8));
  z.push_back(static_cast<uint8_t>(~len));
  z.push_back(static_cast<uint8_t>(~len >> 8));
  z.insert(z.end(), raw.begin(), raw.end());
  uint32_t a = 1, b = 0;  // Adler-32
  for (uint8_t c : raw) {
    a = (a + c) % 65521;
    b = (b + a) % 65521;
  }
  put32(z, (b << 16) | a);
  std::vector<uint8_t> png = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1A, '\n'};
  std::vector<uint8_t> ihdr;
  put32(ihdr, w);
  put32(ihdr, h);
  ihdr.insert(ihdr.end(), {8, 4, 0, 0, 0});  // 8-bit, gray + alpha, deflate, filter 0, no interlace
  chunk(png, "IHDR", ihdr);
  chunk(png, "IDAT", z);
  chunk(png, "IEND", {});
  return png;
}

TEST(ImageIo, NamesAGrayAlphaPngAsSuch) {
  const std::string m = refusal(gray_alpha_png(8, 6));
  EXPECT_NE(m.find("grayscale with alpha"), std::string::npos) << m;
  EXPECT_EQ(m.find("RGBA"), std::string::npos) << m;
}

// The IHDR size is checked before decoding: a 40000x30000 header (3.6 GB of RGB) is refused by its size, naming the
// limit, without the decoder allocating for it.
TEST(ImageIo, RefusesAnOversizedHeaderBeforeDecoding) {
  auto bytes = png(pattern(6, 8));
  const uint32_t w = 40000, h = 30000;
  for (int i = 0; i < 4; ++i) {
    bytes[16 + i] = static_cast<uint8_t>(w >> (24 - 8 * i));
    bytes[20 + i] = static_cast<uint8_t>(h >> (24 - 8 * i));
  }
  const std::string m = refusal(bytes);
  EXPECT_NE(m.find("40000x30000 is too large"), std::string::npos) << m;
  EXPECT_NE(m.find("4096"), std::string::npos) << m;
}

TEST(ImageIo, LoadRefusesFifoDirectoryAndMissingFileWithoutBlocking) {
  const std::string fifo = temp_path("lewam_image_fifo");
  ::unlink(fifo.c_str());
  ASSERT_EQ(::mkfifo(fifo.c_str(), 0600), 0);
  cv::Mat rgb;
  const auto t0 = std::chrono::steady_clock::now();
  const lewam::Status s = load_rgb(fifo, "left", rgb);  // a blocking open would wait for a writer forever
  EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::seconds(5));
  ::unlink(fifo.c_str());
  ASSERT_FALSE(s.is_ok());
  EXPECT_NE(s.message().find("left image " + fifo + ": not a regular file"), std::string::npos) << s.message();

  const lewam::Status d = load_rgb(::testing::TempDir(), "right", rgb);
  EXPECT_NE(d.message().find("not a regular file"), std::string::npos) << d.message();
  const lewam::Status m = load_rgb(temp_path("lewam_image_missing"), "head", rgb);
  EXPECT_NE(m.message().find("cannot read (No such file or directory)"), std::string::npos) << m.message();
}

TEST(ImageIo, LoadReadsTheFileIntoTheSameDecode) {
  const std::string path = temp_path("lewam_image_ok") + ".png";
  const auto bytes = png(pattern(6, 8));
  {
    std::ofstream f(path, std::ios::binary);
    f.write(reinterpret_cast<const char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
  }
  cv::Mat from_file, from_bytes;
  ASSERT_TRUE(load_rgb(path, "head", from_file).is_ok());
  ASSERT_TRUE(decode_rgb(bytes.data(), bytes.size(), "head", from_bytes).is_ok());
  ::unlink(path.c_str());
  EXPECT_EQ(cv::norm(from_file, from_bytes, cv::NORM_INF), 0.0);
}

}  // namespace
