"""The generated controllers on ARM: cross-compiled with gcc-aarch64-linux-gnu under the strict
flags, the paper scenario's and the welding scenario's closed loops (controller + plant, the
generated C) run under qemu-aarch64 give the x86 build's numbers bit for bit with the
project's flags (-std=c99: ISO C, no contraction of a*b + c into an FMA); the difference
with contraction on (-ffp-contract=fast, what gcc's GNU modes do on aarch64) is measured and
printed.  A Cortex-M7 build (arm-none-eabi, double-precision FPU) of the paper arm's
controller compiles clean and reports its sizes.  Missing cross tools skip, saying why
(.ci/run installs them)."""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ramgen.scenario.parse import load_scenario
from ramgen.sim.simulate import gains_vector, initial_state, period_inputs, plant_vector

ROOT = Path(__file__).resolve().parent.parent
GEN = ROOT / "generated"
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2"]
CROSS = shutil.which("aarch64-linux-gnu-gcc")
QEMU = shutil.which("qemu-aarch64")
needs_cross = pytest.mark.skipif(CROSS is None or QEMU is None,
                                 reason="gcc-aarch64-linux-gnu / qemu-user not installed (.ci/run installs them)")

DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include "%(g)s_sim.h"

static double *slurp(const char *path, long n) {
  double *v = malloc(sizeof(double) * (size_t)n);
  FILE *f = fopen(path, "rb");
  if (!v || !f || (long)fread(v, sizeof(double), (size_t)n, f) != n) { fprintf(stderr, "cannot read %%s\n", path); exit(3); }
  fclose(f);
  return v;
}

static void spill(const char *path, const double *v, long n) {
  FILE *f = fopen(path, "wb");
  if (!f || (long)fwrite(v, sizeof(double), (size_t)n, f) != n) { fprintf(stderr, "cannot write %%s\n", path); exit(3); }
  fclose(f);
}

