// Static-interval detection for inertial triads (Tedaldi, Pretto, Menegatti, ICRA 2014, Sec. IV-A).
//
// For each sample i the per-axis variance over the centred window [i-h, i+h] (clipped at the ends
// of the record) is computed, and the detector statistic is the Euclidean norm of that 3-vector:
//
//     s_i = || ( var_x(W_i), var_y(W_i), var_z(W_i) ) ||
//
// One pass, O(N), with running sums over data centred on its mean (limits cancellation for raw
// ADC counts near 32768).
#pragma once

#include <cstddef>

namespace calibgraph {

// x: N x 3, row-major. out: N. half: window half-width in samples (>= 1).
void windowed_variance_norm(const double* x, std::size_t n, std::size_t half, double* out);

}  // namespace calibgraph
