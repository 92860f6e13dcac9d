/*
 * examples/embed/main.c: reference integration of the generated RAM controller.
 *
 * The paper's scenario (scenarios/paper.toml, section 4 of the paper): the 3-DOF planar
 * arm with the unknown bent welding tool tracks a figure-eight with its tool tip (primary
 * task x1, 2 rows, [m]) while holding the squared distance from joint 2 to the tip
 * (subtask x2, 1 row, [m^2]), under 50 % dynamic and ~40 % kinematic uncertainty and the
 * disturbance of eq. 69.  Here the "robot" is the generated simulated plant; on a real
 * arm the three calls marked MEASURE and APPLY are replaced by the encoder read-out, the
 * camera and the motor drivers.
 *
 * Everything is filled by hand, as it would be on a target without a file system; the
 * numbers are those of scenarios/paper.toml, and the arithmetic of the desired trajectory
 * is that of ramgen.scenario.Scenario.desired, so the commanded torque matches the Python
 * run (`ramgen simulate --scenario scenarios/paper.toml`) period for period.
 *
 * Only C99 and the generated headers are used; nothing allocates (the controller state is
 * one struct on the stack, about 1.7 kB, and its work memory another, PAPER_ARM_RAM_WORK_SIZE
 * doubles; beyond them one step uses at most 7936 bytes of stack, the figure
 * paper_arm_ram.h states).
 *
 * Usage: embed [--tau FILE] [--duration SECONDS]
 *   --tau FILE          write the commanded torque of every period to FILE, one line per
 *                       period, 3 values [N m] printed with %.17g
 *   --duration SECONDS  simulated time (default 10 s, the paper's run)
 * Exit status: 0 on success, 1 on any error (a status code other than OK, a torque beyond
 * the safety limit, a bad argument or an I/O error).
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "paper_arm_model.h"
#include "paper_arm_plant.h"
#include "paper_arm_ram.h"

#define PI 3.14159265358979323846 /* M_PI is not part of C99 */
#define H 1e-3                    /* control period [s] (1 kHz) */
#define SUBSTEPS 10               /* RK4 steps of the simulated plant per period (1e-4 s) */
#define TAU_MAX 1e4               /* safety limit on |tau_i| [N m] (scenario limits.tau_max) */
#define NJ PAPER_ARM_RAM_N        /* joints (3) */

/* Desired tasks x_d(t) with their first and second time derivatives.
 *   x_d1 = 0.4730 + 0.3 cos(0.2 pi t)  [m]      (written as sin(w t + 90 deg), as in the TOML)
 *   x_d2 = -0.1241 + 0.3 sin(0.4 pi t) [m]
 *   x_d3 = 0.5054                      [m^2]
 * Each sinusoid term is added with exactly the operations, in the same order, of
 * ramgen.scenario.Scenario.desired (w = 2 pi f, phase = 90 deg * (pi / 180), as
 * math.radians computes it), so the result is bitwise that of the Python runtime. */
static void add_term(double a, double f_hz, double phase_deg, double t, double *x, double *v, double *acc) {
  const double w = 2.0 * PI * f_hz;           /* [rad/s] */
  const double ph = phase_deg * (PI / 180.0); /* [rad] */
  *x += a * sin(w * t + ph);
  *v += a * w * cos(w * t + ph);
  *acc -= a * w * w * sin(w * t + ph);
}

static void desired(double t, double *xd, double *xd_dot, double *xd_ddot) {
  int i;
  xd[0] = 0.4730;
  xd[1] = -0.1241;
  xd[2] = 0.5054;
  for (i = 0; i < 3; ++i) xd_dot[i] = xd_ddot[i] = 0.0;
  add_term(0.3, 0.1, 90.0, t, &xd[0], &xd_dot[0], &xd_ddot[0]);
  add_term(0.3, 0.2, 0.0, t, &xd[1], &xd_dot[1], &xd_ddot[1]);
}