int main(int argc, char **argv) {
  long K, done; int reason = 0;
  double *S0, *G, *PP, *Q, *W, *Z, *Y;
  if (argc != 12) return 2;
  K = atol(argv[1]);
  S0 = slurp(argv[4], atol(argv[5])); G = slurp(argv[6], atol(argv[7])); PP = slurp(argv[8], atol(argv[9]));
  Q = slurp(argv[10], 2 * %(n)d);
  W = slurp(argv[11], K * %(w)d);
  Z = malloc(sizeof(double) * (size_t)(K * %(P)s_SIM_NZ)); Y = malloc(sizeof(double) * (size_t)(K * %(P)s_SIM_NY));
  if (!Z || !Y) return 3;
  done = %(p)s_simulate(K, atoi(argv[2]), atoi(argv[3]), 1e4, S0, G, PP, Q, Q + %(n)d, W, Z, Y, &reason);
  spill("Y.out", Y, K * %(P)s_SIM_NY);
  spill("Z.out", Z, K * %(P)s_SIM_NZ);
  printf("%%ld %%d\n", done, reason);
  return 0;
}
"""


def _case(tmp: Path, scenario: str, duration: float):
    """The inputs of a scenario's RAM closed loop as binary files, and its driver's source."""
    sc = load_scenario(ROOT / "scenarios" / scenario).with_overrides(duration=duration)
    gm, K = sc.model, sc.steps
    W = np.ascontiguousarray(period_inputs(sc, 0, K, None)[:1 + 3 * gm.m].T)
    files = {"S0": initial_state(sc), "G": gains_vector(sc), "PP": plant_vector(sc),
             "Q": np.concatenate([sc.q0, sc.qd0]), "W": W}
    for k, v in files.items():
        np.ascontiguousarray(v, dtype="<f8").tofile(tmp / f"{k}.bin")
    p = f"{gm.name}_ram"
    src = DRIVER % {"g": gm.name, "p": p, "P": p.upper(), "n": gm.n, "w": 1 + 3 * gm.m}
    (tmp / "drv.c").write_text(src)
    args = [str(K), str(sc.substeps), str(sc.vision_every), "S0.bin", str(files["S0"].size), "G.bin",
            str(files["G"].size), "PP.bin", str(files["PP"].size), "Q.bin", "W.bin"]
    sources = [str(GEN / gm.name / f"{gm.name}_{s}.c") for s in ("sim", "model", "plant", "ram", "ram_paper", "ch")]
    return gm, args, sources


def _build_run(cc, flags, tmp: Path, name: str, gm, args, sources, runner=()):
    exe = tmp / name
    b = subprocess.run([cc, *flags, "-I", str(GEN / gm.name), "-o", str(exe), str(tmp / "drv.c"), *sources, "-lm"],
                       capture_output=True, text=True, timeout=900)
    assert b.returncode == 0 and b.stderr == "", b.stderr[-3000:]
    r = subprocess.run([*runner, str(exe), *args], capture_output=True, text=True, cwd=tmp, timeout=900)
    assert r.returncode == 0, r.stderr
    done, reason = map(int, r.stdout.split())
    assert done == int(args[0]) and reason == 0
    out = {k: (tmp / f"{k}.out").read_bytes() for k in ("Y", "Z")}
    for k in out:
        (tmp / f"{k}.out").unlink()
    return out


# the welding loop builds the Panda's C three times and runs it under qemu (minutes, beyond the
# suite's 5): marked slow, run by `make test-slow`, which .ci/run runs after `make test`


@needs_cross
@pytest.mark.parametrize("scenario,duration", [("paper.toml", 1.0),
                                               pytest.param("panda_weld.toml", 0.25, marks=pytest.mark.slow)])
def test_aarch64_closed_loop_is_x86_bit_for_bit(tmp_path, scenario, duration):
    gm, args, sources = _case(tmp_path, scenario, duration)
    native = _build_run("gcc", STRICT, tmp_path, "x86", gm, args, sources)
    arm = _build_run(CROSS, STRICT + ["-static"], tmp_path, "arm", gm, args, sources, runner=(QEMU,))
    assert arm == native   # every torque, diagnostic and state of every period
    fused = _build_run(CROSS, STRICT + ["-static", "-ffp-contract=fast"], tmp_path, "arm_fma", gm, args, sources,
                       runner=(QEMU,))
    K = int(args[0])
    tau_a = np.frombuffer(native["Y"], "<f8").reshape(K, -1)[:, :gm.n]
    tau_b = np.frombuffer(fused["Y"], "<f8").reshape(K, -1)[:, :gm.n]
    d = float(np.max(np.abs(tau_a - tau_b)))
    print(f"{gm.name}: aarch64 -ffp-contract=fast vs ISO C: max |d tau| = {d:.3g} N m over {K} periods "
          f"({'bit for bit' if fused == native else 'differs'})")
    assert np.isfinite(d)


M7 = shutil.which("arm-none-eabi-gcc")
M7_FLAGS = ["-mcpu=cortex-m7", "-mfpu=fpv5-d16", "-mfloat-abi=hard", "-mthumb", "-fstack-usage"]


@pytest.mark.skipif(M7 is None, reason="gcc-arm-none-eabi not installed (.ci/run installs it)")
def test_cortex_m7_build_of_the_paper_arm_controller(tmp_path):
    """The paper arm's controller and model for a Cortex-M7 with its double-precision FPU:
    clean under the strict flags at -O2 and -Os; no writable static data (data + bss = 0: the
    state lives in the caller's structs); sizes and the largest stack frame printed."""
    size = shutil.which("arm-none-eabi-size")
    for opt in ("-O2", "-Os"):
        objs = []
        for unit in ("paper_arm_ram", "paper_arm_model"):
            obj = tmp_path / f"{unit}{opt}.o"
            b = subprocess.run([M7, *STRICT[:-1], opt, *M7_FLAGS, "-c", str(GEN / "paper_arm" / f"{unit}.c"),
                                "-o", str(obj)], capture_output=True, text=True, cwd=tmp_path, timeout=300)
            assert b.returncode == 0 and b.stderr == "", b.stderr[-2000:]
            objs.append(obj)
        frames = [int(line.split("\t")[1]) for su in tmp_path.glob(f"*{opt}.su") for line in su.read_text().splitlines()]
        if size:
            rows = subprocess.run([size, *map(str, objs)], capture_output=True, text=True).stdout.splitlines()[1:]
            for row in rows:
                text, data, bss = map(int, row.split()[:3])
                assert data == 0 and bss == 0, row
            print(f"cortex-m7 {opt}: " + "; ".join(f"{Path(r.split()[5]).name} {r.split()[0]} B text" for r in rows)
                  + f"; largest frame {max(frames)} B")
        assert frames and max(frames) < 16384
