/*
 * examples/rt_loop/main.c: the generated paper arm controller in a POSIX real-time loop.
 *
 * Two threads stand for the two sides of a robot: a controller thread, woken every 1 ms by
 * clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME) on an absolute schedule, runs
 * paper_arm_ram_step; a "robot" thread runs the generated plant (paper_arm_plant_step, the
 * true arm with the disturbance of eq. 69) and its camera (paper_arm_x), as a robot driver
 * would: it takes the torque of period k, advances the simulated arm by one period, and
 * publishes the measurement of period k + 1.  The scenario is the paper's
 * (scenarios/paper.toml), as in examples/embed: the gains and the initial estimates come
 * from the generated paper_arm_gains.h, the plant, q(0) and the figure-eight are written out
 * below with the numbers of the scenario file.
 *
 * Exchange: one struct in memory shared by the two threads (the "driver's mailbox"),
 * guarded by a mutex with priority inheritance and signalled by one condition variable
 * on CLOCK_MONOTONIC.  Why this and not a lock-free seqlock: the two sides run in
 * lockstep (the plant advances exactly one period per controller tick, so the run is
 * deterministic and its torques are those of examples/embed bit for bit), which needs a
 * blocking hand-over in both directions; a condition variable gives it without spinning,
 * priority inheritance bounds the time the controller can be blocked by the lower-priority
 * robot thread holding the mutex (a few copies of 9 doubles), and the controller's wait is
 * bounded (a watchdog of WATCHDOG_S: a robot that stops answering ends the run with an
 * error, where a real system would go to its safe stop).  A driver that only ever samples
 * the latest measurement would use a seqlock (a sequence counter written with __atomic
 * builtins around the copy) instead; a measurement that is not ready when the controller
 * wakes is counted here as "late".
 *
 * Real-time set-up, where permitted: mlockall(MCL_CURRENT | MCL_FUTURE) and SCHED_FIFO
 * (priority 80 for the controller, 79 for the robot thread, through pthread attributes);
 * where refused (no CAP_SYS_NICE / RLIMIT_RTPRIO, RLIMIT_MEMLOCK), one line says which call
 * was refused and why, and the run goes on unlocked / under SCHED_OTHER.  Each thread's
 * stack is touched before its loop.  Nothing allocates, prints or writes a file inside the
 * loop: the timing samples and the torque log are allocated (and touched) before it, the
 * report and the --tau file are written after it.
 *
 * Reported at the end: the wake-up lateness (wake time minus the absolute deadline
 * t0 + k h) p50/p99/max [us], the step time (measurement taken to torque published)
 * p50/p99/max [us], the deadline misses (a torque published after the next wake time),
 * the late measurements, and the RMS primary task error on [1, 10] s as a sanity figure.
 *
 * Usage: rt_loop [--duration SECONDS] [--tau FILE]
 *   --duration SECONDS  run time, real and simulated (default 10 s, at most 3600 s)
 *   --tau FILE          write the commanded torque of every period to FILE (one line per
 *                       period, 3 values [N m], %.17g), as examples/embed does
 * Exit status: 0 on success, 1 on any error (a status code other than OK, a torque beyond
 * the safety limit, a robot that stops answering, a bad argument or an I/O error).
 */
#define _POSIX_C_SOURCE 200809L

#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>

#include "paper_arm_gains.h"
#include "paper_arm_model.h"
#include "paper_arm_plant.h"
#include "paper_arm_ram.h"

#define PI 3.14159265358979323846 /* M_PI is not part of C99 */
#define PERIOD_NS 1000000L        /* control period [ns] (1 kHz) */
#define H 1e-3                    /* the same [s] */
#define SUBSTEPS 10               /* RK4 steps of the simulated plant per period (1e-4 s) */
#define TAU_MAX 1e4               /* safety limit on |tau_i| [N m] (scenario limits.tau_max) */
#define NJ PAPER_ARM_RAM_N        /* joints (3) */
#define PRIO_CONTROL 80           /* SCHED_FIFO priorities */
#define PRIO_ROBOT 79
#define STACK_BYTES (256 * 1024)  /* each thread's stack */
#define STACK_TOUCH (64 * 1024)   /* the part touched before the loop */
#define WATCHDOG_S 1              /* longest wait for the robot's measurement [s] */
#define MAX_DURATION 3600.0       /* [s] */

