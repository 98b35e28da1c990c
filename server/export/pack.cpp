#include "pack.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <numeric>

#define STB_RECT_PACK_IMPLEMENTATION
#define STBRP_STATIC
#include <stb/stb_rect_pack.h>

namespace chameleon::pack {

namespace {

// Bounds the width search (free-rect visits over all passes; ~0.3 s on one 2020s core).
constexpr uint64_t kWorkBudget = 200'000'000;
constexpr int kUnbounded = 1 << 28;

struct FR {
  int x, y, w, h;
};

inline bool contains(const FR& a, const FR& b) {  // a contains b
  return b.x >= a.x && b.y >= a.y && b.x + b.w <= a.x + a.w && b.y + b.h <= a.y + a.h;
}
inline bool intersects(const FR& a, const FR& b) {
  return a.x < b.x + b.w && b.x < a.x + a.w && a.y < b.y + b.h && b.y < a.y + a.h;
}

// MaxRects bin with best-short-side-fit. Pruning checks only the rects a split created against
// all others: an untouched free rect cannot lie inside a piece of another free rect, because the
// list never holds a rect contained in another.
class MaxRectsBin {
 public:
  MaxRectsBin(int w, int h) { free_.push_back({0, 0, w, h}); }

  // Finds the best position for w x h (and h x w when rotate); false when nothing fits.
  bool find(int w, int h, bool rotate, FR& out, bool& rotated, int heur = 0, long* score = nullptr) const {
    long best_short = std::numeric_limits<long>::max(), best_long = best_short;
    bool found = false;
    work_ += free_.size();
    for (const FR& f : free_) {
      if (f.w >= w && f.h >= h) {
        long s = std::min(f.w - w, f.h - h), l = std::max(f.w - w, f.h - h);
        if (heur == 1) { l = s; s = long(f.w) * f.h - long(w) * h; }
        else if (heur == 2) std::swap(s, l);
        if (s < best_short || (s == best_short && l < best_long)) {
          best_short = s; best_long = l; out = {f.x, f.y, w, h}; rotated = false; found = true;
        }
      }
      if (rotate && w != h && f.w >= h && f.h >= w) {
        long s = std::min(f.w - h, f.h - w), l = std::max(f.w - h, f.h - w);
        if (heur == 1) { l = s; s = long(f.w) * f.h - long(w) * h; }
        else if (heur == 2) std::swap(s, l);
        if (s < best_short || (s == best_short && l < best_long)) {
          best_short = s; best_long = l; out = {f.x, f.y, h, w}; rotated = true; found = true;
        }
      }
    }
    if (score) *score = best_short;
    return found;
  }

  // Grows the bin downwards by dh: free rects touching the bottom extend, and a full-width strip is
  // added unless one of them already spans the width. No new containment can arise otherwise.
  void grow(int bin_w, int old_h, int dh) {
    bool full = false;
    for (FR& f : free_) {
      if (f.y + f.h == old_h) {
        f.h += dh;
        if (f.x == 0 && f.w == bin_w) full = true;
      }
    }
    if (!full) free_.push_back({0, old_h, bin_w, dh});
  }

  // The least growth that lets w x h (or h x w) fit at the bottom; INT_MAX when none.
  int needed_growth(int bin_w, int bin_h, int w, int h, bool rotate) const {
    int best = std::numeric_limits<int>::max();
    auto consider = [&](int fw, int fh, int ww, int hh) {
      if (fw >= ww && hh > fh) best = std::min(best, hh - fh);
    };
    for (const FR& f : free_) {
      if (f.y + f.h != bin_h) continue;
      consider(f.w, f.h, w, h);
      if (rotate) consider(f.w, f.h, h, w);
    }
    consider(bin_w, 0, w, h);
    if (rotate) consider(bin_w, 0, h, w);
    return best;
  }

  void place(const FR& u) {
    fresh_.clear();
    work_ += free_.size();
    for (size_t i = 0; i < free_.size();) {
      const FR f = free_[i];
      if (!intersects(f, u)) { ++i; continue; }
      free_[i] = free_.back();
      free_.pop_back();
      if (u.y > f.y) fresh_.push_back({f.x, f.y, f.w, u.y - f.y});
      if (u.y + u.h < f.y + f.h) fresh_.push_back({f.x, u.y + u.h, f.w, f.y + f.h - (u.y + u.h)});
      if (u.x > f.x) fresh_.push_back({f.x, f.y, u.x - f.x, f.h});
      if (u.x + u.w < f.x + f.w) fresh_.push_back({u.x + u.w, f.y, f.x + f.w - (u.x + u.w), f.h});
    }
    // Prune the fresh pieces: drop one contained in an old rect or in another fresh piece.
    std::vector<char> dead(fresh_.size(), 0);
    for (size_t i = 0; i < fresh_.size(); ++i) {
      for (size_t j = 0; j < fresh_.size() && !dead[i]; ++j) {
        if (i == j || dead[j]) continue;
        if (contains(fresh_[j], fresh_[i])) dead[i] = 1;
      }
      if (dead[i]) continue;
      for (const FR& f : free_) {
        if (contains(f, fresh_[i])) { dead[i] = 1; break; }
      }
    }
    for (size_t i = 0; i < fresh_.size(); ++i)
      if (!dead[i]) free_.push_back(fresh_[i]);
    work_ += fresh_.size() * free_.size();
  }

