/*
 * examples/panda_weld/main.c: the generated Panda controller in a real-time loop.
 *
 * The welding scenario (scenarios/panda_weld.toml): the Franka Panda with an unknown torch
 * follows a seam with a corner with the torch tip (level 1, 3 rows [m]), keeps the torch axis
 * vertical (level 2, the axis' x and y components), and holds the elbow's height (level 3,
 * [m]), through an algorithmic singularity between levels 2 and 3, at 1 kHz, under the
 * Panda's joint torque limits.  Here the "robot" is the generated simulated plant; on a real
 * arm the calls marked MEASURE and APPLY are replaced by the encoder read-out, the tracker
 * and the joint torque interface.
 *
 * The gains and the initial estimates come from the generated panda_gains.h (filled from
 * the same scenario file by `make generate`); the plant's disturbance, the initial pose and
 * the seam are written out below with the numbers of scenarios/panda_weld.toml, and the seam
 * uses the arithmetic of ramgen.scenario._points_row, so the commanded torque matches
 * `ramgen simulate --scenario scenarios/panda_weld.toml` period for period (to round-off).
 *
 * C99 and the generated headers only; nothing allocates.  The controller state is one
 * struct of PANDA_RAM_STATE_SIZE doubles (31 kB) and its work memory one of
 * PANDA_RAM_WORK_SIZE doubles, both static here; beyond them the step's stack use is the
 * figure panda_ram.h states.
 *
 * Usage: panda_weld [--tau FILE] [--duration SECONDS]
 *   --tau FILE          write the commanded torque of every period to FILE, one line per
 *                       period, 7 values [N m] printed with %.17g
 *   --duration SECONDS  simulated time (default 10 s)
 * Exit status: 0 on success, 1 on any error status, a bad argument or an I/O error.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "panda_gains.h"
#include "panda_model.h"
#include "panda_plant.h"
#include "panda_ram.h"

#define PI 3.14159265358979323846
#define H 1e-3       /* control period [s] (1 kHz) */
#define SUBSTEPS 4   /* RK4 steps of the simulated plant per period (2.5e-4 s) */
#define NJ PANDA_RAM_N
#define NX PANDA_RAM_M
#define NPTS 4

/* The seam: per task row, points at times (rest-to-rest quintic segments). */
static const double SEAM_T[NPTS] = {0.0, 1.0, 5.5, 10.0};
static const double SEAM[3][NPTS] = {{0.30706, 0.30706, 0.10706, 0.10706},
                                     {-0.04013, -0.04013, -0.04013, 0.25987},
                                     {0.37021, 0.37021, 0.47021, 0.47021}};
static const double ELBOW_Z = 0.583964; /* level 3: the elbow's height [m] */

/* One row through values at SEAM_T: s(u) = 10u^3 - 15u^4 + 6u^5 on each segment. */
static void points_row(const double *values, double t, double *x, double *v, double *a) {
  int k = 0;
  double T, u, dv, s, ds, dds;
  while (k < NPTS - 2 && SEAM_T[k + 1] <= t) ++k;
  T = SEAM_T[k + 1] - SEAM_T[k];
  u = (t - SEAM_T[k]) / T;
  if (u < 0.0) u = 0.0;
  if (u > 1.0) u = 1.0;
  dv = values[k + 1] - values[k];
  s = u * u * u * (10.0 - 15.0 * u + 6.0 * (u * u));
  ds = 30.0 * (u * u) * ((1.0 - u) * (1.0 - u));
  dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u);
  *x = values[k] + dv * s;
  *v = dv * ds / T;
  *a = dv * dds / (T * T);
}

static void desired(double t, double *xd, double *xd_dot, double *xd_ddot) {
  int r;
  for (r = 0; r < 3; ++r) points_row(SEAM[r], t, &xd[r], &xd_dot[r], &xd_ddot[r]);
  xd[3] = xd[4] = 0.0; /* torch axis vertical: its x, y components */
  xd[5] = ELBOW_Z;
  for (r = 3; r < NX; ++r) xd_dot[r] = xd_ddot[r] = 0.0;
}

static int fail(const char *what, int code, double t) {
  fprintf(stderr, "panda_weld: %s failed with status %d at t = %.3f s\n", what, code, t);
  return EXIT_FAILURE;
}

static panda_ram_state st; /* 31 kB: static, not on a small real-time stack */
static panda_ram_work work; /* the step's work memory: nothing in it carries between calls */

