// Gyroscope calibration residuals between consecutive static poses
// (Tedaldi, Pretto, Menegatti, ICRA 2014, Sec. IV-C).
//
// The calibrated rate  w = T K (raw - b),  T = I + sum_k p_k B_k,  K = diag(s),  is integrated
// from the last sample of static interval i to the first of interval i+1 with 4th-order
// Runge-Kutta on the Hamilton quaternion kinematics
//
//     q' = 1/2 q (x) (0, w),   q(0) = identity,
//
// w at each step's middle from the cubic through the four samples around it (linear at the ends
// of the recording), dt from the timestamps, q renormalised after each step. q rotates
// vectors from the body at the end of the gap to the body at its start, so gravity seen in pose
// i+1 is predicted as R(q)^T u_i, and the residual of the pair is
//
//     r = R(q)^T u_i - u_{i+1}                                   (3-vector)
//
// With spans [first, begin] and [end, last] of the two poses, R(q)^T becomes the map between the
// poses' mean directions: integrating from `first` (Q_k = R(first -> k)),
//
//     r = mean_{l in [end, last]} Q_l^T (mean_{k in [first, begin]} Q_k^T)^-1 u_i - u_{i+1},
//
// so a pose's own motion (a hand's tremor) is carried through, not taken as noise.
//
// Derivatives with respect to theta = [p (m), s (3), b (3)] are exact: the integration runs on
// forward-mode dual numbers (Eigen's AutoDiffScalar), not finite differences.
#pragma once

#include <cstddef>
#include <cstdint>

namespace calibgraph {

// t: N (samples); raw: N x 3; begin, end: P sample indices (begin < end) of the gap; first <= begin
// and last >= end: the spans of the two poses their directions are the means over (begin and end:
// a pose's orientation at the gap's ends taken as its mean); u0, u1: P x 3 unit vectors;
// theta: m + 6; basis: m x 3 x 3. Out: r: P x 3; jac: P x 3 x (m + 6) or nullptr;
// rot: P x 3 x 3 (R(q), row-major) or nullptr. m + 6 <= 12.
void gyro_pair_residuals(const double* t, const double* raw, std::size_t samples, const std::int64_t* first,
                         const std::int64_t* begin, const std::int64_t* end, const std::int64_t* last,
                         std::size_t pairs, const double* u0, const double* u1, const double* theta,
                         const double* basis, std::size_t m, double* r, double* jac, double* rot);

// Integrated quaternions [w, x, y, z] of every sample from the first: N x 4 (for plots).
void integrate_attitude(const double* t, const double* raw, std::size_t n, const double* theta,
                        const double* basis, std::size_t m, double* q_out);

}  // namespace calibgraph