/* Gains of the default law (scenarios/paper.toml [gains]); matrices column-major. */
static const paper_arm_ram_gains GAINS = {
    .h = H,                                     /* control period [s] */
    .alpha = 10.0,                              /* task error gain [1/s] */
    .Kp = {20.0, 0, 0, 0, 20.0, 0, 0, 0, 20.0}, /* 20 I3 [N m s/rad] */
    .Km1 = {0.5, 0, 0, 0.5},                    /* 0.5 I2, primary task gain */
    .Km2 = 0.1,                                 /* subtask gain */
    .lambda_max = 0.1,                          /* maximum damping of the Gaussian SRI */
    .eps = 0.04,                                /* singular region size */
    .Delta = 2e-3,                              /* dead-zone threshold for mu */
    .Rd = {5.0, 0, 0, 0, 5.0, 0, 0, 0, 5.0},    /* 5 I3, prediction-error weight */
    .Rk = {0.8, 0, 0, 0, 0.8, 0, 0, 0, 0.8},    /* 0.8 I3, prediction-error weight */
    .lambda_f = 2.0,                            /* torque filter bandwidth [1/s] */
    .lambda_fk = {20.0, 20.0, 20.0},            /* task filter bandwidths per row [1/s] */
    .L_dk = 1.2,                                /* coupling adaptation gain */
    .S = 0.1,                                   /* coupling leakage [1/s] */
    .L_r = 200.0,                               /* robust bound adaptation gain */
    .N = 0.1,                                   /* robust bound leakage [1/s] */
    .zeta = 0.07,                               /* tanh smoothing width [rad/s] */
    .lambda_d = 1.0,                            /* BGF forgetting rate for P_d [1/s] */
    .k0_d = 20.0,                               /* BGF bound on |P_d|_F */
    .lambda_k = 5.0,                            /* BGF forgetting rate for P_k [1/s] */
    .k0_k = 30.0,                               /* BGF bound on |P_k|_F */
    .T_shape = 0.01,                            /* transition shaping time constant [s] */
    .nu = 5e-5,                                 /* coupling-law normalization */
    .rho_dk = 0.4,                              /* theta_dk's consistency radius (relative) */
    .T_D = 0.05,                                /* s_q filter driving the robust bound's adaptation [s] */
    .tau_limit = {1e300, 1e300, 1e300},         /* actuator limits [N m]: none */
    .b_max = 25.0,                              /* bound on the subtask's damped-inverse gain */
    .b_1 = 40.0,                                /* bound on the primary task's damped-inverse gain */
    .v_max = 2.5,                               /* bound on the subtask's joint velocity [rad/s] */
    .T_v = 0.04,                                /* subtask contribution filter [s] */
    .e_max = 0.05,                              /* clamp of the primary task error in xdot_r [m] */
};

/* Metrics accumulated over the run (the same definitions as ramgen.report.metrics). */
typedef struct {
  double sq_err[2]; /* sum of squared primary task errors on t in [1, 10] s [m^2] */
  long n_err;
  double max_tau[NJ]; /* max |tau_i| [N m] */
  double sum_dtau[NJ]; /* sum over periods of |tau_i(k) - tau_i(k-1)| [N m] */
  double tau_last[NJ];
  long periods;
} metrics;

static void record(metrics *m, const paper_arm_ram_inputs *in, const double *tau, FILE *tau_file) {
  int i;
  if (in->t >= 1.0 && in->t <= 10.0) {
    for (i = 0; i < 2; ++i) m->sq_err[i] += (in->xd[i] - in->x[i]) * (in->xd[i] - in->x[i]);
    ++m->n_err;
  }
  for (i = 0; i < NJ; ++i) {
    if (fabs(tau[i]) > m->max_tau[i]) m->max_tau[i] = fabs(tau[i]);
    if (m->periods > 0) m->sum_dtau[i] += fabs(tau[i] - m->tau_last[i]);
    m->tau_last[i] = tau[i];
  }
  ++m->periods;
  if (tau_file) fprintf(tau_file, "%.17g %.17g %.17g\n", tau[0], tau[1], tau[2]);
}

static int fail(const char *what, int code, double t) {
  fprintf(stderr, "embed: %s failed with status %d at t = %.3f s\n", what, code, t);
  return EXIT_FAILURE;
}

