// The server's log (README "Errors" for the error shape): one line per event on stderr, in one format,
//   2026-12-22T02:40:00.123Z info  doc=abc123 message
// (UTC time to the millisecond, the level padded to five, the document when there is one). A
// line is written with one call, so lines from different threads never interleave; a message
// under the level set (`chameleon serve --log-level`) costs one atomic load and is never
// formatted. The CLI's own output (usage, `chameleon paint`'s reports) is not a log.
#pragma once
#include <atomic>
#include <chrono>
#include <optional>
#include <string>
#include <string_view>

namespace chameleon::log {

enum class Level { error = 0, warn = 1, info = 2, debug = 3 };

namespace detail {
inline std::atomic<int> g_level{int(Level::info)};
}
inline void set_level(Level l) { detail::g_level.store(int(l), std::memory_order_relaxed); }
inline Level level() { return Level(detail::g_level.load(std::memory_order_relaxed)); }
inline bool enabled(Level l) { return int(l) <= detail::g_level.load(std::memory_order_relaxed); }

const char* level_name(Level l);                         // "error", "warn", "info", "debug"
std::optional<Level> parse_level(std::string_view name);  // one of those; nullopt otherwise

// A document id to put in a line (doc=ID).
struct Doc {
  std::string_view id;
};

// One line as written, newline included.
std::string format_line(std::chrono::system_clock::time_point t, Level l, std::string_view doc,
                        std::string_view message);

// Where lines go: stderr, or (tests) a function given each whole line.
using Sink = void (*)(std::string_view line);
void set_sink(Sink sink);  // nullptr: stderr

// printf-style; nothing is formatted when the level is off.
void write(Level l, std::string_view doc, const char* fmt, ...) __attribute__((format(printf, 3, 4)));
void error(const char* fmt, ...) __attribute__((format(printf, 1, 2)));
void warn(const char* fmt, ...) __attribute__((format(printf, 1, 2)));
void info(const char* fmt, ...) __attribute__((format(printf, 1, 2)));
void debug(const char* fmt, ...) __attribute__((format(printf, 1, 2)));
void error(Doc doc, const char* fmt, ...) __attribute__((format(printf, 2, 3)));
void warn(Doc doc, const char* fmt, ...) __attribute__((format(printf, 2, 3)));
void info(Doc doc, const char* fmt, ...) __attribute__((format(printf, 2, 3)));
void debug(Doc doc, const char* fmt, ...) __attribute__((format(printf, 2, 3)));

}  // namespace chameleon::log
