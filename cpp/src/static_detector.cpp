#include "static_detector.h"

#include <algorithm>
#include <cmath>

namespace calibgraph {

void windowed_variance_norm(const double* x, std::size_t n, std::size_t half, double* out) {
  if (n == 0) return;
  double mean[3] = {0.0, 0.0, 0.0};
  for (std::size_t i = 0; i < n; ++i)
    for (int k = 0; k < 3; ++k) mean[k] += x[3 * i + k];
  for (int k = 0; k < 3; ++k) mean[k] /= static_cast<double>(n);

  // Prefix sums of centred values and their squares; the window sum is a difference.
  double s1[3] = {0.0, 0.0, 0.0}, s2[3] = {0.0, 0.0, 0.0};
  std::size_t lo = 0, hi = 0;  // current window is [lo, hi)
  for (std::size_t i = 0; i < n; ++i) {
    const std::size_t want_lo = i >= half ? i - half : 0;
    const std::size_t want_hi = std::min(n, i + half + 1);
    while (hi < want_hi) {
      for (int k = 0; k < 3; ++k) {
        const double v = x[3 * hi + k] - mean[k];
        s1[k] += v;
        s2[k] += v * v;
      }
      ++hi;
    }
    while (lo < want_lo) {
      for (int k = 0; k < 3; ++k) {
        const double v = x[3 * lo + k] - mean[k];
        s1[k] -= v;
        s2[k] -= v * v;
      }
      ++lo;
    }
    const double m = static_cast<double>(hi - lo);
    double acc = 0.0;
    for (int k = 0; k < 3; ++k) {
      // Unbiased variance; guard the tiny negative values that rounding can leave.
      const double var = m > 1.0 ? std::max(0.0, (s2[k] - s1[k] * s1[k] / m) / (m - 1.0)) : 0.0;
      acc += var * var;
    }
    out[i] = std::sqrt(acc);
  }
}

}  // namespace calibgraph
