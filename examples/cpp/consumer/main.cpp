// examples/cpp/consumer/main.cpp: the paper scenario (as examples/embed/main.c runs it) through
// the C++17 face of the installed ramgen_paper_arm package.
//
// The controller's gains and initial estimates are those of paper_arm_gains.h
// (Controller::create_default()); the plant, q(0) and the figure-eight are written out below
// with the numbers of scenarios/paper.toml and the arithmetic of ramgen.scenario, so the
// torques equal those of examples/embed bit for bit (tests/test_cpp_face.py checks it).
//
// Usage: paper_consumer [--duration SECONDS] [--tau FILE]
//   --duration SECONDS  simulated time (default 10 s)
//   --tau FILE          write the commanded torque of every period (3 values [N m], %.17g)
// Exit status: 0 on success, 1 on any error status, a bad argument or an I/O error.
#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <string>

#include "paper_arm_model.h"
#include "paper_arm_plant.h"
#include "ramgen/paper_arm.hpp"

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kH = 1e-3;        // control period [s]
constexpr int kSubsteps = 10;      // RK4 steps of the plant per period
constexpr double kTauMax = 1e4;    // safety limit on |tau_i| [N m]
using Vec3 = std::array<double, 3>;

// The desired tasks and their derivatives at t (ramgen.scenario.Scenario.desired):
// x_d1 = 0.4730 + 0.3 sin(0.2 pi t + 90 deg), x_d2 = -0.1241 + 0.3 sin(0.4 pi t), x_d3 = 0.5054.
struct Desired {
  Vec3 x{0.4730, -0.1241, 0.5054}, v{}, a{};
  void sine(std::size_t row, double amp, double f_hz, double phase_deg, double t) {
    const double w = 2.0 * kPi * f_hz;
    const double ph = phase_deg * (kPi / 180.0);
    x[row] += amp * std::sin(w * t + ph);
    v[row] += amp * w * std::cos(w * t + ph);
    a[row] -= amp * w * w * std::sin(w * t + ph);
  }
};

Desired desired(double t) {
  Desired d;
  d.sine(0, 0.3, 0.1, 90.0, t);
  d.sine(1, 0.3, 0.2, 0.0, t);
  return d;
}

paper_arm_plant_params paper_plant() {
  paper_arm_plant_params p{};
  std::memcpy(p.theta_d, paper_arm_theta_d_true, sizeof p.theta_d);
  std::memcpy(p.theta_kb, paper_arm_theta_kb_true, sizeof p.theta_kb);
  const Vec3 viscous{0.75, 0.3, 0.075}, coulomb{0.1, 0.1, 0.025}, bias{0.5, 0.5, -0.5}, amp{5.0, 0.25, -0.25};
  for (std::size_t i = 0; i < 3; ++i) {
    p.viscous[i] = viscous[i];
    p.coulomb[i] = coulomb[i];
    p.bias[i] = bias[i];
    p.amplitude[i] = amp[i];
    p.tau_limit[i] = 1e300;  // no actuator limits
  }
  p.omega = 2.0 * kPi * 1.0;  // 1 Hz disturbance [rad/s]
  p.h = kH;
  return p;
}

int fail(const char* what, const std::string& detail, double t) {
  std::fprintf(stderr, "paper_consumer: %s failed (%s) at t = %.3f s\n", what, detail.c_str(), t);
  return EXIT_FAILURE;
}

struct FileCloser {
  void operator()(std::FILE* f) const noexcept { std::fclose(f); }
};

}  // namespace

int main(int argc, char** argv) {
  double duration = 10.0;
  std::unique_ptr<std::FILE, FileCloser> tau_file;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    if (arg == "--tau" && i + 1 < argc) {
      tau_file.reset(std::fopen(argv[++i], "w"));
      if (!tau_file) return fail("opening the torque file", argv[i], 0.0);
    } else if (arg == "--duration" && i + 1 < argc) {
      char* end = nullptr;
      duration = std::strtod(argv[++i], &end);
      if (*end != '\0' || !(duration > 0.0 && duration < 1e6)) return fail("--duration", argv[i], 0.0);
    } else {
      std::fprintf(stderr, "usage: %s [--duration SECONDS] [--tau FILE]\n", argv[0]);
      return EXIT_FAILURE;
    }
  }
  const long periods = static_cast<long>(std::floor(duration / kH + 0.5));

  auto made = ramgen::paper_arm::Controller::create_default();
  if (!made.ok()) return fail("Controller::create_default", ramgen::to_string(made.error()), 0.0);
  auto controller = std::move(made).value();
  const paper_arm_plant_params plant = paper_plant();
  Vec3 q{60.0 * (kPi / 180.0), -90.0 * (kPi / 180.0), -30.0 * (kPi / 180.0)}, qd{}, x{};
  double sq_err[2] = {0.0, 0.0};
  long n_err = 0;

  for (long k = 0; k < periods; ++k) {
    const double t = static_cast<double>(k) * kH;
    if (paper_arm_x(q.data(), plant.theta_kb, x.data()) != PAPER_ARM_OK) return fail("paper_arm_x", "vision", t);
    const Desired d = desired(t);
    const auto tau = controller.step(t, q, qd, x, d.x, d.v, d.a);
    if (!tau.ok()) return fail("Controller::step", ramgen::to_string(tau.error()), t);
    for (double v : tau.value())
      if (!(std::fabs(v) <= kTauMax)) return fail("the torque limit check", std::to_string(v), t);
    if (tau_file) std::fprintf(tau_file.get(), "%.17g %.17g %.17g\n", tau.value()[0], tau.value()[1], tau.value()[2]);
    if (t >= 1.0 && t <= 10.0) {
      for (int i = 0; i < 2; ++i) sq_err[i] += (d.x[i] - x[i]) * (d.x[i] - x[i]);
      ++n_err;
    }
    const int rc = paper_arm_plant_step(&plant, kSubsteps, t, tau.value().data(), q.data(), qd.data());
    if (rc != PAPER_ARM_PLANT_OK) return fail("paper_arm_plant_step", std::to_string(rc), t);
  }

  std::printf("paper_consumer: %ld periods of %g s\n", periods, kH);
  if (n_err > 0)
    std::printf("RMS primary task error on [1,10] s [m]: %.6e %.6e\n", std::sqrt(sq_err[0] / n_err),
                std::sqrt(sq_err[1] / n_err));
  if (tau_file) {
    const bool bad = std::ferror(tau_file.get()) != 0;
    if (std::fclose(tau_file.release()) != 0 || bad) return fail("writing the torque file", "I/O", duration);
  }
  return EXIT_SUCCESS;
}
