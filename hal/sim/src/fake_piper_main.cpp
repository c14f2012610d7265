// lewam-fake-piper: one simulated Piper arm in its own process, on an inherited socketpair fd or a named unix
// SOCK_SEQPACKET socket, driven by fault-injection text commands on stdin (protocol: fake_piper.h).
#include <poll.h>
#include <signal.h>
#include <sys/prctl.h>
#include <unistd.h>

#include <cerrno>
#include <climits>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <optional>
#include <string>

#include "lewam/cli.h"
#include "lewam/hal/fake_piper.h"
#include "lewam/hal/seqpacket_transport.h"

using namespace lewam::hal;

namespace {

const char* kUsage =
    "usage: lewam-fake-piper (--fd N | --socket PATH) [options]\n"
    "  --fd N                  use the inherited connected SOCK_SEQPACKET fd N (e.g. one end of a socketpair)\n"
    "  --socket PATH           listen on a unix SOCK_SEQPACKET socket at PATH and serve the first connection\n"
    "  --accept-timeout-ms T   give up if nobody connects to --socket within T ms (default 30000)\n"
    "  --name left|right       arm name (snapshot, messages)\n"
    "  --enable-delay-ms T     delay between 0x471 enable and the enable bits (default 0)\n"
    "  --enable-one-by-one     joints enable one after another over the delay\n"
    "  --never-enable          ignore enable requests\n"
    "  --speed R               max joint speed in rad/s at 100 % (default 3.0)\n"
    "  --limit J:MIN:MAX       joint J (1..6) limits in degrees, reported in 0x473 (repeatable); MIN >= MAX is allowed\n"
    "                          (degenerate firmware limits)\n"
    "  --initial-q a,b,c,d,e,f initial joint angles in rad (finite, |q| <= 6.3)\n"
    "  --gripper-max-m M       gripper stroke range in m (default 0.07)\n"
    "  --firmware STR          firmware text answered to 0x4AF (default S-V1.8-2)\n"
    "  --seed N                RNG seed for drop/torn injection\n"
    "stdin: one command per line, one answer line each on stdout ('ok...' or 'error: ...'); see fake_piper.h.\n"
    "Numbers must be whole (no trailing text), finite and in range, else exit 2 naming the range.\n"
    "--socket replaces an existing PATH only when it is a stale socket (no process has it bound).\n"
    "Exits 0 on 'quit', stdin EOF or when the peer closes the link.\n";


bool write_line(const std::string& s) {
  std::string line = s + "\n";
  const char* p = line.data();
  size_t left = line.size();
  while (left > 0) {
    const ssize_t w = ::write(STDOUT_FILENO, p, left);
    if (w < 0 && errno == EINTR) continue;
    if (w <= 0) return false;
    p += w;
    left -= static_cast<size_t>(w);
  }
  return true;
}

// The command line, parsed: the simulated arm's configuration and where its link comes from.
struct Args {
  FakePiperConfig cfg;
  int fd = -1;
  std::string socket_path;
  long accept_timeout_ms = 30000;
};

// Walks argv; every malformed value ends the program with exit 2 and a message naming the flag.
struct ArgReader {
  int argc;
  char** argv;
  int i = 0;
  std::string flag;  // the option being read

