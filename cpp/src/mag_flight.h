// In-flight magnetometer: the Earth field seen in the magnetometer's axes along the carried attitude.
//
// A sample stamped t_i measures at true time t_i - delta; the keyframe attitude is carried to
// tau_i = (t_i - t_k) - delta with the body rate omega measured there: R(tau) = R Exp(omega tau).
//
//     e_i = R_bm^T R(tau_i)^T m_e + b [+ c I_i] - m_i              (3 rows a sample)
//
// m_i: the bench-calibrated reading in the magnetometer frame; m_e: the Earth field (NED);
// b: the in-flight hard iron (magnetometer frame); R_bm: magnetometer frame to body frame.
// Optional motor term (ArduPilot's COMPASS_MOT with COMPASS_MOTCT = 2, opposite sign): c, the
// field per ampere of battery current (magnetometer frame, the reading's units per A), and I_i
// the battery current at sample i (data, A). d/dc = I_i 1 (3x3).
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
// With the motor term (c: 3, current: n, both non-null) out is 3n x 20: the same 17 columns,
// then 17-19 d/dc.
void mag_field(const double* T, const double* m_e, const double* b, const double* R_bm, double delta,
               const double* omega, const double* tau0, const double* m, std::size_t n, double* out,
               const double* c = nullptr, const double* current = nullptr);

}  // namespace calibgraph