int main(int argc, char **argv) {
  /* Initial estimates (scenarios/paper.toml [estimates]). */
  double theta_d0[PAPER_ARM_N_THETA_D], P_d0[49], P_k0[36];
  const double theta_k0[PAPER_ARM_N_THETA_K] = {0.6, 0.5, 0.2, 0.05, 0.2, 0.1};
  const double D0[NJ] = {0.0, 0.0, 0.0}; /* disturbance bounds [N m] */
  /* Plant: true parameters and the eq. 69 disturbance (scenarios/paper.toml [disturbance]). */
  paper_arm_plant_params plant = {
      .viscous = {0.75, 0.3, 0.075},  /* viscous friction [N m s/rad] */
      .coulomb = {0.1, 0.1, 0.025},   /* Coulomb friction [N m] */
      .bias = {0.5, 0.5, -0.5},       /* constant disturbance [N m] */
      .amplitude = {5.0, 0.25, -0.25}, /* sinusoidal disturbance [N m] */
      .omega = 2.0 * PI * 1.0,        /* 1 Hz [rad/s] */
      .h = H,                         /* control period [s] */
      .tau_limit = {1e300, 1e300, 1e300}, /* actuator limits [N m]: none */
  }; /* .theta_d and .theta_kb (the true values) are copied from the header below */
  /* Joint state of the arm: q(0) = (60, -90, -30) deg, as np.radians converts it. */
  double q[NJ] = {60.0 * (PI / 180.0), -90.0 * (PI / 180.0), -30.0 * (PI / 180.0)}; /* [rad] */
  double qd[NJ] = {0.0, 0.0, 0.0};                                                     /* [rad/s] */
  paper_arm_ram_state st;
  paper_arm_ram_work work; /* the step's work memory: nothing in it carries between calls */
  paper_arm_ram_inputs in;
  paper_arm_ram_outputs out;
  metrics m;
  FILE *tau_file = NULL;
  double duration = 10.0; /* [s] */
  long k, periods;
  int i, rc;
  clock_t c0;

  for (i = 1; i < argc; ++i) {
    if (strcmp(argv[i], "--tau") == 0 && i + 1 < argc) {
      if (!(tau_file = fopen(argv[++i], "w"))) {
        fprintf(stderr, "embed: cannot open %s for writing\n", argv[i]);
        return EXIT_FAILURE;
      }
    } else if (strcmp(argv[i], "--duration") == 0 && i + 1 < argc) {
      char *end;
      duration = strtod(argv[++i], &end);
      if (*end != '\0' || !(duration > 0.0 && duration < 1e6)) {
        fprintf(stderr, "embed: --duration needs a number of seconds in (0, 1e6), got %s\n", argv[i]);
        return EXIT_FAILURE;
      }
    } else {
      fprintf(stderr, "usage: %s [--tau FILE] [--duration SECONDS]\n", argv[0]);
      return EXIT_FAILURE;
    }
  }
  periods = (long)floor(duration / H + 0.5);

  for (i = 0; i < PAPER_ARM_N_THETA_D; ++i) theta_d0[i] = 0.5 * paper_arm_theta_d_true[i];
  for (i = 0; i < 49; ++i) P_d0[i] = (i % 8 == 0) ? 2.5 : 0.0; /* 2.5 I7 */
  for (i = 0; i < 36; ++i) P_k0[i] = (i % 7 == 0) ? 1.5 : 0.0; /* 1.5 I6 */
  memcpy(plant.theta_d, paper_arm_theta_d_true, sizeof plant.theta_d);
  memcpy(plant.theta_kb, paper_arm_theta_kb_true, sizeof plant.theta_kb);
  memset(&m, 0, sizeof m);

  /* theta_dk0 = NULL: the coupling estimate starts at theta_dk(theta_d0, theta_k0). */
  rc = paper_arm_ram_init(&st, theta_d0, theta_k0, NULL, D0, P_d0, P_k0);
  if (rc != PAPER_ARM_RAM_OK) return fail("paper_arm_ram_init", rc, 0.0);

  /* The control loop: one iteration per period h. */
  c0 = clock();
  for (k = 0; k < periods; ++k) {
    in.t = (double)k * H; /* time at the start of the period [s] */
    /* MEASURE: encoders (q [rad], qd [rad/s]) and vision (x: tip [m], squared distance [m^2]). */
    memcpy(in.q, q, sizeof q);
    memcpy(in.qd, qd, sizeof qd);
    rc = paper_arm_x(q, plant.theta_kb, in.x);
    if (rc != PAPER_ARM_OK) return fail("paper_arm_x (vision)", rc, in.t);
    desired(in.t, in.xd, in.xd_dot, in.xd_ddot);
    /* STEP: on an error (NONFINITE_INPUT, NONFINITE_RESULT, ARGUMENT) the state is left
     * untouched and out.tau is 0; a real system would go to its safe stop here. */
    rc = paper_arm_ram_step(&st, &GAINS, &in, &out, &work);
    if (rc != PAPER_ARM_RAM_OK) return fail("paper_arm_ram_step", rc, in.t);
    for (i = 0; i < NJ; ++i)
      if (!(fabs(out.tau[i]) <= TAU_MAX)) return fail("the torque limit check", -1, in.t);
    record(&m, &in, out.tau, tau_file);
    /* APPLY: hold tau [N m] for one period (zero-order hold); here the simulated arm
     * integrates it with SUBSTEPS RK4 steps, disturbance included. */
    rc = paper_arm_plant_step(&plant, SUBSTEPS, in.t, out.tau, q, qd);
    if (rc != PAPER_ARM_PLANT_OK) return fail("paper_arm_plant_step", rc, in.t);
  }

  printf("embed: %ld periods of %g s (%.3f s simulated), loop CPU time %.3f s\n", periods, H,
         periods * H, (double)(clock() - c0) / CLOCKS_PER_SEC);
  if (m.n_err > 0)
    printf("RMS primary task error on [1,10] s [m]: %.6e %.6e\n", sqrt(m.sq_err[0] / m.n_err),
           sqrt(m.sq_err[1] / m.n_err));
  else
    printf("RMS primary task error on [1,10] s [m]: n/a (run shorter than 1 s)\n");
  printf("max |tau| [N m]:  %.6f %.6f %.6f\n", m.max_tau[0], m.max_tau[1], m.max_tau[2]);
  printf("sum |dtau| [N m]: %.6f %.6f %.6f\n", m.sum_dtau[0], m.sum_dtau[1], m.sum_dtau[2]);
  /* After the last step (ramgen.report.metrics reports the state at the start of the last period). */
  printf("final theta_d4 + theta_d6: %.6f (true %.6f)\n", st.theta_d[3] + st.theta_d[5],
         paper_arm_theta_d_true[3] + paper_arm_theta_d_true[5]);
  if (tau_file) {
    const int write_error = ferror(tau_file);
    if (fclose(tau_file) != 0 || write_error) {
      fprintf(stderr, "embed: error writing the torque file\n");
      return EXIT_FAILURE;
    }
  }
  return EXIT_SUCCESS;
}
