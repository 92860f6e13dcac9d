/*
 * step_bench.c: the generated RAM controller step timed inside C.
 *
 * Built by benchmarks/bench.py (gcc -O2 -std=c99, against the generated
 * <robot>_ram.c and <robot>_model.c, in a temporary folder) and run as
 *
 *     step_bench DATA PERIODS BATCHES CALLS
 *
 * DATA: raw little-endian doubles, as bench.py writes them: the state (STATE_SIZE) at the
 * start of the first period, the gains (GAINS_SIZE), then the inputs (INPUTS_SIZE) of
 * PERIODS consecutive periods recorded from a closed-loop run.  Each of the BATCHES rounds
 * times one batch of each of three kinds, in an order rotated from round to round (so that
 * a slow spell of the machine hits all three alike):
 *   restore  every call starts from the recorded state on the inputs of the first period:
 *            the state is restored (memcpy of STATE_SIZE doubles) before every call,
 *            inside the timed region; CALLS calls;
 *   replay   the state is restored before the batch (untimed), then evolves in place over
 *            the PERIODS recorded periods, one call each (the controller retraces the
 *            recorded run); PERIODS calls;
 *   memcpy   the restore of "restore" alone (its cost); CALLS copies.
 * Prints "<kind> <ns per call>" per batch, then "tau_first t0 .. t(n-1)" (the robot's n
 * torques of the first period from the recorded state), "tau_last t0 .. t(n-1)" (last
 * period at the end of a replay) and "status <number of calls that did not return OK>".
 *
 * The robot and variant are chosen at compile time (default: the paper's arm, RAM):
 *     -DRAM_HEADER='"planar2_ram.h"' -DRAM_PREFIX=planar2_ram -DRAM_MACRO=PLANAR2_RAM
 * -DWORK_ON_STACK puts the step's work struct on the stack of a wrapper called per step (the
 * memory layout before the caller-owned work struct), for the side-by-side row of bench.py.
 */
#define _POSIX_C_SOURCE 199309L
#include "bench_step.h"

#ifdef WORK_ON_STACK
/* The layout before the work struct: the work arrays on the step's own stack, per call. */
static int step_call(double *s, const double *in, const double *g, double *tau, double *diag) {
  WORK w;
  return STEP(s, in, g, tau, diag, &w);
}
#else
static WORK work;   /* the step's work memory (the caller's) */

static int step_call(double *s, const double *in, const double *g, double *tau, double *diag) {
  return STEP(s, in, g, tau, diag, &work);
}
#endif

static const char *KINDS[3] = {"restore", "replay", "memcpy"};

int main(int argc, char **argv) {
  double s0[NS], g[NG], s[NS], tau[N], diag[ND], tau_first[N], tau_last[N];
  double *in;
  volatile double sink = 0.0;
  long periods, batches, calls, b, k, bad = 0;
  int i;
  FILE *f;
  if (argc != 5) {
    fprintf(stderr, "usage: %s DATA PERIODS BATCHES CALLS\n", argv[0]);
    return 2;
  }
  periods = atol(argv[2]);
  batches = atol(argv[3]);
  calls = atol(argv[4]);
  if (periods < 1 || batches < 1 || calls < 1) return 2;
  in = malloc(sizeof(double) * NI * (size_t)periods);
  f = fopen(argv[1], "rb");
  if (!in || !f || fread(s0, sizeof(double), NS, f) != NS || fread(g, sizeof(double), NG, f) != NG ||
      fread(in, sizeof(double), NI * (size_t)periods, f) != NI * (size_t)periods) {
    fprintf(stderr, "%s: cannot read %ld doubles\n", argv[1], NS + NG + NI * periods);
    return 2;
  }
  fclose(f);

  /* warm-up (about 20 ms): caches, branch predictors, the CPU's clock */
  for (k = 0; k < 20000; ++k) {
    memcpy(s, s0, sizeof s);
    step_call(s, in, g, tau, diag);
  }

  for (b = 0; b < batches; ++b) {
    for (i = 0; i < 3; ++i) {
      const int kind = (int)((i + b) % 3);
      double t0, t1, n = (double)calls;
      memcpy(s, s0, sizeof s);
      t0 = now_ns();
      if (kind == 0) {
        for (k = 0; k < calls; ++k) {
          memcpy(s, s0, sizeof s);
          bad += step_call(s, in, g, tau, diag) != STEP_OK;
        }
      } else if (kind == 1) {
        for (k = 0; k < periods; ++k) bad += step_call(s, in + NI * k, g, tau, diag) != STEP_OK;
        n = (double)periods;
      } else {
        for (k = 0; k < calls; ++k) {
          memcpy(s, s0, sizeof s);
          sink += s[k % NS];
        }
      }
      t1 = now_ns();
      sink += tau[0];
      printf("%s %.3f\n", KINDS[kind], (t1 - t0) / n);
    }
  }
  memcpy(s, s0, sizeof s);
  step_call(s, in, g, tau_first, diag);
  for (k = 1; k < periods; ++k) step_call(s, in + NI * k, g, tau, diag);
  memcpy(tau_last, periods > 1 ? tau : tau_first, sizeof tau_last);
  printf("tau_first");
  for (i = 0; i < N; ++i) printf(" %.17g", tau_first[i]);
  printf("\ntau_last");
  for (i = 0; i < N; ++i) printf(" %.17g", tau_last[i]);
  printf("\n");
  printf("status %ld\n", bad);
  free(in);
  return sink == 12345.678 ? 1 : 0; /* use sink */
}
