// Camera sources that must not hang or abort the program: a FIFO among a folder's images (at open, or swapped in
// while running), a single image given as a camera, an all-digit source beyond any device index.
#include <gtest/gtest.h>

#include <sys/stat.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <string>

#include <opencv2/imgcodecs.hpp>

#include "lewam/control/camera.h"
#include "lewam/control/realtime.h"

using namespace lewam;
using namespace lewam::control;
namespace fs = std::filesystem;

namespace {

std::string fresh_dir(const char* name) {
  const std::string d = ::testing::TempDir() + "lewam_cam_" + name + "_" + std::to_string(::getpid());
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

void write_png(const std::string& path) {
  cv::Mat m(240, 320, CV_8UC3, cv::Scalar(10, 20, 30));
  ASSERT_TRUE(cv::imwrite(path, m));
}

CameraSpec spec(const std::string& source) { return CameraSpec{source, 320, 240, 200}; }

}  // namespace

TEST(CameraFolder, AFifoAmongTheImagesIsSkippedAtOpen) {
  const std::string d = fresh_dir("fifo_open");
  write_png(d + "/a.png");
  ASSERT_EQ(::mkfifo((d + "/b.png").c_str(), 0644), 0);
  auto src = make_frame_source(CameraId::head, spec(d));
  ASSERT_TRUE(src->open().is_ok());
  EXPECT_NE(src->describe().find("(1)"), std::string::npos) << src->describe();
  cv::Mat rgb(240, 320, CV_8UC3);
  int64_t stamp = 0;
  for (int i = 0; i < 3; ++i) EXPECT_TRUE(src->grab(rgb, stamp));
  fs::remove(d + "/a.png");
  auto only_fifo = make_frame_source(CameraId::head, spec(d));  // an imread by name would block start-up
  const Status s = only_fifo->open();
  ASSERT_FALSE(s.is_ok());
  EXPECT_NE(s.message().find("no png/jpg/bmp images"), std::string::npos) << s.message();
  fs::remove_all(d);
}

TEST(CameraFolder, AnImageReplacedByAFifoWhileRunningFailsTheFrameInsteadOfBlocking) {
  const std::string d = fresh_dir("fifo_run");
  write_png(d + "/a.png");
  write_png(d + "/b.png");
  auto src = make_frame_source(CameraId::left, spec(d));
  ASSERT_TRUE(src->open().is_ok());
  fs::remove(d + "/b.png");
  ASSERT_EQ(::mkfifo((d + "/b.png").c_str(), 0644), 0);
  cv::Mat rgb(240, 320, CV_8UC3);
  int64_t stamp = 0;
  EXPECT_TRUE(src->grab(rgb, stamp));   // a.png
  EXPECT_FALSE(src->grab(rgb, stamp));  // b.png, now a FIFO: must fail, not block the thread
  EXPECT_TRUE(src->grab(rgb, stamp));   // a.png again
  fs::remove_all(d);
}

TEST(CameraRig, CorruptFramesOfAFolderAreCounted) {
  const std::string d = fresh_dir("corrupt");
  write_png(d + "/a.png");
  write_png(d + "/b.png");
  std::array<CameraSpec, 3> specs{spec(d), spec(d), spec(d)};
  auto rig = CameraRig::open(specs);
  ASSERT_TRUE(rig.is_ok()) << rig.message();
  { std::ofstream(d + "/b.png", std::ios::trunc) << "not a png"; }
  ASSERT_TRUE((*rig)->start().is_ok());
  const int64_t until = mono_ns() + 2'000'000'000;
  while ((*rig)->failed_frames(2) < 3 && mono_ns() < until) sleep_until_ns(mono_ns() + 5'000'000);
  (*rig)->stop();
  for (int i = 0; i < 3; ++i) {
    EXPECT_GE((*rig)->failed_frames(i), 1u) << i;  // every other frame is b.png
    EXPECT_GE((*rig)->frames(i), 1u) << i;
  }
  fs::remove_all(d);
}

TEST(CameraSource, ASingleImageIsNotACamera) {
  const std::string d = fresh_dir("single");
  write_png(d + "/one.png");
  const Status s = make_frame_source(CameraId::right, spec(d + "/one.png"))->open();
  ASSERT_FALSE(s.is_ok());  // OpenCV would play it as a one-frame video
  EXPECT_NE(s.message().find("is a single image"), std::string::npos) << s.message();
  fs::remove_all(d);
}

TEST(CameraSource, AnIndexBeyondAnyDeviceIsAnError) {
  const Status s = make_frame_source(CameraId::head, spec("2147483648"))->open();  // beyond int: no std::stoi
  ASSERT_FALSE(s.is_ok());
  EXPECT_NE(s.message().find("expected an integer in [0, 1023], got '2147483648'"), std::string::npos) << s.message();
}
