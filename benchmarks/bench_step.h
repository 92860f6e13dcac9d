/*
 * bench_step.h: what benchmarks/step_bench.c and benchmarks/wcet_bench.c share: the robot's
 * controller chosen at compile time (default: the paper's arm, RAM),
 *     -DRAM_HEADER='"panda_ram.h"' -DRAM_PREFIX=panda_ram -DRAM_MACRO=PANDA_RAM
 * its sizes and step under short names, and a monotonic clock in ns.
 */
#ifndef RAMGEN_BENCH_STEP_H
#define RAMGEN_BENCH_STEP_H
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#ifndef RAM_HEADER
#define RAM_HEADER "paper_arm_ram.h"
#define RAM_PREFIX paper_arm_ram
#define RAM_MACRO PAPER_ARM_RAM
#endif
#include RAM_HEADER

#define CAT_(a, b) a##b
#define CAT(a, b) CAT_(a, b)
#define NS CAT(RAM_MACRO, _STATE_SIZE)
#define NI CAT(RAM_MACRO, _INPUTS_SIZE)
#define NG CAT(RAM_MACRO, _GAINS_SIZE)
#define ND CAT(RAM_MACRO, _DIAG_SIZE)
#define N CAT(RAM_MACRO, _N)
#define STEP CAT(RAM_PREFIX, _step_flat)
#define WORK CAT(RAM_PREFIX, _work)
#define STEP_OK CAT(RAM_MACRO, _OK)

static double now_ns(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return 1e9 * (double)ts.tv_sec + (double)ts.tv_nsec;
}

#endif