  // Free rects visited so far: a deterministic measure of time spent.
  mutable uint64_t work_ = 0;

 private:
  std::vector<FR> free_;
  std::vector<FR> fresh_;
};

void finish(Result& r) {
  r.width = r.height = 0;
  for (const Placement& p : r.rects) {
    r.width = std::max(r.width, p.x + p.w);
    r.height = std::max(r.height, p.y + p.h);
  }
}

int next_pow2(int v) {
  int p = 1;
  while (p < v) p <<= 1;
  return p;
}

std::vector<int> sorted_order(const std::vector<Size>& sizes) {
  std::vector<int> order(sizes.size());
  std::iota(order.begin(), order.end(), 0);
  // Longer side first, then shorter side: Jylänki's -DESCLS order.
  std::stable_sort(order.begin(), order.end(), [&](int a, int b) {
    int la = std::max(sizes[a].w, sizes[a].h), lb = std::max(sizes[b].w, sizes[b].h);
    if (la != lb) return la > lb;
    return std::min(sizes[a].w, sizes[a].h) > std::min(sizes[b].w, sizes[b].h);
  });
  return order;
}

double total_area(const std::vector<Size>& sizes) {
  double a = 0;
  for (const Size& s : sizes) a += double(s.w) * s.h;
  return a;
}

}  // namespace

const char* method_name(Method m) {
  switch (m) {
    case Method::MaxRects: return "maxrects_bssf";
    case Method::Skyline: return "stb_skyline_bf";
    case Method::Paper: return "paper_heuristic";
  }
  return "?";
}

Result maxrects_fixed(const std::vector<Size>& sizes, int bin_w, int bin_h, bool allow_rotate,
                      int lookahead, int heuristic) {
  Result r;
  r.rects.resize(sizes.size());
  const bool grow = bin_h <= 0;
  if (grow) bin_h = std::max(1, int(total_area(sizes) / bin_w));
  MaxRectsBin bin(bin_w, bin_h);
  std::vector<int> order = sorted_order(sizes);
  for (size_t k = 0; k < order.size(); ++k) {
    if (lookahead > 1) {
      // Lookahead: of the next lookahead rects, take the one whose best position fits tightest.
      long best = std::numeric_limits<long>::max();
      size_t pick = k;
      for (size_t j = k; j < std::min(order.size(), k + size_t(lookahead)); ++j) {
        FR at{}; bool rot = false; long sc = 0;
        if (bin.find(sizes[order[j]].w, sizes[order[j]].h, allow_rotate, at, rot, heuristic, &sc) && sc < best) { best = sc; pick = j; }
      }
      std::swap(order[k], order[pick]);
    }
    int i = order[k];
    FR at{};
    bool rot = false;
    if (!bin.find(sizes[i].w, sizes[i].h, allow_rotate, at, rot, heuristic)) {
      r.work = bin.work_;
      if (!grow) return r;
      int dh = bin.needed_growth(bin_w, bin_h, sizes[i].w, sizes[i].h, allow_rotate);
      if (dh == std::numeric_limits<int>::max()) return r;
      bin.grow(bin_w, bin_h, dh);
      bin_h += dh;
      if (!bin.find(sizes[i].w, sizes[i].h, allow_rotate, at, rot, heuristic)) return r;
    }
    bin.place(at);
    r.rects[i] = {at.x, at.y, at.w, at.h, rot};
  }
  r.work = bin.work_;
  r.ok = true;
  finish(r);
  return r;
}

Result skyline_fixed(const std::vector<Size>& sizes, int bin_w, int bin_h, bool allow_rotate) {
  Result r;
  r.rects.resize(sizes.size());
  if (sizes.empty()) { r.ok = true; return r; }
  std::vector<stbrp_rect> rects(sizes.size());
  for (size_t i = 0; i < sizes.size(); ++i) {
    bool rot = allow_rotate && sizes[i].w > sizes[i].h;  // stand every rect up (tall)
    rects[i].id = int(i);
    rects[i].w = rot ? sizes[i].h : sizes[i].w;
    rects[i].h = rot ? sizes[i].w : sizes[i].h;
    r.rects[i].rotated = rot;
  }
  std::vector<stbrp_node> nodes(size_t(bin_w) + 1);
  stbrp_context ctx;
  stbrp_init_target(&ctx, bin_w, bin_h > 0 ? bin_h : kUnbounded, nodes.data(), int(nodes.size()));
  stbrp_setup_heuristic(&ctx, STBRP_HEURISTIC_Skyline_BF_sortHeight);
  int all = stbrp_pack_rects(&ctx, rects.data(), int(rects.size()));
  if (!all) return r;
  for (const stbrp_rect& q : rects) {
    Placement& p = r.rects[size_t(q.id)];
    p.x = q.x; p.y = q.y; p.w = q.w; p.h = q.h;
  }
  r.ok = true;
  finish(r);
  return r;
}

Result paper_heuristic(const std::vector<Size>& sizes) {
  Result r;
  r.rects.resize(sizes.size());
  r.ok = true;
  if (sizes.empty()) return r;
  // Rotate to tall, sort by height (tallest first).
  std::vector<int> order(sizes.size());
  std::iota(order.begin(), order.end(), 0);
  int widest = 0;
  for (size_t i = 0; i < sizes.size(); ++i) {
    Placement& p = r.rects[i];
    p.rotated = sizes[i].w > sizes[i].h;
    p.w = p.rotated ? sizes[i].h : sizes[i].w;
    p.h = p.rotated ? sizes[i].w : sizes[i].h;
    widest = std::max(widest, p.w);
  }
  std::stable_sort(order.begin(), order.end(),
                   [&](int a, int b) { return r.rects[a].h > r.rects[b].h; });
  // Side of the target square: 1.2 sqrt(total area).
  int L = std::max(widest, int(std::ceil(1.2 * std::sqrt(total_area(sizes)))));
  // Fold the row back and forth (left to right, then right to left, ...) and push each rect up
  // until it touches what is above it.
  std::vector<int> sky(size_t(L), 0);
  bool ltr = true;
  int cursor = 0;  // next free x (ltr) or the right edge still free (rtl)
  for (int i : order) {
    Placement& p = r.rects[i];
    if (ltr && cursor + p.w > L) { ltr = false; cursor = L; }
    else if (!ltr && cursor - p.w < 0) { ltr = true; cursor = 0; }
    p.x = ltr ? cursor : cursor - p.w;
    cursor = ltr ? cursor + p.w : cursor - p.w;
    int y = 0;
    for (int x = p.x; x < p.x + p.w; ++x) y = std::max(y, sky[size_t(x)]);
    p.y = y;
    for (int x = p.x; x < p.x + p.w; ++x) sky[size_t(x)] = y + p.h;
  }
  finish(r);
  return r;
}

Result pack(const std::vector<Size>& sizes, const Options& o) {
  Result best;
  if (sizes.empty()) {
    best.ok = true;
    return best;
  }
  const int t = std::max(0, o.trim);
  // Shifts by -trim, reports the trimmed size, and applies the power-of-two / max-side rules.
  auto finalize = [&](Result r, int bin_w, int bin_h) {
    if (o.power_of_two) { r.width = bin_w; r.height = bin_h; }
    for (Placement& p : r.rects) { p.x -= t; p.y -= t; }
    r.width = std::max(1, r.width - 2 * t);
    r.height = std::max(1, r.height - 2 * t);
    if (o.power_of_two) { r.width = next_pow2(r.width); r.height = next_pow2(r.height); }
    if (o.max_side > 0 && (r.width > o.max_side || r.height > o.max_side)) r.ok = false;
    return r;
  };
  if (o.method == Method::Paper) return finalize(paper_heuristic(sizes), 0, 0);

  auto attempt = [&](int w, int h, int look, int heur) {
    return o.method == Method::MaxRects ? maxrects_fixed(sizes, w, h, o.allow_rotate, look, heur)
                                        : skyline_fixed(sizes, w, h, o.allow_rotate);
  };
  const double area = total_area(sizes);
  const double n = double(sizes.size());
  int min_w = 1, min_h = 1;  // the narrowest bin that can take every rect
  for (const Size& s : sizes) {
    min_w = std::max(min_w, o.allow_rotate ? std::min(s.w, s.h) : s.w);
    min_h = std::max(min_h, o.allow_rotate ? std::min(s.w, s.h) : s.h);
  }
  double best_area = std::numeric_limits<double>::infinity();
  auto consider = [&](Result r, int bw, int bh) {
    if (!r.ok) return;
    r = finalize(std::move(r), bw, bh);
    if (!r.ok) return;
    double a = double(r.width) * r.height;
    if (a < best_area || (a == best_area && std::max(r.width, r.height) < std::max(best.width, best.height))) {
      best_area = a;
      best = std::move(r);
    }
  };
  // Lookahead costs ~n^2 * k per pass: wide for small sets, narrow for large ones (bounded time).
  const int look = o.method == Method::MaxRects && n <= 1000 ? std::clamp(int(64.0 * (500.0 / n) * (500.0 / n)), 8, 64) : 0;

  if (o.power_of_two) {
    // Power-of-two bins (plus the trimmed border) in increasing area; the first that takes all.
    int cap = o.max_side > 0 ? o.max_side : (1 << 15);
    std::vector<std::pair<int, int>> bins;
    for (int w = 1; w <= cap; w <<= 1)
      for (int h = std::max(1, w / 4); h <= std::min(cap, w * 4); h <<= 1)
        if (double(w + 2 * t) * (h + 2 * t) >= area && w + 2 * t >= min_w && h + 2 * t >= min_h)
          bins.push_back({w, h});
    std::stable_sort(bins.begin(), bins.end(), [](auto a, auto b) {
      double aa = double(a.first) * a.second, bb = double(b.first) * b.second;
      if (aa != bb) return aa < bb;
      return std::abs(a.first - a.second) < std::abs(b.first - b.second);
    });
    for (auto [w, h] : bins) {
      if (std::isfinite(best_area) && double(w) * h > best_area) break;
      for (int v = 0; v < 2 && !(std::isfinite(best_area) && double(w) * h >= best_area); ++v)
        consider(attempt(w + 2 * t, h + 2 * t, v ? 0 : look, v ? 2 : 0), w, h);
    }
    best.ok = std::isfinite(best_area);
    return best;
  }

  // Widths around sqrt(area); the bin grows downwards as needed. Two variants per width (lookahead
  // with best short side fit, plain best long side fit); keep the smallest trimmed area.
  const double side = std::sqrt(area);
  static const double kFactors[] = {1.0, 0.95, 1.05, 0.9, 1.1, 1.15, 0.85, 1.2, 1.25, 0.8, 1.3, 1.4};
  uint64_t work = 0;
  for (double f : kFactors) {
    if (work > kWorkBudget) break;
    int w = std::max(min_w, int(std::ceil(side * f)));
    if (o.max_side > 0) w = std::min(w, o.max_side + 2 * t);
    if (w < min_w) continue;
    if (o.method != Method::MaxRects) {
      consider(attempt(w, 0, 0, 0), 0, 0);
      break;  // the skyline is measured at one width
    }
    for (int v = 0; v < 2 && work <= kWorkBudget; ++v) {
      Result r = attempt(w, 0, v ? 0 : look, v ? 2 : 0);
      work += r.work;
      consider(std::move(r), 0, 0);
    }
  }
  if (!std::isfinite(best_area) && o.max_side > 0) {
    int b = o.max_side + 2 * t;
    consider(attempt(b, b, look, 0), 0, 0);
    if (!std::isfinite(best_area)) consider(attempt(b, b, 0, 2), 0, 0);
  }
  best.ok = std::isfinite(best_area);
  return best;
}

bool valid(const Result& r, const std::vector<Size>& sizes, int trim, std::string* why) {
  auto fail = [&](std::string s) { if (why) *why = std::move(s); return false; };
  if (r.rects.size() != sizes.size()) return fail("count mismatch");
  std::vector<FR> rs;
  for (size_t i = 0; i < sizes.size(); ++i) {
    const Placement& p = r.rects[i];
    int ew = p.rotated ? sizes[i].h : sizes[i].w, eh = p.rotated ? sizes[i].w : sizes[i].h;
    if (p.w != ew || p.h != eh) return fail("size mismatch at " + std::to_string(i));
    if (p.x < -trim || p.y < -trim || p.x + p.w > r.width + trim || p.y + p.h > r.height + trim)
      return fail("outside at " + std::to_string(i));
    rs.push_back({p.x, p.y, p.w, p.h});
  }
  // Sweep by x to find overlaps in O(n log n + k).
  std::vector<int> order(rs.size());
  std::iota(order.begin(), order.end(), 0);
  std::sort(order.begin(), order.end(), [&](int a, int b) { return rs[a].x < rs[b].x; });
  for (size_t a = 0; a < order.size(); ++a) {
    const FR& A = rs[order[a]];
    for (size_t b = a + 1; b < order.size() && rs[order[b]].x < A.x + A.w; ++b) {
      if (A.w > 0 && A.h > 0 && rs[order[b]].w > 0 && rs[order[b]].h > 0 && intersects(A, rs[order[b]]))
        return fail("overlap " + std::to_string(order[a]) + " " + std::to_string(order[b]));
    }
  }
  return true;
}

}  // namespace chameleon::pack
