#include "gyro_integration.h"

#include <Eigen/Core>
#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <thread>
#include <vector>
#include <unsupported/Eigen/AutoDiff>

namespace calibgraph {
namespace {

// Forward-mode dual numbers with a fixed number of derivatives: 9 (T with 3 terms) or 12 (6 terms).
template <int N>
using Dual = Eigen::AutoDiffScalar<Eigen::Matrix<double, N, 1>>;

template <typename S>
using Vec3 = Eigen::Matrix<S, 3, 1>;
template <typename S>
using Mat3 = Eigen::Matrix<S, 3, 3>;
template <typename S>
using Quat = Eigen::Matrix<S, 4, 1>;  // [w, x, y, z]

template <typename S>
Quat<S> kinematics(const Quat<S>& q, const Vec3<S>& w) {
  // 1/2 q (x) (0, w), Hamilton product
  Quat<S> d;
  d[0] = S(0.5) * (-q[1] * w[0] - q[2] * w[1] - q[3] * w[2]);
  d[1] = S(0.5) * (q[0] * w[0] + q[2] * w[2] - q[3] * w[1]);
  d[2] = S(0.5) * (q[0] * w[1] - q[1] * w[2] + q[3] * w[0]);
  d[3] = S(0.5) * (q[0] * w[2] + q[1] * w[1] - q[2] * w[0]);
  return d;
}

template <typename S>
Mat3<S> rotation(const Quat<S>& q) {
  const S w = q[0], x = q[1], y = q[2], z = q[3];
  Mat3<S> R;
  R << S(1) - S(2) * (y * y + z * z), S(2) * (x * y - w * z), S(2) * (x * z + w * y),
      S(2) * (x * y + w * z), S(1) - S(2) * (x * x + z * z), S(2) * (y * z - w * x),
      S(2) * (x * z - w * y), S(2) * (y * z + w * x), S(1) - S(2) * (x * x + y * y);
  return R;
}

template <typename S>
struct Calibration {
  Mat3<S> TK;
  Vec3<S> b;
  Vec3<S> rate(const double* raw) const {
    Vec3<S> d;
    for (int k = 0; k < 3; ++k) d[k] = S(raw[k]) - b[k];
    return TK * d;
  }
};

template <typename S>
Calibration<S> calibration(const S* theta, const double* basis, std::size_t m) {
  Mat3<S> T = Mat3<S>::Identity();
  for (std::size_t k = 0; k < m; ++k)
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) {
        const double c = basis[9 * k + 3 * i + j];
        if (c != 0.0) T(i, j) += S(c) * theta[k];
      }
  Calibration<S> cal;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) cal.TK(i, j) = T(i, j) * theta[m + j];
  for (int k = 0; k < 3; ++k) cal.b[k] = theta[m + 3 + k];
  return cal;
}

// One RK4 step over [t_k, t_k + h] with the rate w0 at its start, wm at its middle and w1 at its end.
template <typename S>
Quat<S> rk4_step(const Quat<S>& q, const Vec3<S>& w0, const Vec3<S>& wm, const Vec3<S>& w1, double h) {
  const S hs(h);
  const Quat<S> k1 = kinematics<S>(q, w0);
  const Quat<S> k2 = kinematics<S>(q + k1 * (hs * S(0.5)), wm);
  const Quat<S> k3 = kinematics<S>(q + k2 * (hs * S(0.5)), wm);
  const Quat<S> k4 = kinematics<S>(q + k3 * hs, w1);
  Quat<S> next = q + (k1 + k2 * S(2) + k3 * S(2) + k4) * (hs / S(6));
  using std::sqrt;
  const S norm = sqrt(next.squaredNorm());
  return next / norm;
}

// The rate at the middle of [t_k, t_{k+1}] from the rates w[0..3] at samples k - 1 .. k + 2: the
// cubic through them (Lagrange weights on the samples' own times), or the mean of w[1] and w[2]
// where the recording has no sample k - 1 or k + 2. The linear rate (Tedaldi et al.) leaves an
// error of h^2 w'' / 8 at the middle, which for fast turns about a swinging axis at 100 Hz biased
// the scales beyond their sigma; the cubic's is O(h^4).
template <typename S>
Vec3<S> mid_rate(const double* t, std::int64_t k, std::int64_t n, const Vec3<S> (&w)[4]) {
  if (k < 1 || k + 2 >= n) return (w[1] + w[2]) * S(0.5);
  const double x = 0.5 * (t[k] + t[k + 1]);
  Vec3<S> out = Vec3<S>::Zero();
  for (int j = 0; j < 4; ++j) {
    double c = 1.0;
    for (int i = 0; i < 4; ++i)
      if (i != j) c *= (x - t[k - 1 + i]) / (t[k - 1 + j] - t[k - 1 + i]);
    out += w[j] * S(c);
  }
  return out;
}

