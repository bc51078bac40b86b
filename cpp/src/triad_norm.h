// Batched norm residual of a calibrated sensor triad (accelerometer, magnetometer).
//
// Model (Tedaldi, Pretto, Menegatti, ICRA 2014, eqs. 9-12): the calibrated reading
//
//     y_i = T K (x_i - b),   T = I + sum_k p_k B_k,   K = diag(s),
//
// has the known norm g in every static sample, so the residual of row i is
//
//     r_i = w_i (g - ||y_i||),
//
// with w_i = 1 / sigma_i.  theta = [p (m), s (3), b (3)]; the Jacobian is analytic:
//
//     dr/dp_k = -w u^T B_k K (x - b),  dr/ds_j = -w u^T T e_j (x_j - b_j),
//     dr/db_j =  w u^T T e_j s_j,      u = y / ||y||.
#pragma once

#include <cstddef>

namespace calibgraph {

// x: N x 3 row-major; theta: m + 6; basis: m x 3 x 3 row-major; inv_sigma: N.
// r: N out; jac: N x (m + 6) row-major out, or nullptr.
void triad_norm_residuals(const double* x, std::size_t n, const double* theta, const double* basis,
                          std::size_t m, double g, const double* inv_sigma, double* r, double* jac);

}  // namespace calibgraph
