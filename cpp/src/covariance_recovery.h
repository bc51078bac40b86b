// Marginal covariances from a square-root information Bayes net (Kaess and Dellaert,
// "Covariance recovery from a square root information matrix for data association", RAS 2009).
//
// Conditional i (in elimination order) is  R_i x_i + S_i x_S(i) = d_i  with R_i upper triangular
// (d_i x d_i) and S_i (d_i x sum of its parents' dims). In reverse order,
//
//     Sigma_iS = -R_i^-1 S_i Sigma_SS,     Sigma_ii = R_i^-1 (R_i^-T - S_i Sigma_iS^T),
//
// where Sigma_SS is read from the joint covariance kept for i's first-eliminated parent p: by
// chordality the rest of S(i) lies in p's separator. A joint block is kept while some child still
// needs it, so memory follows the elimination tree's width, not the variable count.
#pragma once

#include <cstddef>
#include <cstdint>

namespace calibgraph {

// dims[n]; parents: the parent conditional indices of each conditional, flattened, with
// parent_offsets[n + 1]; R and S row-major flattened with offsets[n + 1]. marginals: flattened
// d_i x d_i blocks at offsets R_offsets. Throws std::runtime_error on a zero pivot.
void recover_covariances(std::size_t n, const std::int64_t* dims, const std::int64_t* parents,
                         const std::int64_t* parent_offsets, const double* R, const std::int64_t* R_offsets,
                         const double* S, const std::int64_t* S_offsets, double* marginals);

}  // namespace calibgraph