// Integrate the calibrated rate over samples [first, last] of a recording of n samples, each
// sample's rate computed once (a window of four slides along), calling visit(k, q) at every
// sample k with q = R(first -> k) (the identity at k = first).
template <typename S, typename Visit>
void integrate_span(const double* t, const double* raw, std::int64_t n, std::int64_t first, std::int64_t last,
                    const Calibration<S>& cal, Visit&& visit) {
  Quat<S> q(S(1), S(0), S(0), S(0));
  auto rate = [&](std::int64_t k) { return k >= 0 && k < n ? cal.rate(raw + 3 * k) : Vec3<S>(Vec3<S>::Zero()); };
  Vec3<S> w[4] = {rate(first - 1), rate(first), rate(first + 1), rate(first + 2)};
  visit(first, q);
  for (std::int64_t k = first; k < last; ++k) {
    q = rk4_step<S>(q, w[1], mid_rate<S>(t, k, n, w), w[2], t[k + 1] - t[k]);
    visit(k + 1, q);
    w[0] = w[1], w[1] = w[2], w[2] = w[3], w[3] = rate(k + 3);
  }
}

// The map M of a pair, u_{i+1} = M u_i, for the gravity directions u_i, u_{i+1} averaged over
// spans of the poses: the rate is integrated once from `first` (Q_k = R(first -> k), Q_first = I)
// to `last`, and M = mean_{l in [end, last]} Q_l^T (mean_{k in [first, begin]} Q_k^T)^-1. With
// first = begin and last = end (the poses' own orientation taken as their mean) it is R(q)^T of
// the gap; with the poses' whole spans, a pose's motion within itself (a hand's tremor) is
// carried through instead of taken as noise.
template <typename S>
Mat3<S> pair_map(const double* t, const double* raw, std::int64_t n, std::int64_t first, std::int64_t begin,
                 std::int64_t end, std::int64_t last, const Calibration<S>& cal) {
  Mat3<S> mean_a = Mat3<S>::Zero(), mean_b = Mat3<S>::Zero();
  integrate_span<S>(t, raw, n, first, last, cal, [&](std::int64_t k, const Quat<S>& q) {
    if (k > begin && k < end) return;  // the gap
    const Mat3<S> Rt = rotation<S>(q).transpose();
    if (k <= begin) mean_a += Rt;
    if (k >= end) mean_b += Rt;
  });
  mean_a /= S(double(begin - first + 1));
  mean_b /= S(double(last - end + 1));
  if (first == begin) return mean_b;  // mean_a is the identity
  return mean_b * mean_a.inverse();
}

template <int N>
void pair_jacobians(const double* t, const double* raw, std::int64_t n, const std::int64_t* first,
                    const std::int64_t* begin, const std::int64_t* end, const std::int64_t* last, std::size_t pairs,
                    const double* u0, const double* u1, const double* theta, const double* basis, std::size_t m,
                    double* r, double* jac, double* rot) {
  using D = Dual<N>;
  D th[N];
  for (int k = 0; k < N; ++k) th[k] = D(theta[k], N, k);
  const Calibration<D> cal = calibration<D>(th, basis, m);
  for (std::size_t p = 0; p < pairs; ++p) {
    const Mat3<D> M = pair_map<D>(t, raw, n, first[p], begin[p], end[p], last[p], cal);
    for (int i = 0; i < 3; ++i) {
      D acc(-u1[3 * p + i]);
      for (int j = 0; j < 3; ++j) acc += M(i, j) * u0[3 * p + j];  // (M u0)_i
      r[3 * p + i] = acc.value();
      for (int k = 0; k < N; ++k) jac[(3 * p + i) * N + k] = acc.derivatives()[k];
    }
    if (rot != nullptr)
      for (int i = 0; i < 9; ++i) rot[9 * p + i] = M(i % 3, i / 3).value();  // M^T: R(q) for plain pairs
  }
}

}  // namespace