int main(int argc, char **argv) {
  panda_plant_params plant = {
      .viscous = {0.5, 0.5, 0.5, 0.5, 0.1, 0.1, 0.05},
      .coulomb = {0.2, 0.2, 0.2, 0.2, 0.05, 0.05, 0.02},
      .bias = {0.3, -0.3, 0.3, -0.3, 0.05, -0.05, 0.02},
      .amplitude = {1.0, 1.0, -0.5, 0.5, 0.1, 0.1, -0.05},
      .omega = 2.0 * PI * 1.0,
      .h = H,
      .tau_limit = {87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0}, /* the Panda's joint torque limits [N m] */
  };
  double q[NJ] = {0.314, -0.928, -0.371, -2.414, -0.061, 1.684, 1.382}; /* [rad] */
  double qd[NJ] = {0.0};
  double tau_prev[NJ] = {0.0}, max_tau[NJ] = {0.0}, sum_dtau = 0.0, sq_tip = 0.0;
  panda_ram_gains gains;
  panda_ram_inputs in;
  panda_ram_outputs out;
  FILE *tau_file = NULL;
  double duration = 10.0;
  long k, periods, n_tip = 0;
  int i, rc;
  clock_t c0;
  double step_s = 0.0;

  for (i = 1; i < argc; ++i) {
    if (strcmp(argv[i], "--tau") == 0 && i + 1 < argc) {
      if (!(tau_file = fopen(argv[++i], "w"))) {
        fprintf(stderr, "panda_weld: cannot open %s for writing\n", argv[i]);
        return EXIT_FAILURE;
      }
    } else if (strcmp(argv[i], "--duration") == 0 && i + 1 < argc) {
      char *end;
      duration = strtod(argv[++i], &end);
      if (*end != '\0' || !(duration > 0.0 && duration < 1e6)) {
        fprintf(stderr, "panda_weld: --duration needs a number of seconds in (0, 1e6), got %s\n", argv[i]);
        return EXIT_FAILURE;
      }
    } else {
      fprintf(stderr, "usage: %s [--tau FILE] [--duration SECONDS]\n", argv[0]);
      return EXIT_FAILURE;
    }
  }
  periods = (long)floor(duration / H + 0.5);
  memcpy(plant.theta_d, panda_theta_d_true, sizeof plant.theta_d);
  memcpy(plant.theta_kb, panda_theta_kb_true, sizeof plant.theta_kb);
  panda_ram_gains_default(&gains);
  rc = panda_ram_init_default(&st);
  if (rc != PANDA_RAM_OK) return fail("panda_ram_init_default", rc, 0.0);

  for (k = 0; k < periods; ++k) {
    in.t = (double)k * H;
    /* MEASURE: encoders and the tracker (torch tip, torch axis, elbow height). */
    memcpy(in.q, q, sizeof q);
    memcpy(in.qd, qd, sizeof qd);
    rc = panda_x(q, plant.theta_kb, in.x);
    if (rc != PANDA_OK) return fail("panda_x (tracker)", rc, in.t);
    desired(in.t, in.xd, in.xd_dot, in.xd_ddot);
    c0 = clock();
    rc = panda_ram_step(&st, &gains, &in, &out, &work);
    step_s += (double)(clock() - c0) / CLOCKS_PER_SEC;
    if (rc != PANDA_RAM_OK) return fail("panda_ram_step", rc, in.t);
    for (i = 0; i < NJ; ++i) {
      if (fabs(out.tau[i]) > max_tau[i]) max_tau[i] = fabs(out.tau[i]);
      if (k > 0) sum_dtau += fabs(out.tau[i] - tau_prev[i]);
      tau_prev[i] = out.tau[i];
    }
    if (in.t >= 1.0) {
      for (i = 0; i < 3; ++i) sq_tip += (in.xd[i] - in.x[i]) * (in.xd[i] - in.x[i]);
      ++n_tip;
    }
    if (tau_file) {
      for (i = 0; i < NJ; ++i) fprintf(tau_file, "%.17g%c", out.tau[i], i + 1 < NJ ? ' ' : '\n');
    }
    /* APPLY: hold tau for one period; the simulated arm clips it to its limits. */
    rc = panda_plant_step(&plant, SUBSTEPS, in.t, out.tau, q, qd);
    if (rc != PANDA_PLANT_OK) return fail("panda_plant_step", rc, in.t);
  }
  printf("panda_weld: %ld periods of %g s, controller step %.1f us on average\n", periods, H,
         periods ? 1e6 * step_s / periods : 0.0);
  printf("RMS torch tip error after 1 s [mm]: %.4f\n", n_tip ? 1e3 * sqrt(sq_tip / n_tip) : 0.0);
  printf("max |tau| [N m]:");
  for (i = 0; i < NJ; ++i) printf(" %.2f", max_tau[i]);
  printf("\nsum |dtau| [N m]: %.1f\n", sum_dtau);
  if (tau_file) {
    const int write_error = ferror(tau_file);
    if (fclose(tau_file) != 0 || write_error) {
      fprintf(stderr, "panda_weld: error writing the torque file\n");
      return EXIT_FAILURE;
    }
  }
  return EXIT_SUCCESS;
}