/* Desired tasks x_d(t), with the arithmetic of ramgen.scenario.Scenario.desired (as in
 * examples/embed/main.c, so that the torques match it bit for bit):
 *   x_d1 = 0.4730 + 0.3 sin(0.2 pi t + 90 deg) [m], x_d2 = -0.1241 + 0.3 sin(0.4 pi t) [m],
 *   x_d3 = 0.5054 [m^2]. */
static void add_sine(double a, double f_hz, double phase_deg, double t, double *x, double *v, double *acc) {
  const double w = 2.0 * PI * f_hz;
  const double ph = phase_deg * (PI / 180.0);
  *x += a * sin(w * t + ph);
  *v += a * w * cos(w * t + ph);
  *acc -= a * w * w * sin(w * t + ph);
}

static void figure_eight(double t, paper_arm_ram_inputs *in) {
  int i;
  in->xd[0] = 0.4730;
  in->xd[1] = -0.1241;
  in->xd[2] = 0.5054;
  for (i = 0; i < 3; ++i) in->xd_dot[i] = in->xd_ddot[i] = 0.0;
  add_sine(0.3, 0.1, 90.0, t, &in->xd[0], &in->xd_dot[0], &in->xd_ddot[0]);
  add_sine(0.3, 0.2, 0.0, t, &in->xd[1], &in->xd_dot[1], &in->xd_ddot[1]);
}

/* The mailbox shared by the controller and the robot. */
typedef struct {
  pthread_mutex_t lock;
  pthread_cond_t changed;
  long meas_seq;           /* number of the period the measurement below belongs to */
  double q[NJ], qd[NJ];    /* encoders [rad], [rad/s] */
  double x[PAPER_ARM_M];   /* camera: tip [m], squared distance [m^2] */
  long cmd_seq;            /* number of the period the torque below is for, -1: none yet */
  double tau[NJ];          /* commanded torque [N m] */
  int stop;                /* set by either side on an error or at the end */
} mailbox;

/* What the run keeps: all of it allocated before the loop. */
typedef struct {
  long periods;
  paper_arm_plant_params plant;
  mailbox box;
  float *lateness_us, *step_us; /* per period */
  double *tau_log;              /* periods x 3, NULL without --tau */
  long misses, late_meas, done;
  double sq_err[2];
  long n_err;
  double max_tau[NJ];
  char error[160]; /* the first error, written by the side that met it */
} run;

static double elapsed_ns(const struct timespec *a, const struct timespec *b) {
  return (double)(b->tv_sec - a->tv_sec) * 1e9 + (double)(b->tv_nsec - a->tv_nsec);
}

static void add_ns(struct timespec *t, long ns) {
  t->tv_nsec += ns;
  while (t->tv_nsec >= 1000000000L) {
    t->tv_nsec -= 1000000000L;
    ++t->tv_sec;
  }
}

static void touch_stack(void) {
  volatile unsigned char buf[STACK_TOUCH];
  memset((void *)buf, 0, sizeof buf);
}

/* Called with the mailbox locked: keep the first error and stop both sides. */
static void stop_locked(run *r, const char *what, int code, long k) {
  if (r->error[0] == '\0') snprintf(r->error, sizeof r->error, "%s failed with status %d in period %ld", what, code, k);
  r->box.stop = 1;
  pthread_cond_broadcast(&r->box.changed);
}

/* The robot: wait for the torque of period k, hold it for one period, publish period k + 1. */
static void *robot_thread(void *arg) {
  run *r = (run *)arg;
  mailbox *b = &r->box;
  double q[NJ], qd[NJ], tau[NJ], x[PAPER_ARM_M];
  long k;
  int rc;
  touch_stack();
  pthread_mutex_lock(&b->lock);
  memcpy(q, b->q, sizeof q);
  memcpy(qd, b->qd, sizeof qd);
  for (k = 0; k < r->periods; ++k) {
    while (b->cmd_seq < k && !b->stop) pthread_cond_wait(&b->changed, &b->lock);
    if (b->stop) break;
    memcpy(tau, b->tau, sizeof tau);
    pthread_mutex_unlock(&b->lock);
    rc = paper_arm_plant_step(&r->plant, SUBSTEPS, (double)k * H, tau, q, qd);
    if (rc == PAPER_ARM_PLANT_OK) rc = paper_arm_x(q, r->plant.theta_kb, x);
    pthread_mutex_lock(&b->lock);
    if (rc != 0) {
      stop_locked(r, "the robot (paper_arm_plant_step / paper_arm_x)", rc, k);
      break;
    }
    memcpy(b->q, q, sizeof q);
    memcpy(b->qd, qd, sizeof qd);
    memcpy(b->x, x, sizeof x);
    b->meas_seq = k + 1;
    pthread_cond_broadcast(&b->changed);
  }
  pthread_mutex_unlock(&b->lock);
  return NULL;
}

