// See covariance_recovery.h.
#include "covariance_recovery.h"

#include <Eigen/Dense>
#include <algorithm>
#include <memory>
#include <stdexcept>
#include <vector>

namespace calibgraph {
namespace {

using Mat = Eigen::MatrixXd;
using RowMap = Eigen::Map<const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>;

struct Joint {
  std::vector<std::int64_t> members;
  std::vector<std::int64_t> offsets;  // of each member in the matrix
  Mat matrix;

  std::int64_t offset_of(std::int64_t member) const {
    for (std::size_t j = 0; j < members.size(); ++j)
      if (members[j] == member) return offsets[j];
    throw std::runtime_error("covariance recovery: a separator is not in its parent's joint (not chordal)");
  }
};

}  // namespace

void recover_covariances(std::size_t n, const std::int64_t* dims, const std::int64_t* parents,
                         const std::int64_t* parent_offsets, const double* R, const std::int64_t* R_offsets,
                         const double* S, const std::int64_t* S_offsets, double* marginals) {
  std::vector<int> waiting(n, 0);
  for (std::size_t i = 0; i < n; ++i) {
    const std::int64_t b = parent_offsets[i], e = parent_offsets[i + 1];
    if (e > b) waiting[*std::min_element(parents + b, parents + e)] += 1;
  }
  std::vector<std::unique_ptr<Joint>> joints(n);
  for (std::size_t step = n; step-- > 0;) {
    const std::int64_t d = dims[step];
    const RowMap Ri(R + R_offsets[step], d, d);
    for (std::int64_t k = 0; k < d; ++k)
      if (Ri(k, k) == 0.0) throw std::runtime_error("covariance recovery: a zero pivot (a variable not determined)");
    const Mat Rinv = Ri.triangularView<Eigen::Upper>().solve(Mat::Identity(d, d));
    const std::int64_t b = parent_offsets[step], e = parent_offsets[step + 1];
    Mat sigma_ff, sigma_fs, sigma_ss;
    auto joint = std::make_unique<Joint>();
    joint->members.push_back(static_cast<std::int64_t>(step));
    joint->offsets.push_back(0);
    if (e == b) {
      sigma_ff = Rinv * Rinv.transpose();
    } else {
      const std::int64_t p = *std::min_element(parents + b, parents + e);
      const Joint& pj = *joints[p];
      std::vector<std::int64_t> idx;
      std::int64_t offset = d;
      for (std::int64_t j = b; j < e; ++j) {
        const std::int64_t member = parents[j], at = pj.offset_of(member);
        for (std::int64_t c = 0; c < dims[member]; ++c) idx.push_back(at + c);
        joint->members.push_back(member);
        joint->offsets.push_back(offset);
        offset += dims[member];
      }
      const std::int64_t s = static_cast<std::int64_t>(idx.size());
      sigma_ss.resize(s, s);
      for (std::int64_t r = 0; r < s; ++r)
        for (std::int64_t c = 0; c < s; ++c) sigma_ss(r, c) = pj.matrix(idx[r], idx[c]);
      const RowMap Si(S + S_offsets[step], d, s);
      sigma_fs = -Rinv * (Si * sigma_ss);
      sigma_ff = Rinv * (Rinv.transpose() - Si * sigma_fs.transpose());
      sigma_ff = 0.5 * (sigma_ff + sigma_ff.transpose()).eval();
      if (--waiting[p] == 0) joints[p].reset();  // every child has read it
    }
    Eigen::Map<Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>(
        marginals + R_offsets[step], d, d) = sigma_ff;
    if (waiting[step] > 0) {  // a later conditional reads this joint block
      const std::int64_t total = d + sigma_ss.rows();
      joint->matrix.resize(total, total);
      joint->matrix.topLeftCorner(d, d) = sigma_ff;
      if (total > d) {
        joint->matrix.topRightCorner(d, total - d) = sigma_fs;
        joint->matrix.bottomLeftCorner(total - d, d) = sigma_fs.transpose();
        joint->matrix.bottomRightCorner(total - d, total - d) = sigma_ss;
      }
      joints[step] = std::move(joint);
    }
  }
}

}  // namespace calibgraph
