// In-flight magnetometer: the Earth field seen in the magnetometer's axes along the carried attitude.
//
// A sample stamped t_i measures at true time t_i - delta; the keyframe attitude is carried to
// tau_i = (t_i - t_k) - delta with the body rate omega measured there: R(tau) = R Exp(omega tau).
//
//     e_i = R_bm^T R(tau_i)^T m_e + b - m_i                        (3 rows a sample)
//
// m_i: the bench-calibrated reading in the magnetometer frame; m_e: the Earth field (NED);
// b: the in-flight hard iron (magnetometer frame); R_bm: magnetometer frame to body frame.
//
// Jacobians are with respect to GTSAM's tangent spaces: Pose3 [dtheta (body), dp (body)]
// (R' = R Exp(dtheta); the translation does not enter: its columns are zero), Rot3
// R_bm' = R_bm Exp(dphi); m_e, b, delta additively. omega is data.
#pragma once

#include <cstddef>

namespace calibgraph {

// T: 4x4 row-major pose (body to world); m_e, b, omega: 3; R_bm: 3x3 row-major; tau0: n;
// m: n x 3 row-major. out: 3n x 17 row-major, rows sample-major (x0, y0, z0, x1, ...):
// column 0 the error, 1-6 d/dpose, 7-9 d/dm_e, 10-12 d/db, 13-15 d/dR_bm, 16 d/ddelta.
void mag_field(const double* T, const double* m_e, const double* b, const double* R_bm, double delta,
               const double* omega, const double* tau0, const double* m, std::size_t n, double* out);

}  // namespace calibgraph