/* The controller: one step per absolute deadline t0 + k h. */
static void *control_thread(void *arg) {
  run *r = (run *)arg;
  mailbox *b = &r->box;
  paper_arm_ram_gains gains;
  paper_arm_ram_state st;
  paper_arm_ram_work work;
  paper_arm_ram_inputs in;
  paper_arm_ram_outputs out;
  struct timespec deadline, woke, got, sent, give_up;
  long k;
  int i, rc;

  touch_stack();
  paper_arm_ram_gains_default(&gains);
  rc = paper_arm_ram_init_default(&st);
  if (rc != PAPER_ARM_RAM_OK) {
    pthread_mutex_lock(&b->lock);
    stop_locked(r, "paper_arm_ram_init_default", rc, 0);
    pthread_mutex_unlock(&b->lock);
    return NULL;
  }
  clock_gettime(CLOCK_MONOTONIC, &deadline);
  add_ns(&deadline, PERIOD_NS); /* the first tick one period from now */
  for (k = 0; k < r->periods; ++k) {
    while ((rc = clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &deadline, NULL)) == EINTR) {
    }
    clock_gettime(CLOCK_MONOTONIC, &woke);
    r->lateness_us[k] = (float)(elapsed_ns(&deadline, &woke) * 1e-3);

    /* MEASURE: the measurement of period k (published by the robot after period k - 1). */
    pthread_mutex_lock(&b->lock);
    if (b->meas_seq < k) {
      ++r->late_meas;
      give_up = woke;
      give_up.tv_sec += WATCHDOG_S;
      while (b->meas_seq < k && !b->stop && rc != ETIMEDOUT)
        rc = pthread_cond_timedwait(&b->changed, &b->lock, &give_up);
      if (b->meas_seq < k && !b->stop) stop_locked(r, "waiting for the robot's measurement", rc, k);
    }
    if (b->stop) {
      pthread_mutex_unlock(&b->lock);
      break;
    }
    memcpy(in.q, b->q, sizeof in.q);
    memcpy(in.qd, b->qd, sizeof in.qd);
    memcpy(in.x, b->x, sizeof in.x);
    pthread_mutex_unlock(&b->lock);
    clock_gettime(CLOCK_MONOTONIC, &got);

    /* STEP */
    in.t = (double)k * H;
    figure_eight(in.t, &in);
    rc = paper_arm_ram_step(&st, &gains, &in, &out, &work);
    for (i = 0; rc == PAPER_ARM_RAM_OK && i < NJ; ++i)
      if (!(fabs(out.tau[i]) <= TAU_MAX)) rc = -1; /* the torque limit check */

    /* APPLY */
    pthread_mutex_lock(&b->lock);
    if (rc != PAPER_ARM_RAM_OK) {
      stop_locked(r, "paper_arm_ram_step (or the torque limit check, -1)", rc, k);
      pthread_mutex_unlock(&b->lock);
      break;
    }
    memcpy(b->tau, out.tau, sizeof b->tau);
    b->cmd_seq = k;
    pthread_cond_broadcast(&b->changed);
    pthread_mutex_unlock(&b->lock);
    clock_gettime(CLOCK_MONOTONIC, &sent);

    /* Book-keeping (no allocation, no I/O). */
    r->step_us[k] = (float)(elapsed_ns(&got, &sent) * 1e-3);
    add_ns(&deadline, PERIOD_NS);
    if (elapsed_ns(&deadline, &sent) > 0.0) ++r->misses;
    if (in.t >= 1.0 && in.t <= 10.0) {
      for (i = 0; i < 2; ++i) r->sq_err[i] += (in.xd[i] - in.x[i]) * (in.xd[i] - in.x[i]);
      ++r->n_err;
    }
    for (i = 0; i < NJ; ++i) {
      if (fabs(out.tau[i]) > r->max_tau[i]) r->max_tau[i] = fabs(out.tau[i]);
      if (r->tau_log) r->tau_log[3 * k + i] = out.tau[i];
    }
    r->done = k + 1;
  }
  return NULL;
}

