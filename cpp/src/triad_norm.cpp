#include "triad_norm.h"

#include <Eigen/Core>
#include <cmath>
#include <vector>

namespace calibgraph {

void triad_norm_residuals(const double* x, std::size_t n, const double* theta, const double* basis,
                          std::size_t m, double g, const double* inv_sigma, double* r, double* jac) {
  using Mat3 = Eigen::Matrix3d;
  using Vec3 = Eigen::Vector3d;
  Mat3 T = Mat3::Identity();
  std::vector<Mat3> B(m);
  for (std::size_t k = 0; k < m; ++k) {
    B[k] = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(basis + 9 * k);
    T += theta[k] * B[k];
  }
  const Vec3 s(theta[m], theta[m + 1], theta[m + 2]);
  const Vec3 b(theta[m + 3], theta[m + 4], theta[m + 5]);
  const std::size_t cols = m + 6;
  for (std::size_t i = 0; i < n; ++i) {
    const Vec3 d = Vec3(x[3 * i], x[3 * i + 1], x[3 * i + 2]) - b;
    const Vec3 v = s.cwiseProduct(d);
    const Vec3 y = T * v;
    const double norm = y.norm();
    const double w = inv_sigma[i];
    r[i] = w * (g - norm);
    if (jac == nullptr) continue;
    double* row = jac + cols * i;
    if (norm <= 0.0) {
      for (std::size_t c = 0; c < cols; ++c) row[c] = 0.0;
      continue;
    }
    const Vec3 u = y / norm;
    const Eigen::RowVector3d uT = u.transpose() * T;  // u^T T
    for (std::size_t k = 0; k < m; ++k) row[k] = -w * u.dot(B[k] * v);
    for (int j = 0; j < 3; ++j) {
      row[m + j] = -w * uT[j] * d[j];
      row[m + 3 + j] = w * uT[j] * s[j];
    }
  }
}

}  // namespace calibgraph
