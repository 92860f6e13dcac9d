"""Generation time of random serial arms with generic frames, before/after the modular
base-parameter reduction, side by side on the same machine.

Each arm is draw i of ``benchmarks/family.py`` (``arm03``: 7 joints, ``arm07``: 6, ...),
written to a temporary folder and generated twice in child processes, one after the
other: "exact" with every rank test and elimination of the base-parameter and kinematic
reductions over the rationals (``derive.baseparams._exact_reduction``, the former path),
"modular" as shipped (``reduce_columns``: rank tests mod a prime, the echelon form rebuilt
by multi-modular reconstruction and verified exactly).  Both outputs are compared file by
file (only the manifest's generator hash may differ: it hashes the generator's source, which
is the same here, so nothing differs).

    .venv/bin/python benchmarks/generate_generic.py [--arms 7,3] [--skip-exact]

Prints one row per arm: n, wall time of each run (s), their ratio, whether the outputs agree.
"""
from __future__ import annotations

import argparse
import filecmp
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import family  # noqa: E402

CHILD = """
import sys
from ramgen.derive import baseparams, spatial
if sys.argv[1] == "exact":
    spatial.reduce_columns = baseparams.reduce_columns = (
        lambda rows, ncols, seed, min_samples=1: baseparams._exact_reduction(rows, ncols, seed, min_samples))
from ramgen.derive.generate import main
sys.exit(main(["--out", sys.argv[2], sys.argv[3]]))
"""


def run(mode: str, robot: Path, out: Path) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", CHILD, mode, str(out), str(robot)], check=True,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def same(a: Path, b: Path) -> bool:
    cmp = filecmp.dircmp(a, b)
    if cmp.left_only or cmp.right_only or cmp.funny_files:
        return False
    _, diff, err = filecmp.cmpfiles(a, b, cmp.common_files, shallow=False)
    return not diff and not err and all(same(a / d, b / d) for d in cmp.common_dirs)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arms", default="7,3", help="family draws (comma-separated indices)")
    ap.add_argument("--skip-exact", action="store_true", help="time the modular path only")
    args = ap.parse_args(argv)
    print(f"{'arm':8} {'n':>2} {'exact [s]':>10} {'modular [s]':>12} {'ratio':>6}  outputs")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for i in (int(x) for x in args.arms.split(",")):
            d = family.write_urdf_draw(i, tmp / f"draw{i}")
            robot = Path(d["robot"])
            t_mod = run("modular", robot, tmp / f"mod{i}")
            if args.skip_exact:
                print(f"{d['name']:8} {d['n']:>2} {'-':>10} {t_mod:>12.1f} {'-':>6}  -", flush=True)
                continue
            t_ex = run("exact", robot, tmp / f"ex{i}")
            agree = "identical" if same(tmp / f"mod{i}", tmp / f"ex{i}") else "DIFFER"
            print(f"{d['name']:8} {d['n']:>2} {t_ex:>10.1f} {t_mod:>12.1f} {t_ex / t_mod:>6.1f}  {agree}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
