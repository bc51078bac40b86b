// Height measurements against the carried keyframe state: barometer and ray-plane range.
//
// A sample stamped t_i on the log clock measures at true time t_i - delta (delta: the sensor's
// latency, estimated). The keyframe state at t_k is carried to tau_i = (t_i - t_k) - delta
// with the rate and specific force measured at the keyframe (omega, f: body, bias-corrected):
//
//     R(tau) = R Exp(omega tau),   p(tau) = p + v tau + 1/2 tau^2 (R f + g e_z)   (NED: +z down)
//
// Barometer (height up):  e_i = -p_z(tau_i) + b - h_i
// Ray-plane range:        s = p(tau) + R(tau) r, a_i = (R(tau_i) u_i)_z,
//                         e_i = (z_g - s_z(tau_i)) / a_i - d_i
//   (r: the sensor's lever arm in the body, u_i: the ray's unit direction in the body, z_g:
//   the ground plane's NED z). Rows with a_i < 0.05 (a ray near horizontal or pointing up
//   never meets the ground in front of it) are all zero: error and Jacobians.
//
// Jacobians are with respect to GTSAM's tangent spaces: Pose3 [dtheta (body), dp (body)]
// with R' = R Exp(dtheta), p' = p + R dp; v, b, r, z_g, delta additively. omega and f are data.
#pragma once

#include <cstddef>

namespace calibgraph {

// T: 4x4 row-major pose (body to world); v: 3; omega, f: 3; tau0, h: n.
// out: n x 12 row-major: column 0 the error, 1-6 d/dpose, 7-9 d/dv, 10 d/db, 11 d/ddelta.
void baro_height(const double* T, const double* v, double bias, double delta, const double* omega,
                 const double* f, double g, const double* tau0, const double* h, std::size_t n, double* out);

// T, v, omega, f as above; r: 3; tau0, d: n; u: n x 3 row-major (body frame, unit).
// out: n x 15 row-major: error, d/dpose (6), d/dv (3), d/dr (3), d/dz_g (1), d/ddelta (1).
void ray_plane(const double* T, const double* v, const double* r, double z_g, double delta,
               const double* omega, const double* f, double g, const double* tau0, const double* d,
               const double* u, std::size_t n, double* out);

}  // namespace calibgraph
