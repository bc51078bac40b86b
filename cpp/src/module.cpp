// Python bindings of calibgraph's hot loops. Each function takes and returns numpy arrays and
// checks their shapes, so a wrong call raises ValueError instead of reading out of bounds.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

#include <stdexcept>
#include <string>

#include "static_detector.h"
#include "triad_norm.h"

namespace nb = nanobind;
using namespace nb::literals;

using Array1 = nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Array2 = nb::ndarray<const double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
using Array3 = nb::ndarray<const double, nb::ndim<3>, nb::c_contig, nb::device::cpu>;
using Out1 = nb::ndarray<nb::numpy, double, nb::ndim<1>>;
using Out2 = nb::ndarray<nb::numpy, double, nb::ndim<2>>;

namespace {

void require(bool ok, const std::string& what) {
  if (!ok) throw nb::value_error(what.c_str());
}

Out1 new_out1(std::size_t n) {
  double* data = new double[n > 0 ? n : 1];
  nb::capsule owner(data, [](void* p) noexcept { delete[] static_cast<double*>(p); });
  return Out1(data, {n}, owner);
}

Out2 new_out2(std::size_t n, std::size_t m) {
  double* data = new double[n * m > 0 ? n * m : 1];
  nb::capsule owner(data, [](void* p) noexcept { delete[] static_cast<double*>(p); });
  return Out2(data, {n, m}, owner);
}

}  // namespace

NB_MODULE(_core, mod) {
  mod.doc() = "calibgraph C++ kernels (static detection, batched triad residuals)";

  mod.def(
      "windowed_variance_norm",
      [](Array2 x, std::size_t half) {
        require(x.shape(1) == 3, "x must have shape (N, 3)");
        require(half >= 1, "half must be >= 1");
        const std::size_t n = x.shape(0);
        Out1 out = new_out1(n);
        {
          nb::gil_scoped_release release;
          calibgraph::windowed_variance_norm(x.data(), n, half, out.data());
        }
        return out;
      },
      "x"_a, "half"_a,
      "Norm of the per-axis variance over a centred window of 2*half+1 samples, for each sample.");

  mod.def(
      "triad_norm_residuals",
      [](Array2 x, Array1 theta, Array3 basis, double g, Array1 inv_sigma, bool jacobian) {
        require(x.shape(1) == 3, "x must have shape (N, 3)");
        require(basis.shape(1) == 3 && basis.shape(2) == 3, "basis must have shape (m, 3, 3)");
        const std::size_t n = x.shape(0), m = basis.shape(0);
        require(theta.shape(0) == m + 6, "theta must have m + 6 entries");
        require(inv_sigma.shape(0) == n, "inv_sigma must have N entries");
        Out1 r = new_out1(n);
        if (!jacobian) {
          calibgraph::triad_norm_residuals(x.data(), n, theta.data(), basis.data(), m, g,
                                           inv_sigma.data(), r.data(), nullptr);
          return nb::make_tuple(r, nb::none());
        }
        Out2 jac = new_out2(n, m + 6);
        calibgraph::triad_norm_residuals(x.data(), n, theta.data(), basis.data(), m, g,
                                         inv_sigma.data(), r.data(), jac.data());
        return nb::make_tuple(r, jac);
      },
      "x"_a, "theta"_a, "basis"_a, "g"_a, "inv_sigma"_a, "jacobian"_a = true,
      "Residuals w_i (g - ||T K (x_i - b)||) and their Jacobian with respect to theta.");
}