/* Start a thread under SCHED_FIFO at prio; where refused, say so once and use the default. */
static int start_thread(pthread_t *th, void *(*fn)(void *), void *arg, int prio, const char *name, int *fifo) {
  pthread_attr_t attr;
  struct sched_param sp;
  int rc;
  pthread_attr_init(&attr);
  pthread_attr_setstacksize(&attr, STACK_BYTES);
  if (*fifo) {
    sp.sched_priority = prio;
    pthread_attr_setinheritsched(&attr, PTHREAD_EXPLICIT_SCHED);
    pthread_attr_setschedpolicy(&attr, SCHED_FIFO);
    pthread_attr_setschedparam(&attr, &sp);
    rc = pthread_create(th, &attr, fn, arg);
    if (rc == 0) {
      pthread_attr_destroy(&attr);
      return 0;
    }
    printf("rt_loop: SCHED_FIFO priority %d for the %s thread refused (%s): running SCHED_OTHER\n", prio, name,
           strerror(rc));
    *fifo = 0;
    pthread_attr_setinheritsched(&attr, PTHREAD_INHERIT_SCHED);
  }
  rc = pthread_create(th, &attr, fn, arg);
  pthread_attr_destroy(&attr);
  return rc;
}

static int by_value(const void *a, const void *b) {
  const float x = *(const float *)a, y = *(const float *)b;
  return (x > y) - (x < y);
}

static void print_stats(const char *label, float *v, long n) {
  qsort(v, (size_t)n, sizeof *v, by_value);
  printf("%s [us]: p50 %.1f p99 %.1f max %.1f\n", label, v[(n - 1) / 2], v[(long)((double)(n - 1) * 0.99)], v[n - 1]);
}

static int usage_error(const char *msg, const char *arg) {
  fprintf(stderr, "rt_loop: %s%s\n", msg, arg);
  fprintf(stderr, "usage: rt_loop [--duration SECONDS] [--tau FILE]\n");
  return EXIT_FAILURE;
}