  const char* need(const char* what) {
    if (i + 1 >= argc) {
      std::fprintf(stderr, "lewam-fake-piper: %s needs %s\n%s", flag.c_str(), what, kUsage);
      std::exit(2);
    }
    return argv[++i];
  }
  [[noreturn]] void fail(const std::string& why) const {
    std::fprintf(stderr, "lewam-fake-piper: %s: %s\n", flag.c_str(), why.c_str());
    std::exit(2);
  }
  [[noreturn]] static void fail_parse(const std::string& err) {
    std::fprintf(stderr, "lewam-fake-piper: %s\n", err.c_str());
    std::exit(2);
  }
  // Strict numbers (lewam/cli.h): the message names the flag, the text and the range.
  double real(const char* what, double lo, double hi) {
    double v = 0;
    std::string err;
    if (!lewam::cli::parse_double(flag, need(what), lo, hi, v, err)) fail_parse(err);
    return v;
  }
  long long integer(const char* what, long long lo, long long hi) {
    long long v = 0;
    std::string err;
    if (!lewam::cli::parse_int(flag, need(what), lo, hi, v, err)) fail_parse(err);
    return v;
  }
};

// --limit J:MIN_DEG:MAX_DEG
void read_limit(ArgReader& r, FakePiperConfig& cfg) {
  const std::string v = r.need("J:MIN:MAX");
  const size_t c1 = v.find(':'), c2 = c1 == std::string::npos ? c1 : v.find(':', c1 + 1);
  long long j = 0;
  double lo = 0, hi = 0;
  std::string err;
  if (c2 == std::string::npos || !lewam::cli::parse_int(r.flag, v.substr(0, c1), 1, 6, j, err) ||
      !lewam::cli::parse_double(r.flag, v.substr(c1 + 1, c2 - c1 - 1), -360.0, 360.0, lo, err) ||
      !lewam::cli::parse_double(r.flag, v.substr(c2 + 1), -360.0, 360.0, hi, err))
    r.fail("expected J:MIN_DEG:MAX_DEG with J in [1, 6] and degrees in [-360, 360], got '" + v + "'");
  cfg.limits[static_cast<size_t>(j - 1)].min_rad = lo * piper::kPi / 180.0;
  cfg.limits[static_cast<size_t>(j - 1)].max_rad = hi * piper::kPi / 180.0;
}

// One option at r.flag (its value read from argv); false for --help.
bool read_option(ArgReader& r, Args& args) {
  const std::string& a = r.flag;
  FakePiperConfig& cfg = args.cfg;
  if (a == "--fd") args.fd = static_cast<int>(r.integer("a file descriptor", 0, INT_MAX));
  else if (a == "--socket") args.socket_path = r.need("a path");
  else if (a == "--accept-timeout-ms")
    args.accept_timeout_ms = static_cast<long>(r.real("milliseconds", 0.0, 3'600'000.0));
  else if (a == "--name") cfg.name = r.need("a name");
  else if (a == "--enable-delay-ms")
    cfg.enable_delay_ns = static_cast<int64_t>(r.real("milliseconds", 0.0, 600'000.0) * 1e6);
  else if (a == "--enable-one-by-one") cfg.enable_one_by_one = true;
  else if (a == "--never-enable") cfg.never_enable = true;
  else if (a == "--speed") cfg.max_joint_speed_rad_s = r.real("rad/s", 0.001, 100.0);
  else if (a == "--limit") read_limit(r, cfg);
  else if (a == "--initial-q") {
    std::string err;  // a non-finite start pose would stay in q forever: refuse it here
    if (!lewam::cli::parse_doubles(a, r.need("six angles"), cfg.initial_q.data(), 6, -6.3, 6.3, err))
      ArgReader::fail_parse(err);
  } else if (a == "--gripper-max-m") cfg.gripper_max_m = r.real("metres", 0.001, 1.0);
  else if (a == "--firmware") cfg.firmware = r.need("a string");
  else if (a == "--seed") cfg.seed = static_cast<uint64_t>(r.integer("a number", 0, INT64_MAX));
  else if (a == "--help" || a == "-h") return false;
  else r.fail(std::string("unknown option\n") + kUsage);
  return true;
}

// Fills `args`; an exit code when the program must end here (--help, no link named).
std::optional<int> parse_args(int argc, char** argv, Args& args) {
  ArgReader r{argc, argv, 1, {}};
  for (; r.i < argc; ++r.i) {
    r.flag = argv[r.i];
    if (!read_option(r, args)) {
      std::fputs(kUsage, stdout);
      return 0;
    }
  }
  if ((args.fd < 0) == args.socket_path.empty()) {
    std::fprintf(stderr, "lewam-fake-piper: give exactly one of --fd N or --socket PATH\n%s", kUsage);
    return 2;
  }
  return std::nullopt;
}

// The link to the driver; the listener stays open as long as the link (it owns the socket's path).
struct Link {
  std::unique_ptr<SeqpacketListener> listener;
  std::unique_ptr<SeqpacketTransport> transport;
};

lewam::Status open_link(const Args& args, Link& link) {
  if (args.fd >= 0) {
    // Spawned by a driver (FakePiperProcess): never outlive it. posix_spawn cannot set this for the child, so the
    // child does; a parent that died before this line has already closed our link, which ends us below anyway.
    ::prctl(PR_SET_PDEATHSIG, SIGKILL);
    auto t = SeqpacketTransport::adopt(args.fd, "fake-piper " + args.cfg.name);
    if (!t) return lewam::Status::error("--fd " + std::to_string(args.fd) + ": " + t.message());
    link.transport = std::move(*t);
    return lewam::Status::ok();
  }
  auto l = SeqpacketListener::listen(args.socket_path);
  if (!l) return l.status();
  link.listener = std::move(*l);
  auto t = link.listener->accept(static_cast<int64_t>(args.accept_timeout_ms) * 1'000'000);
  if (!t) return t.status();
  link.transport = std::move(*t);
  return lewam::Status::ok();
}

// Answers each complete line in `buf` (and removes it), until a 'quit'; false when stdout is gone.
bool answer_lines(FakePiperArm& arm, std::string& buf, bool& quit) {
  size_t pos;
  while (!quit && (pos = buf.find('\n')) != std::string::npos) {
    std::string line = buf.substr(0, pos);
    buf.erase(0, pos + 1);
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (!write_line(arm.handle_command(line, &quit))) return false;
  }
  return true;
}

// Serves stdin's commands until 'quit', stdin EOF or the peer closing the link; the exit code.
int serve_commands(FakePiperArm& arm, const std::string& name) {
  std::string buf;
  bool quit = false;
  while (!quit) {
    if (arm.peer_closed()) {
      std::fprintf(stderr, "lewam-fake-piper %s: peer closed the link, exiting\n", name.c_str());
      return 0;
    }
    pollfd p{STDIN_FILENO, POLLIN, 0};
    const int n = ::poll(&p, 1, 20);
    if (n < 0) {
      if (errno == EINTR) continue;
      return 1;
    }
    if (n == 0) continue;
    char chunk[4096];
    const ssize_t r = ::read(STDIN_FILENO, chunk, sizeof chunk);
    if (r < 0) {
      if (errno == EINTR || errno == EAGAIN) continue;
      return 1;
    }
    if (r == 0) return 0;  // stdin EOF
    buf.append(chunk, static_cast<size_t>(r));
    if (!answer_lines(arm, buf, quit)) return 1;
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  ::signal(SIGPIPE, SIG_IGN);
  Args args;
  if (const std::optional<int> rc = parse_args(argc, argv, args)) return *rc;
  Link link;
  if (const lewam::Status s = open_link(args, link); !s) {
    std::fprintf(stderr, "lewam-fake-piper: %s\n", s.message().c_str());
    return 1;
  }
  FakePiperArm arm(*link.transport, args.cfg);
  arm.start();
  const int rc = serve_commands(arm, args.cfg.name);
  arm.stop();
  link.transport->shutdown();
  return rc;
}
