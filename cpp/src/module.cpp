// Python bindings of calibgraph's hot loops. Each function takes and returns numpy arrays and
// checks their shapes, so a wrong call raises ValueError instead of reading out of bounds.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>

#include <optional>
#include <stdexcept>
#include <string>

#include "camera.h"
#include "covariance_recovery.h"
#include "gps_arm.h"
#include "gyro_integration.h"
#include "height.h"
#include "mag_flight.h"
#include "pseudorange.h"
#include "kepler.h"
#include "static_detector.h"
#include "triad_norm.h"

namespace nb = nanobind;
using namespace nb::literals;

using Array1 = nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Array2 = nb::ndarray<const double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
using Array3 = nb::ndarray<const double, nb::ndim<3>, nb::c_contig, nb::device::cpu>;
using Out1 = nb::ndarray<nb::numpy, double, nb::ndim<1>>;
using Out2 = nb::ndarray<nb::numpy, double, nb::ndim<2>>;
using Out3 = nb::ndarray<nb::numpy, double, nb::ndim<3>>;
using Index1 = nb::ndarray<const std::int64_t, nb::ndim<1>, nb::c_contig, nb::device::cpu>;

namespace {

void require(bool ok, const std::string& what) {
  if (!ok) throw nb::value_error(what.c_str());
}

Out1 new_out1(std::size_t n) {
  double* data = new double[n > 0 ? n : 1];
  nb::capsule owner(data, [](void* p) noexcept { delete[] static_cast<double*>(p); });
  return Out1(data, {n}, owner);
}

Out2 new_out2(std::size_t n, std::size_t m) {
  double* data = new double[n * m > 0 ? n * m : 1];
  nb::capsule owner(data, [](void* p) noexcept { delete[] static_cast<double*>(p); });
  return Out2(data, {n, m}, owner);
}

using OutI1 = nb::ndarray<nb::numpy, std::int64_t, nb::ndim<1>>;

OutI1 new_outi1(std::size_t n) {
  auto* data = new std::int64_t[n > 0 ? n : 1];
  nb::capsule owner(data, [](void* p) noexcept { delete[] static_cast<std::int64_t*>(p); });
  return OutI1(data, {n}, owner);
}

void check_rows(const Array2& sats, const Array1& rho, const Index1& sys, std::size_t S) {
  const std::size_t k = rho.shape(0);
  require(sats.shape(0) == k && sats.shape(1) == 3, "sats must have shape (k, 3) with k = len(rho)");
  require(sys.shape(0) == k, "sys must have one entry per row");
  for (std::size_t i = 0; i < k; ++i) require(sys(i) >= 0 && static_cast<std::size_t>(sys(i)) < S, "sys out of range");
}

Out3 new_out3(std::size_t a, std::size_t b, std::size_t c) {
  double* data = new double[a * b * c > 0 ? a * b * c : 1];
  nb::capsule owner(data, [](void* p) noexcept { delete[] static_cast<double*>(p); });
  return Out3(data, {a, b, c}, owner);
}

}  // namespace

// --- camera models (cpp/src/camera.h) -------------------------------------------------------
namespace camera_bind {

using OutB1 = nb::ndarray<nb::numpy, bool, nb::ndim<1>>;

OutB1 new_outb1(std::size_t n) {
  bool* data = new bool[n > 0 ? n : 1];
  nb::capsule owner(data, [](void* p) noexcept { delete[] static_cast<bool*>(p); });
  return OutB1(data, {n}, owner);
}

calibgraph::CameraModelKind checked_model(const std::string& model, const Array1& intrinsics) {
  calibgraph::CameraModelKind kind;
  try {
    kind = calibgraph::camera_model_kind(model);
  } catch (const std::invalid_argument& exc) {
    throw nb::value_error(exc.what());
  }
  if (!calibgraph::camera_intrinsics_count_ok(kind, intrinsics.shape(0))) {
    const std::string want = kind == calibgraph::CameraModelKind::Pinhole ? "4 [fx, fy, cx, cy]"
                             : kind == calibgraph::CameraModelKind::Radtan
                                 ? "8 or 9 [fx, fy, cx, cy, k1, k2, p1, p2(, k3)]"
                             : kind == calibgraph::CameraModelKind::Equidistant ? "8 [fx, fy, cx, cy, k1, k2, k3, k4]"
                                                                                 : "6 [fx, fy, cx, cy, xi, alpha]";
    throw nb::value_error(("camera model '" + model + "' needs " + want + " intrinsics, got " +
                           std::to_string(intrinsics.shape(0)))
                              .c_str());
  }
  return kind;
}

}  // namespace camera_bind

