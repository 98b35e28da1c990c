// Packing benchmark (the paper's section 4.3; docs/measured.md, packing): efficiency and time of
// our packer (MaxRects best-short-side-fit with a width search), stb_rect_pack's skyline, and the
// paper's heuristic, on fixed-seed sets. Efficiency = sum of rect areas without gutters / area of
// the smallest rectangle enclosing every placed (gutter-padded) rect. Prints JSON on stdout.
//
//   bench_pack [--repeat N]
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "pack.h"

using namespace chameleon::pack;

namespace {

struct Set {
  std::string name;
  std::vector<Size> sizes;  // without gutters
};

Set lognormal(int n, unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> nd(std::log(40.0), 0.7);
  Set s{"lognormal_" + std::to_string(n), {}};
  for (int i = 0; i < n; ++i) {
    int w = std::max(1, int(std::lround(std::exp(nd(rng)))));
    int h = std::max(1, int(std::lround(std::exp(nd(rng)))));
    s.sizes.push_back({w, h});
  }
  return s;
}

Set squares(int n, int side) {
  Set s{"squares_" + std::to_string(n) + "x" + std::to_string(side), {}};
  for (int i = 0; i < n; ++i) s.sizes.push_back({side, side});
  return s;
}

Set strips(int n, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_int_distribution<int> len(150, 400), thick(3, 10);
  Set s{"strips_" + std::to_string(n), {}};
  for (int i = 0; i < n; ++i) {
    int a = len(rng), b = thick(rng);
    if (i % 2) s.sizes.push_back({a, b}); else s.sizes.push_back({b, a});
  }
  return s;
}

}  // namespace

int main(int argc, char** argv) {
  int repeat = 3;
  for (int i = 1; i < argc; ++i)
    if (!std::strcmp(argv[i], "--repeat") && i + 1 < argc) repeat = std::max(1, std::atoi(argv[++i]));

  std::vector<Set> sets;
  for (int n : {20, 100, 500, 2000}) sets.push_back(lognormal(n, 1000u + unsigned(n)));
  sets.push_back(squares(500, 40));
  sets.push_back(squares(257, 33));
  sets.push_back(strips(200, 7));

  nlohmann::json out;
  out["efficiency"] = "sum of rect areas without gutters / area of the smallest rectangle enclosing every placed rect (its outer gutter, which clamp-to-edge makes redundant, not counted)";
  out["time"] = "best of " + std::to_string(repeat) + " runs, ms, one thread";
  nlohmann::json rows = nlohmann::json::array();
  for (const Set& set : sets) {
    double content = 0;
    for (const Size& s : set.sizes) content += double(s.w) * s.h;
    for (int gutter : {0, 2}) {
      std::vector<Size> padded;
      for (const Size& s : set.sizes) padded.push_back({s.w + 2 * gutter, s.h + 2 * gutter});
      double bound = content;
      double padded_area = 0;
      for (const Size& s : padded) padded_area += double(s.w) * s.h;
      nlohmann::json row;
      row["set"] = set.name;
      row["n"] = set.sizes.size();
      row["gutter"] = gutter;
      row["content_over_padded"] = bound / padded_area;  // what the gutters alone leave
      for (Method m : {Method::MaxRects, Method::Skyline, Method::Paper}) {
        Options o;
        o.method = m;
        o.trim = gutter;
        Result r;
        double best_ms = 1e300;
        for (int k = 0; k < repeat; ++k) {
          auto t0 = std::chrono::steady_clock::now();
          r = pack(padded, o);
          double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
          best_ms = std::min(best_ms, ms);
        }
        std::string why;
        bool ok = r.ok && valid(r, padded, gutter, &why);
        nlohmann::json cell;
        cell["efficiency"] = ok ? content / (double(r.width) * r.height) : 0.0;
        cell["width"] = r.width;
        cell["height"] = r.height;
        cell["ms"] = best_ms;
        if (!ok) cell["error"] = why.empty() ? "failed" : why;
        row[method_name(m)] = cell;
      }
      rows.push_back(row);
    }
  }
  out["rows"] = rows;
  std::printf("%s\n", out.dump(1).c_str());
  return 0;
}
