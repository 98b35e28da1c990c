// Rectangle packing for the export atlas (the paper's section 4.3 and the packer it leaves for
// later). Works on plain sizes: the caller adds gutters to the sizes it passes in.
//
//   - MaxRects (J. Jylänki, "A Thousand Ways to Pack the Bin", 2010): best-short-side-fit with the
//     free-rectangle split and prune; our default. Searches a few bin widths (or power-of-two bins)
//     and keeps the smallest enclosing area.
//   - Skyline: stb_rect_pack (Debian libstb-dev), best-fit, sorted by height; measured alongside.
//   - Paper: the paper's heuristic (rotate to tall, sort by height, fold the row into a square of
//     side 1.2 sqrt(A), push each rect up); the baseline.
#pragma once
#include <cstdint>
#include <string>
#include <vector>

namespace chameleon::pack {

struct Size {
  int w = 0, h = 0;
};

// Where one input rect went. w, h are as placed (swapped when rotated). A rotated rect is turned
// 90 degrees clockwise: its texel (i, j) (of an input w x h) lands at (h - 1 - j, i) of the placed one.
struct Placement {
  int x = 0, y = 0, w = 0, h = 0;
  bool rotated = false;
};

enum class Method { MaxRects, Skyline, Paper };
const char* method_name(Method m);

struct Options {
  Method method = Method::MaxRects;
  bool allow_rotate = true;
  bool power_of_two = false;  // width and height of the bin must be powers of two
  int max_side = 0;           // > 0: the result must fit max_side x max_side, else fails
  // Border the caller may cut off the enclosing rectangle on every side (the gutter: with
  // clamp-to-edge sampling the image edge repeats itself). Placements come back shifted by -trim
  // (so x, y may be -trim) and width / height exclude it.
  int trim = 0;
};

struct Result {
  bool ok = false;
  int width = 0, height = 0;          // the smallest rectangle enclosing every placed rect, less
                                      // the trim (rounded up to powers of two when asked)
  std::vector<Placement> rects;       // in input order
  uint64_t work = 0;                  // free rects visited (MaxRects): a deterministic cost
};

// Packs every rect (sizes > 0). Fails (ok = false) only when max_side is set and cannot be met.
Result pack(const std::vector<Size>& sizes, const Options& options);

// Single attempts, exposed for the benchmark and tests; ok = false when a rect does not fit.
// MaxRects in a bin_w x bin_h bin, rects taken longest side first. bin_h <= 0: the bin starts at
// area / bin_w and grows downwards whenever a rect does not fit (one pass per width). lookahead
// > 1: of the next `lookahead` rects, place first the one that fits tightest (a cheap form of
// Jylänki's global choice). heuristic 0: best short side fit, 1: best area fit, 2: best long side.
Result maxrects_fixed(const std::vector<Size>& sizes, int bin_w, int bin_h, bool allow_rotate,
                      int lookahead = 0, int heuristic = 0);
Result skyline_fixed(const std::vector<Size>& sizes, int bin_w, int bin_h, bool allow_rotate);
Result paper_heuristic(const std::vector<Size>& sizes);

// True when no two placements overlap and all lie in [-trim, width + trim) x [-trim, height + trim).
bool valid(const Result& r, const std::vector<Size>& sizes, int trim = 0, std::string* why = nullptr);

}  // namespace chameleon::pack