NB_MODULE(_core, mod) {
  mod.doc() = "calibgraph C++ kernels (static detection, batched triad residuals)";

  mod.def(
      "windowed_variance_norm",
      [](Array2 x, std::size_t half) {
        require(x.shape(1) == 3, "x must have shape (N, 3)");
        require(half >= 1, "half must be >= 1");
        const std::size_t n = x.shape(0);
        Out1 out = new_out1(n);
        {
          nb::gil_scoped_release release;
          calibgraph::windowed_variance_norm(x.data(), n, half, out.data());
        }
        return out;
      },
      "x"_a, "half"_a,
      "Norm of the per-axis variance over a centred window of 2*half+1 samples, for each sample.");

  mod.def(
      "triad_norm_residuals",
      [](Array2 x, Array1 theta, Array3 basis, double g, Array1 inv_sigma, bool jacobian) {
        require(x.shape(1) == 3, "x must have shape (N, 3)");
        require(basis.shape(1) == 3 && basis.shape(2) == 3, "basis must have shape (m, 3, 3)");
        const std::size_t n = x.shape(0), m = basis.shape(0);
        require(theta.shape(0) == m + 6, "theta must have m + 6 entries");
        require(inv_sigma.shape(0) == n, "inv_sigma must have N entries");
        Out1 r = new_out1(n);
        if (!jacobian) {
          calibgraph::triad_norm_residuals(x.data(), n, theta.data(), basis.data(), m, g,
                                           inv_sigma.data(), r.data(), nullptr);
          return nb::make_tuple(r, nb::none());
        }
        Out2 jac = new_out2(n, m + 6);
        calibgraph::triad_norm_residuals(x.data(), n, theta.data(), basis.data(), m, g,
                                         inv_sigma.data(), r.data(), jac.data());
        return nb::make_tuple(r, jac);
      },
      "x"_a, "theta"_a, "basis"_a, "g"_a, "inv_sigma"_a, "jacobian"_a = true,
      "Residuals w_i (g - ||T K (x_i - b)||) and their Jacobian with respect to theta.");

  mod.def(
      "gyro_pair_residuals",
      [](Array1 t, Array2 raw, Index1 begin, Index1 end, Array2 u0, Array2 u1, Array1 theta, Array3 basis,
         bool jacobian, std::optional<Index1> first, std::optional<Index1> last) {
        const std::size_t n = t.shape(0), pairs = begin.shape(0), m = basis.shape(0);
        require(raw.shape(0) == n && raw.shape(1) == 3, "raw must have shape (N, 3) with N = len(t)");
        require(end.shape(0) == pairs, "begin and end must have the same length");
        require(u0.shape(0) == pairs && u0.shape(1) == 3 && u1.shape(0) == pairs && u1.shape(1) == 3,
                "u0 and u1 must have shape (P, 3)");
        require(basis.shape(1) == 3 && basis.shape(2) == 3, "basis must have shape (m, 3, 3)");
        require(theta.shape(0) == m + 6 && (m == 3 || m == 6), "theta must have m + 6 entries, m = 3 or 6");
        require(first.has_value() == last.has_value(), "give both first and last, or neither");
        require(!first.has_value() || (first->shape(0) == pairs && last->shape(0) == pairs),
                "first and last must have one entry per pair");
        const std::int64_t* f = first.has_value() ? first->data() : begin.data();
        const std::int64_t* l = last.has_value() ? last->data() : end.data();
        for (std::size_t p = 0; p < pairs; ++p)
          require(0 <= f[p] && f[p] <= begin.data()[p] && begin.data()[p] < end.data()[p] && end.data()[p] <= l[p] &&
                      static_cast<std::size_t>(l[p]) < n,
                  "need 0 <= first[p] <= begin[p] < end[p] <= last[p] < N for every pair");
        Out2 r = new_out2(pairs, 3);
        Out3 rot = new_out3(pairs, 3, 3);
        if (!jacobian) {
          {
            nb::gil_scoped_release release;
            calibgraph::gyro_pair_residuals(t.data(), raw.data(), n, f, begin.data(), end.data(), l, pairs,
                                            u0.data(), u1.data(), theta.data(), basis.data(), m, r.data(), nullptr,
                                            rot.data());
          }
          return nb::make_tuple(r, nb::none(), rot);
        }
        Out3 jac = new_out3(pairs, 3, m + 6);
        {
          nb::gil_scoped_release release;
          calibgraph::gyro_pair_residuals(t.data(), raw.data(), n, f, begin.data(), end.data(), l, pairs, u0.data(),
                                          u1.data(), theta.data(), basis.data(), m, r.data(), jac.data(),
                                          rot.data());
        }
        return nb::make_tuple(r, jac, rot);
      },
      "t"_a, "raw"_a, "begin"_a, "end"_a, "u0"_a, "u1"_a, "theta"_a, "basis"_a, "jacobian"_a = true,
      "first"_a = nb::none(), "last"_a = nb::none(),
      "Residuals M u0 - u1 of each pair (P, 3), their exact Jacobian (P, 3, m + 6), and M^T (P, 3, 3): M = R(q)^T "
      "of the gap, or with the poses' spans first..begin and end..last the map between their mean directions.");

  mod.def(
      "integrate_attitude",
      [](Array1 t, Array2 raw, Array1 theta, Array3 basis) {
        const std::size_t n = t.shape(0), m = basis.shape(0);
        require(raw.shape(0) == n && raw.shape(1) == 3, "raw must have shape (N, 3) with N = len(t)");
        require(n >= 1, "need at least one sample");
        require(theta.shape(0) == m + 6, "theta must have m + 6 entries");
        Out2 q = new_out2(n, 4);
        {
          nb::gil_scoped_release release;
          calibgraph::integrate_attitude(t.data(), raw.data(), n, theta.data(), basis.data(), m, q.data());
        }
        return q;
      },
      "t"_a, "raw"_a, "theta"_a, "basis"_a, "Quaternions [w, x, y, z] (N, 4) of the integrated calibrated rate.");

  mod.def(
      "gps_position_arm",
      [](Array2 T, Array1 v, Array1 r, double dt, Array1 b, Array1 data) {
        require(T.shape(0) == 4 && T.shape(1) == 4, "T must have shape (4, 4)");
        require(v.shape(0) == 3 && r.shape(0) == 3 && b.shape(0) == 3, "v, r and b must have 3 entries");
        require(data.shape(0) == 14, "data must be [z(3), omega(3), f(3), tau0, g, c(3)]");
        Out2 out = new_out2(3, 17);
        calibgraph::gps_position_arm(T.data(), v.data(), r.data(), dt, b.data(), data.data(), out.data());
        return out;
      },
      "T"_a, "v"_a, "r"_a, "dt"_a, "b"_a, "data"_a,
      "GPS position error with lever arm, time offset and bias (3, 17): [e | d/dpose(6) | d/dv | d/dr | d/ddt | d/db].");

  mod.def(
      "gps_velocity_arm",
      [](Array2 T, Array1 v, Array1 r, double dt, Array1 data) {
        require(T.shape(0) == 4 && T.shape(1) == 4, "T must have shape (4, 4)");
        require(v.shape(0) == 3 && r.shape(0) == 3, "v and r must have 3 entries");
        require(data.shape(0) == 14, "data must be [z(3), omega(3), f(3), tau0, g, c(3)]");
        Out2 out = new_out2(3, 14);
        calibgraph::gps_velocity_arm(T.data(), v.data(), r.data(), dt, data.data(), out.data());
        return out;
      },
      "T"_a, "v"_a, "r"_a, "dt"_a, "data"_a,
      "GPS velocity error with lever arm and time offset (3, 14): [e | d/dpose(6) | d/dv | d/dr | d/ddt].");

  mod.def(
      "baro_height",
      [](Array2 T, Array1 v, double bias, double delta, Array1 omega, Array1 f, double g, Array1 tau0, Array1 h) {
        require(T.shape(0) == 4 && T.shape(1) == 4, "T must have shape (4, 4)");
        require(v.shape(0) == 3 && omega.shape(0) == 3 && f.shape(0) == 3, "v, omega and f must have 3 entries");
        const std::size_t n = tau0.shape(0);
        require(h.shape(0) == n, "tau0 and h must have the same length");
        Out2 out = new_out2(n, 12);
        calibgraph::baro_height(T.data(), v.data(), bias, delta, omega.data(), f.data(), g, tau0.data(), h.data(), n,
                                out.data());
        return out;
      },
      "T"_a, "v"_a, "bias"_a, "delta"_a, "omega"_a, "f"_a, "g"_a, "tau0"_a, "h"_a,
      "Barometric height errors (n, 12): [e | d/dpose(6) | d/dv(3) | d/db | d/ddelta].");

  mod.def(
      "ray_plane",
      [](Array2 T, Array1 v, Array1 r, double z_g, double delta, Array1 omega, Array1 f, double g, Array1 tau0,
         Array1 d, Array2 u) {
        require(T.shape(0) == 4 && T.shape(1) == 4, "T must have shape (4, 4)");
        require(v.shape(0) == 3 && r.shape(0) == 3 && omega.shape(0) == 3 && f.shape(0) == 3,
                "v, r, omega and f must have 3 entries");
        const std::size_t n = tau0.shape(0);
        require(d.shape(0) == n && u.shape(0) == n && u.shape(1) == 3, "need d of shape (n,) and u of shape (n, 3)");
        Out2 out = new_out2(n, 15);
        calibgraph::ray_plane(T.data(), v.data(), r.data(), z_g, delta, omega.data(), f.data(), g, tau0.data(),
                              d.data(), u.data(), n, out.data());
        return out;
      },
      "T"_a, "v"_a, "r"_a, "z_g"_a, "delta"_a, "omega"_a, "f"_a, "g"_a, "tau0"_a, "d"_a, "u"_a,
      "Ray-plane range errors (n, 15): [e | d/dpose(6) | d/dv(3) | d/dr(3) | d/dz_g | d/ddelta].");

  mod.def(
      "mag_field",
      [](Array2 T, Array1 m_e, Array1 b, Array2 R_bm, double delta, Array1 omega, Array1 tau0, Array2 m,
         std::optional<Array1> c, std::optional<Array1> current) {
        require(T.shape(0) == 4 && T.shape(1) == 4, "T must have shape (4, 4)");
        require(R_bm.shape(0) == 3 && R_bm.shape(1) == 3, "R_bm must have shape (3, 3)");
        require(m_e.shape(0) == 3 && b.shape(0) == 3 && omega.shape(0) == 3, "m_e, b and omega must have 3 entries");
        const std::size_t n = tau0.shape(0);
        require(m.shape(0) == n && m.shape(1) == 3, "m must have shape (n, 3) with n = len(tau0)");
        // the motor term: a current of n entries (none or empty: no term) with c of 3
        const bool motor = current.has_value() && current->shape(0) > 0;
        if (motor) {
          require(current->shape(0) == n, "current must have n = len(tau0) entries (or none)");
          require(c.has_value() && c->shape(0) == 3, "c must have 3 entries when current is given");
        }
        Out2 out = new_out2(3 * n, motor ? 20 : 17);
        calibgraph::mag_field(T.data(), m_e.data(), b.data(), R_bm.data(), delta, omega.data(), tau0.data(), m.data(),
                              n, out.data(), motor ? c->data() : nullptr, motor ? current->data() : nullptr);
        return out;
      },
      "T"_a, "m_e"_a, "b"_a, "R_bm"_a, "delta"_a, "omega"_a, "tau0"_a, "m"_a, "c"_a = nb::none(),
      "current"_a = nb::none(),
      "In-flight magnetometer errors (3n, 17), sample-major rows: [e | d/dpose(6) | d/dm_e | d/db | d/dR_bm | "
      "d/ddelta]; with current (n,) and c (3): the motor term c I_i in e and (3n, 20), d/dc last.");

  mod.def(
      "recover_covariances",
      [](Index1 dims, Index1 parents, Index1 parent_offsets, Array1 R, Index1 R_offsets, Array1 S, Index1 S_offsets) {
        const std::size_t n = dims.shape(0);
        require(parent_offsets.shape(0) == n + 1 && R_offsets.shape(0) == n + 1 && S_offsets.shape(0) == n + 1,
                "offsets must have n + 1 entries");
        require(static_cast<std::size_t>(R_offsets.data()[n]) == R.shape(0), "R_offsets must end at len(R)");
        require(static_cast<std::size_t>(S_offsets.data()[n]) == S.shape(0), "S_offsets must end at len(S)");
        require(static_cast<std::size_t>(parent_offsets.data()[n]) == parents.shape(0),
                "parent_offsets must end at len(parents)");
        for (std::size_t i = 0; i < parents.shape(0); ++i)
          require(parents.data()[i] >= 0 && static_cast<std::size_t>(parents.data()[i]) < n, "parent out of range");
        Out1 marginals = new_out1(R.shape(0));
        try {
          nb::gil_scoped_release release;
          calibgraph::recover_covariances(n, dims.data(), parents.data(), parent_offsets.data(), R.data(),
                                          R_offsets.data(), S.data(), S_offsets.data(), marginals.data());
        } catch (const std::runtime_error& exc) {
          throw nb::value_error(exc.what());
        }
        return marginals;
      },
      "dims"_a, "parents"_a, "parent_offsets"_a, "R"_a, "R_offsets"_a, "S"_a, "S_offsets"_a,
      "Marginal covariances of a square-root Bayes net (flattened d x d blocks).");

  mod.def(
      "pseudorange_point",
      [](Array1 p, Array1 clock, Array2 sats, Array1 rho, Index1 sys, bool sagnac) {
        require(p.shape(0) == 3, "p must have 3 entries");
        const std::size_t S = clock.shape(0), k = rho.shape(0);
        check_rows(sats, rho, sys, S);
        Out2 out = new_out2(k, 4 + S);
        calibgraph::pseudorange_point(p.data(), clock.data(), S, sats.data(), rho.data(), sys.data(), k, sagnac,
                                      out.data());
        return out;
      },
      "p"_a, "clock"_a, "sats"_a, "rho"_a, "sys"_a, "sagnac"_a = true,
      "Pseudorange errors on an ECEF point (k, 4 + S): [h - rho | d/dp | d/dclock].");

  mod.def(
      "pseudorange_pose",
      [](Array2 T, Array1 r, Array1 clock, Array2 ecef_T_nav, Array2 sats, Array1 rho, Index1 sys, bool sagnac) {
        require(T.shape(0) == 4 && T.shape(1) == 4 && ecef_T_nav.shape(0) == 4 && ecef_T_nav.shape(1) == 4,
                "T and ecef_T_nav must have shape (4, 4)");
        require(r.shape(0) == 3, "r must have 3 entries");
        const std::size_t S = clock.shape(0), k = rho.shape(0);
        check_rows(sats, rho, sys, S);
        Out2 out = new_out2(k, 10 + S);
        calibgraph::pseudorange_pose(T.data(), r.data(), clock.data(), S, ecef_T_nav.data(), sats.data(), rho.data(),
                                     sys.data(), k, sagnac, out.data());
        return out;
      },
      "T"_a, "r"_a, "clock"_a, "ecef_T_nav"_a, "sats"_a, "rho"_a, "sys"_a, "sagnac"_a = true,
      "Pseudorange errors on a pose with lever arm (k, 10 + S): [h - rho | d/dpose | d/dr | d/dclock].");

  mod.def(
      "pseudorange_rate_point",
      [](Array1 v, double drift, Array1 p, Array2 sats, Array2 sat_vel, Array1 rate, bool sagnac) {
        require(v.shape(0) == 3 && p.shape(0) == 3, "v and p must have 3 entries");
        const std::size_t k = rate.shape(0);
        require(sats.shape(0) == k && sats.shape(1) == 3 && sat_vel.shape(0) == k && sat_vel.shape(1) == 3,
                "sats and sat_vel must have shape (k, 3)");
        Out2 out = new_out2(k, 5);
        calibgraph::pseudorange_rate_point(v.data(), drift, p.data(), sats.data(), sat_vel.data(), rate.data(), k,
                                           sagnac, out.data());
        return out;
      },
      "v"_a, "drift"_a, "p"_a, "sats"_a, "sat_vel"_a, "rate"_a, "sagnac"_a = true,
      "Pseudorange-rate errors (k, 5): [hdot - rate | d/dv | d/ddrift].");

  mod.def(
      "snapshot_solve",
      [](Index1 start, Array2 sats, Array1 rho, Array1 sigma, Index1 sys, std::size_t S, Array2 x0, int max_iter,
         bool sagnac) {
        require(start.shape(0) >= 1, "start needs E + 1 entries");
        const std::size_t E = start.shape(0) - 1, N = rho.shape(0);
        check_rows(sats, rho, sys, S);
        require(sigma.shape(0) == N, "sigma must have one entry per row");
        require((x0.shape(0) == 1 || x0.shape(0) == E) && x0.shape(1) == 3, "x0 must have shape (1, 3) or (E, 3)");
        require(start(0) == 0 && static_cast<std::size_t>(start(E)) == N, "start must run from 0 to len(rho)");
        for (std::size_t e = 0; e < E; ++e) require(start(e + 1) >= start(e), "start must not decrease");
        for (std::size_t i = 0; i < N; ++i) require(sigma(i) > 0, "sigma must be > 0");
        Out2 states = new_out2(E, 3 + S);
        Out3 cov = new_out3(E, 3 + S, 3 + S);
        Out1 residual = new_out1(N);
        OutI1 status = new_outi1(E), iterations = new_outi1(E);
        {
          nb::gil_scoped_release release;
          calibgraph::snapshot_solve(start.data(), E, sats.data(), rho.data(), sigma.data(), sys.data(), S, x0.data(),
                                     x0.shape(0), max_iter, sagnac, states.data(), cov.data(), residual.data(), status.data(),
                                     iterations.data());
        }
        return nb::make_tuple(states, cov, residual, status, iterations);
      },
      "start"_a, "sats"_a, "rho"_a, "sigma"_a, "sys"_a, "n_systems"_a, "x0"_a, "max_iter"_a = 20, "sagnac"_a = true,
      "Weighted least-squares single-point positions of many epochs: (states, cov, residual, status, iterations).");

  mod.def(
      "kepler_positions",
      [](Array2 elements, Array1 tk, Array1 mu, Array1 we, Index1 geo) {
        const std::size_t n = tk.shape(0);
        require(elements.shape(0) == n && elements.shape(1) == 16, "elements must have shape (n, 16)");
        require(mu.shape(0) == n && we.shape(0) == n && geo.shape(0) == n, "mu, we and geo need n entries");
        Out2 out = new_out2(n, 4);
        {
          nb::gil_scoped_release release;
          calibgraph::kepler_positions(elements.data(), tk.data(), mu.data(), we.data(), geo.data(), n, out.data());
        }
        return out;
      },
      "elements"_a, "tk"_a, "mu"_a, "we"_a, "geo"_a,
      "Keplerian satellite positions (n, 4): ECEF x, y, z and the eccentric anomaly.");

  // --- camera models (cpp/src/camera.h) -------------------------------------------------------
  mod.def(
      "camera_project",
      [](const std::string& model, Array1 intrinsics, Array2 points) {
        const auto kind = camera_bind::checked_model(model, intrinsics);
        require(points.shape(1) == 3, "points must have shape (N, 3)");
        const std::size_t N = points.shape(0);
        Out2 uv = new_out2(N, 2);
        auto valid = camera_bind::new_outb1(N);
        {
          nb::gil_scoped_release release;
          calibgraph::camera_project(kind, intrinsics.data(), intrinsics.shape(0), points.data(), N, uv.data(),
                                     valid.data(), nullptr, nullptr);
        }
        return nb::make_tuple(uv, valid);
      },
      "model"_a, "intrinsics"_a, "points"_a,
      "Pixels (N, 2) of camera-frame points (N, 3) and their validity (N,) bool.");

  mod.def(
      "camera_project_jacobians",
      [](const std::string& model, Array1 intrinsics, Array2 points) {
        const auto kind = camera_bind::checked_model(model, intrinsics);
        require(points.shape(1) == 3, "points must have shape (N, 3)");
        const std::size_t N = points.shape(0), n = intrinsics.shape(0);
        Out2 uv = new_out2(N, 2);
        Out3 dp = new_out3(N, 2, 3), dk = new_out3(N, 2, n);
        auto valid = camera_bind::new_outb1(N);
        {
          nb::gil_scoped_release release;
          calibgraph::camera_project(kind, intrinsics.data(), n, points.data(), N, uv.data(), valid.data(), dp.data(),
                                     dk.data());
        }
        return nb::make_tuple(uv, dp, dk, valid);
      },
      "model"_a, "intrinsics"_a, "points"_a,
      "(uv (N, 2), d_uv_d_point (N, 2, 3), d_uv_d_intrinsics (N, 2, n), valid (N,) bool).");

  mod.def(
      "camera_target_residuals",
      [](const std::string& model, Array1 intrinsics, Array2 R, Array1 t, Array2 target_points, Array2 pixels,
         std::optional<Array2> R2, std::optional<Array1> t2) {
        const auto kind = camera_bind::checked_model(model, intrinsics);
        require(R.shape(0) == 3 && R.shape(1) == 3 && t.shape(0) == 3, "R must have shape (3, 3) and t 3 entries");
        require(R2.has_value() == t2.has_value(), "give both R2 and t2 or neither");
        const bool rig = R2.has_value();
        if (rig)
          require(R2->shape(0) == 3 && R2->shape(1) == 3 && t2->shape(0) == 3,
                  "R2 must have shape (3, 3) and t2 3 entries");
        const std::size_t N = target_points.shape(0), n = intrinsics.shape(0);
        require(target_points.shape(1) == 3, "target_points must have shape (N, 3)");
        require(pixels.shape(0) == N && pixels.shape(1) == 2, "pixels must have shape (N, 2), N = len(target_points)");
        Out1 res = new_out1(2 * N);
        Out2 d_pose = new_out2(2 * N, 6), d_k = new_out2(2 * N, n);
        auto valid = camera_bind::new_outb1(N);
        if (rig) {
          Out2 d_pose2 = new_out2(2 * N, 6);
          {
            nb::gil_scoped_release release;
            calibgraph::camera_target_residuals(kind, intrinsics.data(), n, R.data(), t.data(), R2->data(), t2->data(),
                                                target_points.data(), pixels.data(), N, res.data(), d_pose.data(),
                                                d_pose2.data(), d_k.data(), valid.data());
          }
          return nb::make_tuple(res, d_pose, d_pose2, d_k, valid);
        }
        {
          nb::gil_scoped_release release;
          calibgraph::camera_target_residuals(kind, intrinsics.data(), n, R.data(), t.data(), nullptr, nullptr,
                                              target_points.data(), pixels.data(), N, res.data(), d_pose.data(),
                                              nullptr, d_k.data(), valid.data());
        }
        return nb::make_tuple(res, d_pose, nb::none(), d_k, valid);
      },
      "model"_a, "intrinsics"_a, "R"_a, "t"_a, "target_points"_a, "pixels"_a, "R2"_a = nb::none(),
      "t2"_a = nb::none(),
      "Target residuals project(R2 (R q + t) + t2) - pixels (2N,) with d/dpose (2N, 6), d/dpose2 (2N, 6) or "
      "None, d/dintrinsics (2N, n) and valid (N,); poses in GTSAM's Pose3 tangent [omega, v], right "
      "perturbation; invalid rows zero.");
}
