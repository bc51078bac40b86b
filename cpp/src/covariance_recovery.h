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
#include <vector>

namespace calibgraph {

struct KeptJoint {
  std::int64_t conditional;
  std::vector<std::int64_t> members;  // conditional indices: the frontal, then its parents
  std::vector<double> matrix;         // row-major, over the members' dims in that order
};

// dims[n]; parents: the parent conditional indices of each conditional, flattened, with
// parent_offsets[n + 1]; R and S row-major flattened with offsets[n + 1]; keep: conditional
// indices whose joint (with their parents) is returned. marginals: flattened d_i x d_i blocks
// at offsets R_offsets. Throws std::runtime_error on a zero pivot.
std::vector<KeptJoint> recover_covariances(std::size_t n, const std::int64_t* dims, const std::int64_t* parents,
                                           const std::int64_t* parent_offsets, const double* R,
                                           const std::int64_t* R_offsets, const double* S,
                                           const std::int64_t* S_offsets, const std::int64_t* keep,
                                           std::size_t n_keep, double* marginals);

}  // namespace calibgraph
