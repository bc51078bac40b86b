// See gps_arm.h for the model.
#include "gps_arm.h"

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cmath>

namespace calibgraph {
namespace {

using Mat3 = Eigen::Matrix3d;
using Vec3 = Eigen::Vector3d;
using RowMat = Eigen::Matrix<double, 3, Eigen::Dynamic, Eigen::RowMajor>;

Mat3 skew(const Vec3& a) {
  Mat3 s;
  s << 0.0, -a.z(), a.y(), a.z(), 0.0, -a.x(), -a.y(), a.x(), 0.0;
  return s;
}

// Exp of a rotation vector (Rodrigues).
Mat3 expmap(const Vec3& w) {
  const double th2 = w.squaredNorm();
  const Mat3 W = skew(w);
  if (th2 < 1e-16) return Mat3::Identity() + W + 0.5 * W * W;
  const double th = std::sqrt(th2);
  return Mat3::Identity() + (std::sin(th) / th) * W + ((1.0 - std::cos(th)) / th2) * W * W;
}

struct Common {
  Mat3 R, E;
  Vec3 p, v, r, omega, f, z, acc, jerk_b;  // acc = R f + g; jerk_b: d(R^T a)/dt in the body
  double tau;
};

Common common(const double* T, const double* v, const double* r, double dt, const double* data) {
  Common c;
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) c.R(i, j) = T[4 * i + j];
    c.p(i) = T[4 * i + 3];
    c.v(i) = v[i];
    c.r(i) = r[i];
    c.z(i) = data[i];
    c.omega(i) = data[3 + i];
    c.f(i) = data[6 + i];
  }
  c.tau = data[9] - dt;
  for (int i = 0; i < 3; ++i) c.jerk_b(i) = data[11 + i];
  c.E = expmap(c.omega * c.tau);
  c.acc = c.R * c.f + Vec3(0.0, 0.0, data[10]);
  return c;
}

}  // namespace

void gps_position_arm(const double* T, const double* v, const double* r, double dt, const double* b,
                      const double* data, double* out) {
  const Common c = common(T, v, r, dt, data);
  const Vec3 bias(b[0], b[1], b[2]);
  const Vec3 Er = c.E * c.r;
  const Vec3 wf = c.jerk_b;  // the world acceleration's rate of change, in the body: R^T j = w x f + f'
  const double t = c.tau, t2 = t * t, t3 = t2 * t;
  const Vec3 h = c.p + c.v * t + 0.5 * t2 * c.acc + (t3 / 6.0) * (c.R * wf) + c.R * Er + bias;
  Eigen::Map<Eigen::Matrix<double, 3, 17, Eigen::RowMajor>> J(out);
  J.col(0) = h - c.z;
  J.block<3, 3>(0, 1) = -0.5 * t2 * c.R * skew(c.f) - (t3 / 6.0) * c.R * skew(wf) - c.R * skew(Er);
  J.block<3, 3>(0, 4) = c.R;
  J.block<3, 3>(0, 7) = t * Mat3::Identity();
  J.block<3, 3>(0, 10) = c.R * c.E;
  // d/d(dt) = -d/d(tau); d/dtau [R Exp(omega tau) r] = R E [omega]x r
  J.col(13) = -(c.v + t * c.acc + 0.5 * t2 * (c.R * wf) + c.R * c.E * c.omega.cross(c.r));
  J.block<3, 3>(0, 14) = Mat3::Identity();
}

void gps_velocity_arm(const double* T, const double* v, const double* r, double dt, const double* data,
                      double* out) {
  const Common c = common(T, v, r, dt, data);
  const Vec3 wr = c.omega.cross(c.r);
  const Vec3 Ewr = c.E * wr;
  const Vec3 wf = c.jerk_b;
  const double t = c.tau, t2 = t * t;
  const Vec3 h = c.v + t * c.acc + 0.5 * t2 * (c.R * wf) + c.R * Ewr;
  Eigen::Map<Eigen::Matrix<double, 3, 14, Eigen::RowMajor>> J(out);
  J.col(0) = h - c.z;
  J.block<3, 3>(0, 1) = -t * c.R * skew(c.f) - 0.5 * t2 * c.R * skew(wf) - c.R * skew(Ewr);
  J.block<3, 3>(0, 4).setZero();
  J.block<3, 3>(0, 7) = Mat3::Identity();
  J.block<3, 3>(0, 10) = c.R * c.E * skew(c.omega);
  J.col(13) = -(c.acc + t * (c.R * wf) + c.R * c.E * c.omega.cross(wr));
}

}  // namespace calibgraph
