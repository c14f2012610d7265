// Strict parsing of command-line numbers, shared by every CLI. A value is accepted only when the whole string is a
// number (no trailing junk, no empty string), it is finite, and it lies inside the flag's documented range; anything
// else is a usage error that names the flag, the text and the range. Integers are parsed as integers (no "2.7" for a
// count, no wrap-around of 4294967297 into 1). Hex floats ("0x1p3") are refused like hex integers: a flag's value is
// decimal.
//
// ArgParser walks argv the same way for every CLI: "--opt VALUE" and GNU "--opt=VALUE", each option at most once (a
// second one would silently win), an empty value refused (it would silently mean the default), a stray positional
// named as such.
#pragma once

#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <optional>
#include <set>
#include <string>
#include <string_view>

namespace lewam::cli {

namespace detail {
inline std::string range_text(double lo, double hi) {
  auto f = [](double v) {
    if (v == std::floor(v) && std::fabs(v) < 1e15) return std::to_string(static_cast<long long>(v));
    std::string s = std::to_string(v);
    while (!s.empty() && s.back() == '0') s.pop_back();
    if (!s.empty() && s.back() == '.') s.pop_back();
    return s;
  };
  // Appends, not "[" + string&&: GCC 12 reports a false -Wrestrict for const char* + rvalue string at -O3.
  std::string r = "[";
  r += f(lo);
  r += ", ";
  r += f(hi);
  r += ']';
  return r;
}
}  // namespace detail

// Parses a finite real in [lo, hi]. On failure returns false and sets err to
// "FLAG: expected a number in [lo, hi], got 'TEXT'".
inline bool parse_double(std::string_view flag, std::string_view text, double lo, double hi, double& out,
                         std::string& err) {
  const std::string s(text);
  char* end = nullptr;
  errno = 0;
  const double v = s.empty() ? 0.0 : std::strtod(s.c_str(), &end);
  const bool hex = s.find_first_of("xX") != std::string::npos;
  const bool whole = !s.empty() && !hex && end == s.c_str() + s.size() && !std::isspace(static_cast<unsigned char>(s[0]));
  if (!whole || !std::isfinite(v) || errno == ERANGE || v < lo || v > hi) {
    err = std::string(flag) + ": expected a number in " + detail::range_text(lo, hi) + ", got '" + s + "'";
    return false;
  }
  out = v;
  return true;
}

// Parses a whole decimal integer in [lo, hi] (an optional sign, digits only). On failure returns false and sets err
// to "FLAG: expected an integer in [lo, hi], got 'TEXT'".
inline bool parse_int(std::string_view flag, std::string_view text, long long lo, long long hi, long long& out,
                      std::string& err) {
  const std::string s(text);
  bool ok = !s.empty();
  size_t i = (ok && (s[0] == '-' || s[0] == '+')) ? 1 : 0;
  if (i >= s.size()) ok = false;
  for (size_t j = i; ok && j < s.size(); ++j) ok = s[j] >= '0' && s[j] <= '9';
  long long v = 0;
  if (ok) {
    errno = 0;
    v = std::strtoll(s.c_str(), nullptr, 10);
    ok = errno != ERANGE;
  }
  if (!ok || v < lo || v > hi) {
    err = std::string(flag) + ": expected an integer in [" + std::to_string(lo) + ", " + std::to_string(hi) +
          "], got '" + s + "'";
    return false;
  }
  out = v;
  return true;
}

// Parses exactly n comma-separated finite reals, each in [lo, hi] ("0,0.5,-0.5"; no spaces, no empty items). On
// failure returns false and sets err to "FLAG: expected N comma-separated numbers in [lo, hi], got 'TEXT'"
// (naming the bad item when one is).
inline bool parse_doubles(std::string_view flag, std::string_view text, double* out, size_t n, double lo, double hi,
                          std::string& err) {
  const std::string what = std::string(flag) + ": expected " + std::to_string(n) + " comma-separated numbers in " +
                           detail::range_text(lo, hi) + ", got '" + std::string(text) + "'";
  size_t start = 0, count = 0;
  for (;;) {
    const size_t comma = text.find(',', start);
    const std::string_view item = text.substr(start, comma == std::string_view::npos ? std::string_view::npos : comma - start);
    if (count == n) {
      err = what;
      return false;
    }
    std::string item_err;
    if (!parse_double(flag, item, lo, hi, out[count], item_err)) {
      err = what + " (item " + std::to_string(count + 1) + ": '" + std::string(item) + "')";
      return false;
    }
    ++count;
    if (comma == std::string_view::npos) break;
    start = comma + 1;
  }
  if (count != n) {
    err = what;
    return false;
  }
  return true;
}

// Parses "WxH": two whole decimal integers joined by one 'x', width in [wlo, whi], height in [hlo, hi] ("320x240";
// no "320x240junk", no "320 x 240"). On failure returns false and sets err to
// "FLAG: expected WxH with W in [wlo, whi] and H in [hlo, hhi], got 'TEXT'".
inline bool parse_size(std::string_view flag, std::string_view text, long long wlo, long long whi, long long hlo,
                       long long hhi, int& w, int& h, std::string& err) {
  const size_t x = text.find('x');
  long long a = 0, b = 0;
  std::string e1;
  const bool ok = x != std::string_view::npos && parse_int(flag, text.substr(0, x), wlo, whi, a, e1) &&
                  text.substr(0, x).find_first_of("+-") == std::string_view::npos &&
                  text.substr(x + 1).find_first_of("+-") == std::string_view::npos &&
                  parse_int(flag, text.substr(x + 1), hlo, hhi, b, e1);
  if (!ok) {
    err = std::string(flag);
    err += ": expected WxH with W in ";
    err += detail::range_text(static_cast<double>(wlo), static_cast<double>(whi));
    err += " and H in ";
    err += detail::range_text(static_cast<double>(hlo), static_cast<double>(hhi));
    err += ", got '";
    err += text;
    err += "'";
    return false;
  }
  w = static_cast<int>(a);
  h = static_cast<int>(b);
  return true;
}

// The command line of one program. `bad` is the program's usage-error exit (it prints the message and exits; it must
// not return). Typical loop:
//   cli::ArgParser p(argc, argv, bad);
//   while (p.next()) {
//     if (p.is("--weights")) a.weights = p.value();
//     else if (p.is("--quiet")) { p.flag(); a.quiet = true; }
//     else p.unknown();
//   }
class ArgParser {
 public:
  using Bad = void (*)(const std::string&);
  ArgParser(int argc, char** argv, Bad bad) : argc_(argc), argv_(argv), bad_(bad) {}

