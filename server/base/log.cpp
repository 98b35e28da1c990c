// The server's log lines (log.h): format, level filter, one write per line.
#include "log.h"

#include <cstdarg>
#include <cstdio>
#include <ctime>

namespace chameleon::log {

namespace {

std::atomic<Sink> g_sink{nullptr};

std::string vformat(const char* fmt, va_list ap) {
  char small[512];
  va_list again;
  va_copy(again, ap);
  const int n = std::vsnprintf(small, sizeof small, fmt, ap);
  std::string out;
  if (n < 0) {
    out = fmt;
  } else if (size_t(n) < sizeof small) {
    out.assign(small, size_t(n));
  } else {
    out.resize(size_t(n) + 1);
    std::vsnprintf(out.data(), out.size(), fmt, again);
    out.resize(size_t(n));
  }
  va_end(again);
  return out;
}

void emit(Level l, std::string_view doc, const char* fmt, va_list ap) {
  const std::string line = format_line(std::chrono::system_clock::now(), l, doc, vformat(fmt, ap));
  if (Sink s = g_sink.load()) return s(line);
  std::fwrite(line.data(), 1, line.size(), stderr);  // stderr is unbuffered: one write(2)
}

}  // namespace

const char* level_name(Level l) {
  switch (l) {
    case Level::error: return "error";
    case Level::warn: return "warn";
    case Level::info: return "info";
    case Level::debug: return "debug";
  }
  return "info";
}

std::optional<Level> parse_level(std::string_view name) {
  for (Level l : {Level::error, Level::warn, Level::info, Level::debug})
    if (name == level_name(l)) return l;
  return std::nullopt;
}

std::string format_line(std::chrono::system_clock::time_point t, Level l, std::string_view doc,
                        std::string_view message) {
  const auto ms = std::chrono::duration_cast<std::chrono::milliseconds>(t.time_since_epoch()).count();
  const std::time_t secs = std::time_t(ms / 1000 - (ms % 1000 < 0 ? 1 : 0));
  std::tm tm{};
  gmtime_r(&secs, &tm);
  char stamp[40];
  const size_t n = std::strftime(stamp, sizeof stamp, "%Y-%m-%dT%H:%M:%S", &tm);
  char head[64];
  std::snprintf(head, sizeof head, "%.*s.%03dZ %-5s ", int(n), stamp, int(((ms % 1000) + 1000) % 1000), level_name(l));
  std::string line = head;
  if (!doc.empty()) line.append("doc=").append(doc).append(" ");
  // One event, one line: line breaks inside a message (a driver's multi-line error) become spaces.
  while (!message.empty() && (message.back() == '\n' || message.back() == '\r' || message.back() == ' '))
    message.remove_suffix(1);
  for (char c : message) line.push_back(c == '\n' || c == '\r' ? ' ' : c);
  line.push_back('\n');
  return line;
}

void set_sink(Sink sink) { g_sink.store(sink); }

void write(Level l, std::string_view doc, const char* fmt, ...) {
  if (!enabled(l)) return;
  va_list ap;
  va_start(ap, fmt);
  emit(l, doc, fmt, ap);
  va_end(ap);
}

#define CHAMELEON_LOG_AT(name, lvl)                  \
  void name(const char* fmt, ...) {                  \
    if (!enabled(lvl)) return;                       \
    va_list ap;                                      \
    va_start(ap, fmt);                               \
    emit(lvl, {}, fmt, ap);                          \
    va_end(ap);                                      \
  }                                                  \
  void name(Doc doc, const char* fmt, ...) {         \
    if (!enabled(lvl)) return;                       \
    va_list ap;                                      \
    va_start(ap, fmt);                               \
    emit(lvl, doc.id, fmt, ap);                      \
    va_end(ap);                                      \
  }
CHAMELEON_LOG_AT(error, Level::error)
CHAMELEON_LOG_AT(warn, Level::warn)
CHAMELEON_LOG_AT(info, Level::info)
CHAMELEON_LOG_AT(debug, Level::debug)
#undef CHAMELEON_LOG_AT

}  // namespace chameleon::log
