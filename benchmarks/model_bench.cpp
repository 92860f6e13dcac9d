// model_bench.cpp: the generated model functions (C) against Pinocchio (C++), same loop.
//
// Built by benchmarks/bench.py with g++ -O2 -DNDEBUG against the headers and
// libpinocchio_default.so of the `pin` wheel (PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION, so
// crba / rnea / computeJointTorqueRegressor run the wheel's precompiled instantiations, the
// code the Python bindings call), and linked with the generated <robot>_model.c
// (gcc -O2 -std=c99).  Run as
//
//     model_bench DATA ROUNDS CALLS
//
// DATA (text, written by bench.py from the Python-built Pinocchio model, so both sides use
// the very same model): nj; per joint: parent, placement rotation (9, row-major),
// translation (3), mass, lever (3), rotational inertia at the COM (9, row-major), axis (0, 1,
// 2: revolute about x, y, z); gravity (3);
// q, qd, qdd (nj each); p_d and theta_d (p_d).  Each round times one batch of CALLS calls of
// every function, in an order rotated from round to round; prints "<name> <ns per call>" per
// batch, then the largest absolute differences of the three pairs.
#include <time.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <string>
#include <vector>

#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/multibody.hpp>

// computeJointTorqueRegressor is an inline template: including regressor.hpp makes g++
// instantiate its whole body here even with the wheel's extern template declaration (about
// 20 s more compile time).  Declared here without `inline`, the call binds to the wheel's
// exported instantiation <double, 0, JointCollectionDefaultTpl, VectorXd, VectorXd, VectorXd>
// in libpinocchio_default.so, the very code the Python binding runs.
namespace pinocchio {
template <typename Scalar, int Options, template <typename, int> class JointCollectionTpl,
          typename ConfigVectorType, typename TangentVectorType1, typename TangentVectorType2>
typename DataTpl<Scalar, Options, JointCollectionTpl>::MatrixXs &computeJointTorqueRegressor(
    const ModelTpl<Scalar, Options, JointCollectionTpl> &model, DataTpl<Scalar, Options, JointCollectionTpl> &data,
    const Eigen::MatrixBase<ConfigVectorType> &q, const Eigen::MatrixBase<TangentVectorType1> &v,
    const Eigen::MatrixBase<TangentVectorType2> &a);
}  // namespace pinocchio

// The robot: -DBENCH_ROBOT=<prefix> -DBENCH_ROBOT_UPPER=<PREFIX> -DBENCH_HEADER='"<prefix>_model.h"'
// (the paper's arm by default).
#ifndef BENCH_ROBOT
#define BENCH_ROBOT paper_arm
#define BENCH_ROBOT_UPPER PAPER_ARM
#define BENCH_HEADER "paper_arm_model.h"
#endif
#define BENCH_CAT_(a, b) a##b
#define BENCH_CAT(a, b) BENCH_CAT_(a, b)
#define GEN(name) BENCH_CAT(BENCH_ROBOT, name)
#define GEN_N BENCH_CAT(BENCH_ROBOT_UPPER, _N)
#define GEN_N_THETA_D BENCH_CAT(BENCH_ROBOT_UPPER, _N_THETA_D)
#include BENCH_HEADER

namespace pin = pinocchio;

static double now_ns() {
  timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return 1e9 * double(ts.tv_sec) + double(ts.tv_nsec);
}

