// Small SO(3) helpers shared by the height and in-flight magnetometer kernels.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>  // cross
#include <cmath>

namespace calibgraph {
namespace so3 {

using Mat3 = Eigen::Matrix3d;
using Vec3 = Eigen::Vector3d;

inline Mat3 skew(const Vec3& a) {
  Mat3 s;
  s << 0.0, -a.z(), a.y(), a.z(), 0.0, -a.x(), -a.y(), a.x(), 0.0;
  return s;
}

// Exp of a rotation vector (Rodrigues).
inline Mat3 expmap(const Vec3& w) {
  const double th2 = w.squaredNorm();
  const Mat3 W = skew(w);
  if (th2 < 1e-16) return Mat3::Identity() + W + 0.5 * W * W;
  const double th = std::sqrt(th2);
  return Mat3::Identity() + (std::sin(th) / th) * W + ((1.0 - std::cos(th)) / th2) * W * W;
}

// The rotation and translation of a 4x4 row-major pose.
inline void pose(const double* T, Mat3& R, Vec3& p) {
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) R(i, j) = T[4 * i + j];
    p(i) = T[4 * i + 3];
  }
}

}  // namespace so3
}  // namespace calibgraph