  // Advances to the next argument; false after the last. An option seen before is a usage error.
  bool next() {
    if (inline_) fail(name_ + " takes no value, got '" + argv_[i_] + "'");
    if (++i_ >= argc_) return false;
    const std::string_view a = argv_[i_];
    positional_ = !(a.size() >= 2 && a[0] == '-' && a != "--");
    const size_t eq = a.substr(0, 2) == "--" ? a.find('=') : std::string_view::npos;
    name_ = std::string(a.substr(0, eq));
    inline_.reset();
    if (eq != std::string_view::npos) inline_ = std::string(a.substr(eq + 1));
    if (!positional_ && !seen_.insert(name_).second) fail(name_ + " given twice (each option at most once)");
    return true;
  }
  // The current option ("--weights", without "=VALUE"), or the positional argument's text.
  const std::string& name() const { return name_; }
  bool is(std::string_view option) const { return !positional_ && name_ == option; }
  bool positional() const { return positional_; }
  // The option's value: its "=VALUE" or the next argument. A missing or empty value is a usage error.
  std::string value() {
    std::string v;
    if (inline_) {
      v = std::move(*inline_);
      inline_.reset();
    } else {
      if (i_ + 1 >= argc_) fail(name_ + " needs a value");
      v = argv_[++i_];
    }
    if (v.empty()) fail(name_ + ": empty value (leave the option out to get its default)");
    return v;
  }
  // The current option takes no value: "--quiet=1" is a usage error (next() reports it when flag() is not called).
  void flag() const {
    if (inline_) fail(name_ + " takes no value, got '" + argv_[i_] + "'");
  }
  // One more argument of a multi-argument option ("--cameras A B C"): what it is for names the error.
  std::string extra(const std::string& what) {
    if (i_ + 1 >= argc_) fail(what);
    std::string v = argv_[++i_];
    if (v.empty()) fail(name_ + ": empty value (" + what + ")");
    return v;
  }
  [[noreturn]] void unknown() const {
    if (positional_) fail("unexpected argument '" + name_ + "' (every option starts with --)");
    fail("unknown option '" + name_ + "'");
  }
  [[noreturn]] void fail(const std::string& msg) const {
    bad_(msg);
    std::abort();  // bad_ exits; reaching this is a bug in the program's usage-error function
  }

 private:
  int argc_;
  char** argv_;
  Bad bad_;
  int i_ = 0;
  bool positional_ = false;
  std::string name_;
  std::optional<std::string> inline_;
  std::set<std::string> seen_;
};

}  // namespace lewam::cli
