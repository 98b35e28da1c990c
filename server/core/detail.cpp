#include "detail.h"

#include <algorithm>
#include <cmath>

namespace chameleon {

Detail metric_of(const glm::mat2& m) {
  // glm is column-major: m[0], m[1] are the images of the two parameter directions.
  return {glm::dot(m[0], m[0]), glm::dot(m[0], m[1]), glm::dot(m[1], m[1])};
}

Detail intersect(const Detail& a, const Detail& b) {
  if (a.empty()) return b;
  if (b.empty()) return a;
  // Whiten by a = L L^T (Cholesky; a tiny ridge keeps a rank-one metric factorable), take the
  // eigenbasis Q of C = L^-1 b L^-T, keep the larger of 1 and C's eigenvalue on each axis:
  // result = L Q diag(max(1, λ)) Q^T L^T.
  const double ridge = 1e-9 * (double(a.xx) + double(a.yy) + double(b.xx) + double(b.yy));
  const double a11 = double(a.xx) + ridge, a12 = a.xy, a22 = double(a.yy) + ridge;
  const double l11 = std::sqrt(a11), l21 = a12 / l11;
  const double l22 = std::sqrt(std::max(a22 - l21 * l21, ridge));
  // Li = L^-1 (lower triangular).
  const double i11 = 1.0 / l11, i21 = -l21 / (l11 * l22), i22 = 1.0 / l22;
  // C = Li b Li^T.
  const double b11 = b.xx, b12 = b.xy, b22 = b.yy;
  const double c11 = i11 * i11 * b11;
  const double c12 = i11 * (i21 * b11 + i22 * b12);
  const double c22 = i21 * i21 * b11 + 2.0 * i21 * i22 * b12 + i22 * i22 * b22;
  const double m = 0.5 * (c11 + c22), d = std::sqrt(0.25 * (c11 - c22) * (c11 - c22) + c12 * c12);
  const double lam1 = std::max(1.0, m + d), lam2 = std::max(1.0, m - d);
  // Unit eigenvector of the larger eigenvalue (the other is its perpendicular).
  double vx = 1.0, vy = 0.0;
  if (d > 1e-12 * std::max(1.0, std::abs(m))) {
    const double ex = c12, ey = (m + d) - c11, fx = (m + d) - c22, fy = c12;
    if (ex * ex + ey * ey >= fx * fx + fy * fy) vx = ex, vy = ey;
    else vx = fx, vy = fy;
    const double n = std::sqrt(vx * vx + vy * vy);
    vx /= n, vy /= n;
  }
  // D = Q diag(lam) Q^T, then result = L D L^T.
  const double d11 = lam1 * vx * vx + lam2 * vy * vy;
  const double d12 = (lam1 - lam2) * vx * vy;
  const double d22 = lam1 * vy * vy + lam2 * vx * vx;
  // L = [[l11, 0], [l21, l22]].
  const double r11 = l11 * l11 * d11;
  const double r12 = l11 * (l21 * d11 + l22 * d12);
  const double r22 = l21 * l21 * d11 + 2.0 * l21 * l22 * d12 + l22 * l22 * d22;
  return {float(r11), float(r12), float(r22)};
}

glm::vec2 screen_density(const Detail& k, const glm::mat2& s) {
  if (k.empty()) return glm::vec2(0.0f);
  const float det = glm::determinant(s);
  if (!(std::abs(det) > 0.0f)) return glm::vec2(-1.0f);
  // M = S^-T K S^-1: the requirement in texels² per screen pixel².
  const glm::mat2 si = glm::inverse(s);
  const glm::mat2 kk(k.xx, k.xy, k.xy, k.yy);
  const glm::mat2 m = glm::transpose(si) * kk * si;
  const double a = std::max(0.0f, m[0][0]), c = std::max(0.0f, m[1][1]);
  const double b = std::abs(0.5 * (double(m[0][1]) + double(m[1][0])));
  // The smallest diag(sx², sy²) >= M (in the PSD order) by area sx sy: sx² = a + |b| sqrt(a / c),
  // sy² = c + |b| sqrt(c / a) (minimises (a + u)(c + v) subject to u v = b²).
  if (a <= 0.0 || c <= 0.0) return {float(std::sqrt(a)), float(std::sqrt(c))};
  return {float(std::sqrt(a + b * std::sqrt(a / c))), float(std::sqrt(c + b * std::sqrt(c / a)))};
}

}  // namespace chameleon