namespace {

void serial_pair_residuals(const double* t, const double* raw, std::int64_t n, const std::int64_t* first,
                           const std::int64_t* begin, const std::int64_t* end, const std::int64_t* last, std::size_t pairs, const double* u0, const double* u1,
                           const double* theta, const double* basis, std::size_t m, double* r, double* jac,
                           double* rot) {
  const std::size_t np = m + 6;  // 9 or 12 (checked by the binding)
  if (jac == nullptr) {
    const Calibration<double> cal = calibration<double>(theta, basis, m);
    for (std::size_t p = 0; p < pairs; ++p) {
      const Mat3<double> M = pair_map<double>(t, raw, n, first[p], begin[p], end[p], last[p], cal);
      const Vec3<double> a(u0[3 * p], u0[3 * p + 1], u0[3 * p + 2]);
      const Vec3<double> res = M * a - Vec3<double>(u1[3 * p], u1[3 * p + 1], u1[3 * p + 2]);
      for (int i = 0; i < 3; ++i) r[3 * p + i] = res[i];
      if (rot != nullptr)
        for (int i = 0; i < 9; ++i) rot[9 * p + i] = M(i % 3, i / 3);
    }
    return;
  }
  if (np == 12) {
    pair_jacobians<12>(t, raw, n, first, begin, end, last, pairs, u0, u1, theta, basis, m, r, jac, rot);
  } else {
    pair_jacobians<9>(t, raw, n, first, begin, end, last, pairs, u0, u1, theta, basis, m, r, jac, rot);
  }
}

}  // namespace

void gyro_pair_residuals(const double* t, const double* raw, std::size_t samples, const std::int64_t* first,
                         const std::int64_t* begin, const std::int64_t* end, const std::int64_t* last,
                         std::size_t pairs, const double* u0, const double* u1, const double* theta,
                         const double* basis, std::size_t m, double* r, double* jac, double* rot) {
  // Pairs are independent: split them over the cores, by integration steps, when there is enough work.
  const auto n = static_cast<std::int64_t>(samples);
  std::int64_t steps = 0;
  for (std::size_t p = 0; p < pairs; ++p) steps += last[p] - first[p];
  const unsigned cores = std::max(1u, std::min(4u, std::thread::hardware_concurrency()));
  const std::int64_t per_step_work = jac != nullptr ? 4000 : 40000;  // steps worth a thread
  const unsigned workers = static_cast<unsigned>(
      std::max<std::int64_t>(1, std::min<std::int64_t>(cores, steps / per_step_work)));
  if (workers <= 1 || pairs < 2) {
    serial_pair_residuals(t, raw, n, first, begin, end, last, pairs, u0, u1, theta, basis, m, r, jac, rot);
    return;
  }
  const std::size_t np = m + 6;
  std::vector<std::thread> threads;
  std::size_t start = 0;
  std::int64_t done = 0;
  for (unsigned w = 0; w < workers && start < pairs; ++w) {
    std::size_t stop = start;
    const std::int64_t target = steps * (w + 1) / workers;
    while (stop < pairs && (done < target || stop == start)) done += last[stop] - first[stop], ++stop;
    if (w + 1 == workers) stop = pairs;
    const std::size_t count = stop - start;
    threads.emplace_back(serial_pair_residuals, t, raw, n, first + start, begin + start, end + start, last + start,
                         count, u0 + 3 * start, u1 + 3 * start, theta, basis, m, r + 3 * start,
                         jac != nullptr ? jac + 3 * np * start : nullptr, rot != nullptr ? rot + 9 * start : nullptr);
    start = stop;
  }
  for (auto& thread : threads) thread.join();
}

void integrate_attitude(const double* t, const double* raw, std::size_t n, const double* theta,
                        const double* basis, std::size_t m, double* q_out) {
  if (n == 0) return;
  const Calibration<double> cal = calibration<double>(theta, basis, m);
  const auto count = static_cast<std::int64_t>(n);
  integrate_span<double>(t, raw, count, 0, count - 1, cal, [&](std::int64_t k, const Quat<double>& q) {
    for (int i = 0; i < 4; ++i) q_out[4 * k + i] = q[i];
  });
}

}  // namespace calibgraph
