/*
 * wcet_bench.c: the generated RAM controller step, every call of a whole run timed alone.
 *
 * Built by benchmarks/bench.py (gcc -O2 -std=c99, against the generated <robot>_ram.c and
 * <robot>_model.c, in a temporary folder) and run as
 *
 *     wcet_bench DATA PERIODS REPEATS OUT
 *
 * DATA: raw little-endian doubles, as bench.py writes them: the controller state at the
 * start of the run (STATE_SIZE), the gains (GAINS_SIZE), then the inputs (INPUTS_SIZE) of
 * every one of the PERIODS periods of a closed-loop run, as the controller received them.
 * Each of the REPEATS replays starts from the recorded initial state and steps the
 * controller through all PERIODS periods, the state evolving in place, so every call sees
 * the inputs and the state of its period of the recorded run; each call is timed alone
 * (clock_gettime(CLOCK_MONOTONIC) before and after it).  OUT receives the REPEATS x PERIODS
 * times [ns] as raw little-endian doubles, replay after replay.  Prints "status <calls
 * that did not return OK>", "timer <ns of an empty timed region, median of 1001>" and
 * "tau_last t0 .. t(n-1)" (the torques of the last period of the last replay).
 *
 * The robot is chosen at compile time, as for step_bench.c:
 *     -DRAM_HEADER='"panda_ram.h"' -DRAM_PREFIX=panda_ram -DRAM_MACRO=PANDA_RAM
 */
#define _POSIX_C_SOURCE 199309L
#include "bench_step.h"

static WORK work;           /* the step's work memory */
static double s0[NS], s[NS];

static int by_value(const void *a, const void *b) {
  const double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}

int main(int argc, char **argv) {
  double g[NG], tau[N], diag[ND], empty[1001];
  double *in, *times;
  long periods, repeats, r, k, bad = 0;
  int i;
  FILE *f;
  if (argc != 5) {
    fprintf(stderr, "usage: %s DATA PERIODS REPEATS OUT\n", argv[0]);
    return 2;
  }
  periods = atol(argv[2]);
  repeats = atol(argv[3]);
  if (periods < 1 || repeats < 1) return 2;
  in = malloc(sizeof(double) * NI * (size_t)periods);
  times = malloc(sizeof(double) * (size_t)periods * (size_t)repeats);
  f = fopen(argv[1], "rb");
  if (!in || !times || !f || fread(s0, sizeof(double), NS, f) != NS || fread(g, sizeof(double), NG, f) != NG ||
      fread(in, sizeof(double), NI * (size_t)periods, f) != NI * (size_t)periods) {
    fprintf(stderr, "%s: cannot read %ld doubles\n", argv[1], NS + NG + NI * periods);
    return 2;
  }
  fclose(f);
  for (i = 0; i < 1001; ++i) {   /* the timer's own cost */
    const double t0 = now_ns();
    empty[i] = now_ns() - t0;
  }
  qsort(empty, 1001, sizeof(double), by_value);
  for (r = 0; r < repeats; ++r) {
    memcpy(s, s0, sizeof s);
    for (k = 0; k < periods; ++k) {
      const double t0 = now_ns();
      bad += STEP(s, in + NI * k, g, tau, diag, &work) != STEP_OK;
      times[r * periods + k] = now_ns() - t0;
    }
  }
  f = fopen(argv[4], "wb");
  if (!f || fwrite(times, sizeof(double), (size_t)periods * (size_t)repeats, f) != (size_t)periods * (size_t)repeats) {
    fprintf(stderr, "%s: cannot write\n", argv[4]);
    return 2;
  }
  fclose(f);
  printf("status %ld\ntimer %.1f\ntau_last", bad, empty[500]);
  for (i = 0; i < N; ++i) printf(" %.17g", tau[i]);
  printf("\n");
  free(in);
  free(times);
  return 0;
}
