// GPS position and velocity with antenna lever arm, time offset and position bias.
//
// A fix stamped t_s on the log clock measures the antenna at true time t_s - dt (dt: the GPS
// latency, estimated). The state at keyframe time t_k is carried to t = t_k + tau,
// tau = (t_s - t_k) - dt, with the rate and specific force measured at the keyframe
// (omega, f: body frame, bias-corrected):
//
//     R(tau) = R Exp(omega tau)
//     v(tau) = v + tau (R f + g) + 1/2 tau^2 R c                 (g = [0, 0, g] in NED)
//     p(tau) = p + v tau + 1/2 tau^2 (R f + g) + 1/6 tau^3 R c
//
// with c = omega x f + df/dt, the world acceleration's rate of change seen in the body (a
// multicopter's thrust turns with it: c = omega x f; a constant world acceleration: c = 0).
//
// Position: e = p(tau) + R(tau) r + b - z
// Velocity: e = v(tau) + R(tau) (omega x r) - z
//
// Jacobians are with respect to GTSAM's tangent spaces: Pose3 [dtheta (body), dp (body)]
// with R' = R Exp(dtheta), p' = p + R dp; the vectors v, r, b, dt additively.
#pragma once

namespace calibgraph {

// T: 4x4 row-major pose (body to world); v, r, b: 3; dt: scalar; data: [z(3), omega(3), f(3), tau0, g, c(3)].
// out: 3 x 17 row-major: column 0 the error, 1-6 d/dpose, 7-9 d/dv, 10-12 d/dr, 13 d/ddt, 14-16 d/db.
void gps_position_arm(const double* T, const double* v, const double* r, double dt, const double* b,
                      const double* data, double* out);

// As above without b; out: 3 x 14: error, d/dpose (6), d/dv (3), d/dr (3), d/ddt (1).
void gps_velocity_arm(const double* T, const double* v, const double* r, double dt, const double* data,
                      double* out);

}  // namespace calibgraph