int main(int argc, char **argv) {
  if (argc != 4) {
    std::fprintf(stderr, "usage: %s DATA ROUNDS CALLS\n", argv[0]);
    return 2;
  }
  std::ifstream f(argv[1]);
  int nj = 0;
  f >> nj;
  if (!f || nj != GEN_N) {
    std::fprintf(stderr, "%s: expected %d joints\n", argv[1], GEN_N);
    return 2;
  }
  pin::Model model;
  for (int j = 0; j < nj; ++j) {
    int parent;
    Eigen::Matrix3d R, I;
    Eigen::Vector3d t, c;
    double mass;
    f >> parent;
    for (int a = 0; a < 9; ++a) f >> R(a / 3, a % 3);
    for (int a = 0; a < 3; ++a) f >> t(a);
    f >> mass;
    for (int a = 0; a < 3; ++a) f >> c(a);
    for (int a = 0; a < 9; ++a) f >> I(a / 3, a % 3);
    int axis = 2;
    f >> axis;
    const std::string name = "joint" + std::to_string(j + 1);
    pin::JointIndex jid =
        axis == 0 ? model.addJoint(pin::JointIndex(parent), pin::JointModelRX(), pin::SE3(R, t), name)
        : axis == 1 ? model.addJoint(pin::JointIndex(parent), pin::JointModelRY(), pin::SE3(R, t), name)
                    : model.addJoint(pin::JointIndex(parent), pin::JointModelRZ(), pin::SE3(R, t), name);
    model.appendBodyToJoint(jid, pin::Inertia(mass, c, pin::Symmetric3(I)), pin::SE3::Identity());
  }
  Eigen::Vector3d grav;
  for (int a = 0; a < 3; ++a) f >> grav(a);
  model.gravity.linear(grav);
  Eigen::VectorXd q(nj), qd(nj), qdd(nj), zero = Eigen::VectorXd::Zero(nj);
  for (int a = 0; a < nj; ++a) f >> q(a);
  for (int a = 0; a < nj; ++a) f >> qd(a);
  for (int a = 0; a < nj; ++a) f >> qdd(a);
  int pd = 0;
  f >> pd;
  std::vector<double> theta_d(pd);
  for (int a = 0; a < pd; ++a) f >> theta_d[a];
  if (!f || pd != GEN_N_THETA_D) {
    std::fprintf(stderr, "%s: malformed\n", argv[1]);
    return 2;
  }
  const long rounds = std::atol(argv[2]), calls = std::atol(argv[3]);
  pin::Data data(model);
  // crba's precompiled instantiation takes Eigen::Ref<const VectorXd> (a VectorXd argument
  // would instantiate the algorithm here, compiled with this file's flags)
  const Eigen::Ref<const Eigen::VectorXd> qref(q);

  const int N = GEN_N, P = GEN_N_THETA_D;
  double M[N * N], nle[N], Ydr[N * P];
  const double *qp = q.data(), *qdp = qd.data(), *qddp = qdd.data(), *th = theta_d.data();
  volatile double sink = 0.0;

  const char *names[6] = {"gen_M", "pin_crba", "gen_nle", "pin_rnea", "gen_Ydr", "pin_regressor"};
  auto run = [&](int which) {
    switch (which) {
      case 0: for (long k = 0; k < calls; ++k) GEN(_M)(qp, th, M); sink = sink + M[0]; break;
      case 1: for (long k = 0; k < calls; ++k) pin::crba(model, data, qref); sink = sink + data.M(0, 0); break;
      case 2: for (long k = 0; k < calls; ++k) GEN(_nle)(qp, qdp, th, nle); sink = sink + nle[0]; break;
      case 3: for (long k = 0; k < calls; ++k) pin::rnea(model, data, q, qd, zero); sink = sink + data.tau(0); break;
      case 4: for (long k = 0; k < calls; ++k) GEN(_Ydr)(qp, qdp, qdp, qddp, Ydr); sink = sink + Ydr[0]; break;
      default:
        for (long k = 0; k < calls; ++k) pin::computeJointTorqueRegressor(model, data, q, qd, qdd);
        sink = sink + data.jointTorqueRegressor(0, 0);
    }
  };
  for (int w = 0; w < 6; ++w) run(w);  // warm-up
  for (long r = 0; r < rounds; ++r) {
    for (int i = 0; i < 6; ++i) {
      const int w = int((i + r) % 6);
      const double t0 = now_ns();
      run(w);
      const double t1 = now_ns();
      std::printf("%s %.3f\n", names[w], (t1 - t0) / double(calls));
    }
  }

  // agreement of the pairs (absolute; the values are O(1))
  GEN(_M)(qp, th, M);
  GEN(_nle)(qp, qdp, th, nle);
  GEN(_Ydr)(qp, qdp, qdp, qddp, Ydr);
  Eigen::MatrixXd Mp = pin::crba(model, data, qref);
  Mp.triangularView<Eigen::StrictlyLower>() = Mp.transpose().triangularView<Eigen::StrictlyLower>();
  Eigen::VectorXd rn = pin::rnea(model, data, q, qd, zero);
  Eigen::VectorXd pi(10 * nj);
  for (int j = 1; j <= nj; ++j) pi.segment<10>(10 * (j - 1)) = model.inertias[j].toDynamicParameters();
  Eigen::VectorXd tau_pin = pin::computeJointTorqueRegressor(model, data, q, qd, qdd) * pi;
  double eM = 0, en = 0, eY = 0;
  for (int a = 0; a < N; ++a) {
    for (int b = 0; b < N; ++b) eM = std::max(eM, std::fabs(M[a + b * N] - Mp(a, b)));
    en = std::max(en, std::fabs(nle[a] - rn(a)));
    double y = 0;
    for (int p = 0; p < P; ++p) y += Ydr[a + p * N] * th[p];
    eY = std::max(eY, std::fabs(y - tau_pin(a)));
  }
  std::printf("err_M %.3e\nerr_nle %.3e\nerr_Y %.3e\n", eM, en, eY);
  return sink == 12345.678 ? 1 : 0;
}