int main(int argc, char **argv) {
  static run r; /* static: zeroed, and off the main thread's stack */
  pthread_mutexattr_t ma;
  pthread_condattr_t ca;
  pthread_t control, robot;
  const char *tau_path = NULL;
  FILE *tau_file = NULL;
  double duration = 10.0;
  int i, fifo = 1, locked;
  long k;

  for (i = 1; i < argc; ++i) {
    if (strcmp(argv[i], "--tau") == 0 && i + 1 < argc) {
      tau_path = argv[++i];
    } else if (strcmp(argv[i], "--duration") == 0 && i + 1 < argc) {
      char *end;
      duration = strtod(argv[++i], &end);
      if (*end != '\0' || !(duration > 0.0 && duration <= MAX_DURATION))
        return usage_error("--duration needs a number of seconds in (0, 3600], got ", argv[i]);
    } else {
      return usage_error("unknown or incomplete argument ", argv[i]);
    }
  }
  r.periods = (long)floor(duration / H + 0.5);
  if (r.periods < 1) return usage_error("--duration is shorter than one period: ", argv[argc - 1]);

  /* The plant: true parameters and the eq. 69 disturbance (scenarios/paper.toml [disturbance]). */
  memcpy(r.plant.theta_d, paper_arm_theta_d_true, sizeof r.plant.theta_d);
  memcpy(r.plant.theta_kb, paper_arm_theta_kb_true, sizeof r.plant.theta_kb);
  r.plant.viscous[0] = 0.75, r.plant.viscous[1] = 0.3, r.plant.viscous[2] = 0.075; /* [N m s/rad] */
  r.plant.coulomb[0] = 0.1, r.plant.coulomb[1] = 0.1, r.plant.coulomb[2] = 0.025;  /* [N m] */
  r.plant.bias[0] = 0.5, r.plant.bias[1] = 0.5, r.plant.bias[2] = -0.5;            /* [N m] */
  r.plant.amplitude[0] = 5.0, r.plant.amplitude[1] = 0.25, r.plant.amplitude[2] = -0.25;
  r.plant.omega = 2.0 * PI * 1.0; /* 1 Hz [rad/s] */
  r.plant.h = H;
  for (i = 0; i < NJ; ++i) r.plant.tau_limit[i] = 1e300; /* no actuator limits */

  /* The first measurement: q(0) = (60, -90, -30) deg at rest, and its camera reading. */
  r.box.q[0] = 60.0 * (PI / 180.0), r.box.q[1] = -90.0 * (PI / 180.0), r.box.q[2] = -30.0 * (PI / 180.0);
  if (paper_arm_x(r.box.q, r.plant.theta_kb, r.box.x) != PAPER_ARM_OK) return usage_error("paper_arm_x failed", "");
  r.box.meas_seq = 0;
  r.box.cmd_seq = -1;

  /* Everything the loop touches, allocated and touched before it (the file opened too). */
  if (tau_path && !(tau_file = fopen(tau_path, "w"))) return usage_error("cannot open for writing: ", tau_path);
  r.lateness_us = calloc((size_t)r.periods, sizeof *r.lateness_us);
  r.step_us = calloc((size_t)r.periods, sizeof *r.step_us);
  if (tau_path) r.tau_log = calloc((size_t)r.periods * 3, sizeof *r.tau_log);
  if (!r.lateness_us || !r.step_us || (tau_path && !r.tau_log)) return usage_error("out of memory", "");
  for (k = 0; k < r.periods; ++k) r.lateness_us[k] = r.step_us[k] = 0.0f;

  locked = mlockall(MCL_CURRENT | MCL_FUTURE) == 0;
  if (!locked) printf("rt_loop: mlockall(MCL_CURRENT | MCL_FUTURE) refused (%s): memory not locked\n", strerror(errno));

  pthread_mutexattr_init(&ma);
  if (pthread_mutexattr_setprotocol(&ma, PTHREAD_PRIO_INHERIT) != 0)
    printf("rt_loop: priority-inheritance mutex refused: plain mutex\n");
  pthread_mutex_init(&r.box.lock, &ma);
  pthread_mutexattr_destroy(&ma);
  pthread_condattr_init(&ca);
  pthread_condattr_setclock(&ca, CLOCK_MONOTONIC);
  pthread_cond_init(&r.box.changed, &ca);
  pthread_condattr_destroy(&ca);

  if (start_thread(&control, control_thread, &r, PRIO_CONTROL, "controller", &fifo) != 0)
    return usage_error("cannot start the controller thread", "");
  if (start_thread(&robot, robot_thread, &r, PRIO_ROBOT, "robot", &fifo) != 0) {
    pthread_mutex_lock(&r.box.lock);
    stop_locked(&r, "starting the robot thread", -1, 0);
    pthread_mutex_unlock(&r.box.lock);
    pthread_join(control, NULL);
    return EXIT_FAILURE;
  }
  pthread_join(control, NULL);
  pthread_mutex_lock(&r.box.lock);
  r.box.stop = 1; /* releases the robot if the controller ended early */
  pthread_cond_broadcast(&r.box.changed);
  pthread_mutex_unlock(&r.box.lock);
  pthread_join(robot, NULL);

  if (r.error[0] != '\0') {
    fprintf(stderr, "rt_loop: %s\n", r.error);
    return EXIT_FAILURE;
  }
  printf("rt_loop: %ld periods of %g s (%.3f s), %s, memory %s\n", r.done, H, r.done * H,
         fifo ? "SCHED_FIFO 80 (robot 79)" : "SCHED_OTHER", locked ? "locked" : "not locked");
  print_stats("wake-up lateness", r.lateness_us, r.done);
  print_stats("step time", r.step_us, r.done);
  printf("deadline misses: %ld of %ld (late measurements: %ld)\n", r.misses, r.done, r.late_meas);
  fputs("RMS primary task error on [1,10] s [m]: ", stdout);
  if (r.n_err == 0) puts("n/a (run shorter than 1 s)");
  else printf("%.6e %.6e\n", sqrt(r.sq_err[0] / r.n_err), sqrt(r.sq_err[1] / r.n_err));
  printf("max |tau| [N m]: %.6f %.6f %.6f\n", r.max_tau[0], r.max_tau[1], r.max_tau[2]);

  if (tau_file) {
    int bad;
    for (k = 0; k < r.done; ++k)
      fprintf(tau_file, "%.17g %.17g %.17g\n", r.tau_log[3 * k], r.tau_log[3 * k + 1], r.tau_log[3 * k + 2]);
    bad = ferror(tau_file);
    if (fclose(tau_file) != 0 || bad) return usage_error("error writing the torque file ", tau_path);
  }
  free(r.lateness_us);
  free(r.step_us);
  free(r.tau_log);
  return EXIT_SUCCESS;
}
