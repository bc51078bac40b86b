// See height.h for the models.
#include "height.h"

#include <Eigen/Core>

#include "so3.h"

namespace calibgraph {
namespace {

using so3::Mat3;
using so3::Vec3;
using so3::skew;

struct Keyframe {
  Mat3 R;
  Vec3 p, v, omega, f, acc;  // acc = R f + g e_z
};

Keyframe keyframe(const double* T, const double* v, const double* omega, const double* f, double g) {
  Keyframe k;
  so3::pose(T, k.R, k.p);
  k.v = Vec3(v[0], v[1], v[2]);
  k.omega = Vec3(omega[0], omega[1], omega[2]);
  k.f = Vec3(f[0], f[1], f[2]);
  k.acc = k.R * k.f + Vec3(0.0, 0.0, g);
  return k;
}

// The state carried over tau: RE = R(tau), pt = p(tau), vt = v + tau acc = dp(tau)/dtau, and
// dpt_dth = dp(tau)/dtheta = -1/2 tau^2 R [f]x.
struct Carried {
  Mat3 E, RE, dpt_dth;
  Vec3 pt, vt;
};

Carried carry(const Keyframe& k, double tau) {
  Carried c;
  c.E = so3::expmap(k.omega * tau);
  c.RE = k.R * c.E;
  c.pt = k.p + k.v * tau + 0.5 * tau * tau * k.acc;
  c.vt = k.v + tau * k.acc;
  c.dpt_dth = -0.5 * tau * tau * k.R * skew(k.f);
  return c;
}

}  // namespace

void baro_height(const double* T, const double* v, double bias, double delta, const double* omega,
                 const double* f, double g, const double* tau0, const double* h, std::size_t n, double* out) {
  const Keyframe k = keyframe(T, v, omega, f, g);
  for (std::size_t i = 0; i < n; ++i) {
    const double tau = tau0[i] - delta;
    const Carried c = carry(k, tau);
    Eigen::Map<Eigen::Matrix<double, 1, 12>> J(out + 12 * i);
    J(0) = -c.pt.z() + bias - h[i];
    J.segment<3>(1) = -c.dpt_dth.row(2);
    J.segment<3>(4) = -k.R.row(2);
    J.segment<3>(7) = Eigen::RowVector3d(0.0, 0.0, -tau);
    J(10) = 1.0;
    J(11) = c.vt.z();  // d/ddelta = -d/dtau, d/dtau [-p_z(tau)] = -v_z(tau)
  }
}

void ray_plane(const double* T, const double* v, const double* r, double z_g, double delta,
               const double* omega, const double* f, double g, const double* tau0, const double* d,
               const double* u, std::size_t n, double* out) {
  const Keyframe k = keyframe(T, v, omega, f, g);
  const Vec3 arm(r[0], r[1], r[2]);
  for (std::size_t i = 0; i < n; ++i) {
    Eigen::Map<Eigen::Matrix<double, 1, 15>> J(out + 15 * i);
    const double tau = tau0[i] - delta;
    const Carried c = carry(k, tau);
    const Vec3 ui(u[3 * i], u[3 * i + 1], u[3 * i + 2]);
    const Vec3 Er = c.E * arm, Eu = c.E * ui;
    const double a = (c.RE * ui).z();
    if (!(a >= 0.05)) {
      J.setZero();
      continue;
    }
    const double num = z_g - (c.pt + c.RE * arm).z();
    // e = num / a - d: de = dnum / a - num / a^2 da
    const Eigen::RowVector3d dnum_dth = -(c.dpt_dth - k.R * skew(Er)).row(2);
    const Eigen::RowVector3d da_dth = -(k.R * skew(Eu)).row(2);
    const double dnum_dtau = -(c.vt + c.RE * k.omega.cross(arm)).z();
    const double da_dtau = (c.RE * k.omega.cross(ui)).z();
    J(0) = num / a - d[i];
    J.segment<3>(1) = dnum_dth / a - (num / (a * a)) * da_dth;
    J.segment<3>(4) = -k.R.row(2) / a;
    J.segment<3>(7) = Eigen::RowVector3d(0.0, 0.0, -tau / a);
    J.segment<3>(10) = -c.RE.row(2) / a;
    J(13) = 1.0 / a;
    J(14) = -(dnum_dtau / a - (num / (a * a)) * da_dtau);
  }
}

}  // namespace calibgraph
