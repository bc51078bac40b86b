// See mag_flight.h for the model.
#include "mag_flight.h"

#include <Eigen/Core>

#include "so3.h"

namespace calibgraph {

void mag_field(const double* T, const double* m_e, const double* b, const double* R_bm, double delta,
               const double* omega, const double* tau0, const double* m, std::size_t n, double* out,
               const double* c, const double* current) {
  using so3::Mat3;
  using so3::Vec3;
  using so3::skew;
  Mat3 R;
  Vec3 p;
  so3::pose(T, R, p);
  const Mat3 A = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(R_bm);
  const Vec3 field(m_e[0], m_e[1], m_e[2]), bias(b[0], b[1], b[2]), w(omega[0], omega[1], omega[2]);
  const Vec3 body0 = R.transpose() * field;  // the field in the body at the keyframe
  const bool motor = c != nullptr && current != nullptr;
  const Vec3 per_amp = motor ? Vec3(c[0], c[1], c[2]) : Vec3::Zero();
  const std::size_t width = motor ? 20 : 17;
  for (std::size_t i = 0; i < n; ++i) {
    const double tau = tau0[i] - delta;
    const Mat3 Et = so3::expmap(w * tau).transpose();
    const Vec3 body = Et * body0;  // R(tau)^T m_e
    const Vec3 y = A.transpose() * body;
    Eigen::Map<Eigen::Matrix<double, 3, Eigen::Dynamic, Eigen::RowMajor>> J(out + 3 * width * i, 3, width);
    J.col(0) = y + bias - Vec3(m[3 * i], m[3 * i + 1], m[3 * i + 2]);
    if (motor) {
      J.col(0) += current[i] * per_amp;
      J.block<3, 3>(0, 17) = current[i] * Mat3::Identity();
    }
    // R(tau)^T = Exp(omega tau)^T Exp(-dtheta) R^T: d/dtheta = E^T [R^T m_e]x
    J.block<3, 3>(0, 1) = A.transpose() * Et * skew(body0);
    J.block<3, 3>(0, 4).setZero();
    J.block<3, 3>(0, 7) = A.transpose() * Et * R.transpose();
    J.block<3, 3>(0, 10) = Mat3::Identity();
    J.block<3, 3>(0, 13) = skew(y);  // Exp(-dphi) R_bm^T
    // d/dtau Exp(omega tau)^T x = -omega x (Exp(omega tau)^T x); d/ddelta = -d/dtau
    J.col(16) = A.transpose() * w.cross(body);
  }
}

}  // namespace calibgraph
