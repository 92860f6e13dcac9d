"""`make generate`: robot files -> generated/<robot>/ (CasADi Functions, manifest, C99).

Usage: ``ramgen generate ROBOT.toml ... --out DIR`` (``python -m ramgen.derive``).  Every robot file is validated
and derived before anything is written; the results are rendered into a staging folder
and moved into place together.  Errors are one line naming the file and field (exit 2).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import shutil
import sys
import tomllib
from pathlib import Path

import numpy as np

from ramgen import __version__
from ramgen.control.gains import spec as gain_spec
from ramgen.control.laws import LawOptions, controller_support
from ramgen.control.layouts import diag_layout, gains_layout, input_layout, state_layout
from ramgen.control.step import build_step
from ramgen.describe.load import load_robot
from ramgen.describe.planar import Robot
from ramgen.describe.urdf import SpatialRobot
from ramgen.errors import DescriptionError
from ramgen.output import out_problem
from ramgen.model.loader import GeneratedModel
from ramgen.model.loader import task_rows as model_task_rows
from ramgen.paths import SCENARIOS
from ramgen.scenario.sensing import MAX_LATENCY
from ramgen.sim.plant import build_plant_substep, plant_layout
from ramgen.tasks import kind as task_kind

from . import emit
from .functions import model_functions
from .model import Model, derive_model
from .provenance import generator_hash
from .spatial import derive_spatial

# one derivation per kind of robot description, each returning a model with the generator's
# interface (sx(), physical_values(), manifest_extra(); derive.model.Model)
DERIVATIONS = {Robot: derive_model, SpatialRobot: derive_spatial}


def _rel(path: Path) -> str:
    try:
        return path.resolve().relative_to(emit.ROOT).as_posix()
    except ValueError:
        return path.name


def _fmt(v: float) -> str:
    return repr(float(v))


def _check_finite(model: Model, robot_file: Path):
    """Derived parameters must be finite numbers (huge inputs can overflow)."""
    for vec in (model.theta_d, model.theta_k, model.kin_base):
        for p in vec:
            if not math.isfinite(p.value):
                raise DescriptionError(str(robot_file), p.name, f"derived value is not finite ({p.value!r}); "
                                       "check the magnitudes in the robot file")


def _params(ps) -> list[dict]:
    return [{"name": p.name, "formula": str(p.formula), "value": float(p.value),
             "value_str": f"{p.value:.10g}", "value_c": _fmt(p.value)} for p in ps]


def build_context(model: Model, robot_file: Path, gen_hash: str):
    prefix = model.robot.name
    specs = model_functions(model)
    kernels = [emit.kernel_copy(s.function, f"{prefix}_{s.quantity}_kernel") for s in specs]
    records = [emit.function_record(s, k.name()) for s, k in zip(specs, kernels)]
    row, tasks = 0, []
    grouped = any(t.level != i + 1 for i, t in enumerate(model.robot.tasks))   # a level of several tasks
    for t, tm in zip(model.robot.tasks, model.tasks):
        entry = {"name": t.name, "kind": t.kind, "frame_from": t.frame_from,
                 "frame_to": t.frame_to, "dim": tm.dim, "row": row}
        if grouped:
            entry["level"] = t.level
        if getattr(task_kind(t.kind), "AXES", False):   # rows of a 3-vector in the base frame: x, y, z
            entry["axes"] = "".join("xyz"[r] for r in t.rows)
        extra = getattr(task_kind(t.kind), "manifest_entry", None)   # a kind's own fields (joint: unit)
        if extra is not None:
            entry.update(extra(t, model.robot))
        tasks.append(entry)
        row += tm.dim
    ctx = {
        "prefix": prefix,
        "PREFIX": prefix.upper(),
        "guard": f"{prefix.upper()}_MODEL_H",
        "description": model.robot.description,
        "generator": emit.GENERATOR,
        "robot_file": _rel(robot_file),
        "robot_hash": model.robot.source_hash,
        "generator_hash": gen_hash,
        "version": __version__,
        "tools": emit.tool_versions(),
        "n": model.n,
        "m": model.m,
        "gravity": list(model.robot.gravity),
        "tasks": tasks,
        "theta_d": _params(model.theta_d),
        "theta_k": _params(model.theta_k),
        "kin_base": _params(model.kin_base),
        "theta_k_monomials": model.theta_k_monomials,
        "physical_values": model.physical_values(),
        "equivalent_link": {k: {"formula": str(p.formula), "value": p.value}
                            for k, p in model.equivalent.items()},
        "coupling": [{"name": c.name, "pairs": [list(p) for p in c.pairs]} for c in model.coupling],
        "functions": records,
    }
    ctx.update(model.manifest_extra())
    return ctx, specs, kernels


def _carry_robot_file(robot_file: Path, dest: Path) -> str | None:
    """A robot file from outside the checkout travels with its model (the MuJoCo plant and the
    video read it): copied to ``robot/`` in the generated folder, with the URDF it names at
    the same relative path; returns that path (None: inside the checkout, found there)."""
    try:
        Path(robot_file).resolve().relative_to(emit.ROOT)
        return None
    except ValueError:
        pass
    src = Path(robot_file)
    (dest / "robot").mkdir()
    shutil.copyfile(src, dest / "robot" / src.name)
    head = tomllib.loads(src.read_text(encoding="utf-8")).get("robot", {})
    urdf = head.get("urdf")
    if isinstance(urdf, str) and ".." not in Path(urdf).parts and not Path(urdf).is_absolute():
        (dest / "robot" / urdf).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src.parent / urdf, dest / "robot" / urdf)
    return f"robot/{src.name}"


def render_robot(model: Model, robot_file: Path, dest: Path, gen_hash: str):
    dest.mkdir(parents=True)
    carried = _carry_robot_file(robot_file, dest)
    ctx, specs, kernels = build_context(model, robot_file, gen_hash)
    if carried:
        ctx["robot_source"] = carried
    for spec in specs:
        emit.write_function(spec.function, dest / f"{spec.function.name()}.casadi")
    env = emit.environment()
    prefix = ctx["prefix"]
    c_ctx = dict(ctx, casadi_code=emit.casadi_c(f"{prefix}_model", kernels))
    render(env, dest, c_ctx, [("model.h.jinja", f"{prefix}_model.h", "model functions, C99 API"),
                              ("model.c.jinja", f"{prefix}_model.c", "model functions, C99")])
    manifest = {k: v for k, v in ctx.items() if k not in ("PREFIX", "guard")}
    # the model as the runtime sees it, from the Functions in memory (nothing read back)
    gm = GeneratedModel(prefix, dest, manifest, functions={s.quantity: s.function for s in specs})
    unsupported = controller_support(gm)
    if unsupported:  # the model is still useful (see controller_support)
        manifest["controllers_unsupported"] = unsupported
    manifest["controllers"], steps = ({}, {}) if unsupported else controllers(gm, dest)
    substep = build_plant_substep(gm)
    manifest["plant"] = plant(substep, gm, dest)
    manifest["c_controllers"] = render_c_runtime(gm, dest, ctx, env, steps, substep)
    gains = render_gains(gm, dest, ctx, env, manifest["c_controllers"])
    if gains:
        manifest["gains_header"] = gains
    manifest["files"] = sorted(p.name for p in dest.iterdir()) + ["manifest.json"]
    (dest / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")


def default_scenario(name: str) -> Path | None:
    """The scenario that <robot>_gains.h is filled from: the first scenarios/*.toml (by
    file name) that runs this robot with the shipped law (scheme ram, law default)."""
    for path in sorted(SCENARIOS.glob("*.toml")):
        head = tomllib.loads(path.read_text(encoding="utf-8")).get("scenario", {})
        if (head.get("robot") == name and head.get("scheme", "ram") == "ram"
                and head.get("law", "default") == "default"):
            return path
    return None


def render_gains(gm: GeneratedModel, dest: Path, base: dict, env, c_out: dict) -> dict | None:
    """<robot>_gains.h: <variant>_gains_default() and <variant>_init_default() with the
    values of the robot's scenario, exactly as the scenario loader packs them."""
    path = default_scenario(gm.name)
    if path is None or not c_out:
        return None
    from ramgen.errors import DescriptionError
    from ramgen.scenario.parse import load_scenario
    from ramgen.sim.simulate import gains_vector
    try:
        sc = load_scenario(path, model=gm)
    except DescriptionError as exc:   # a scenario written for the robot's previous task stack, say
        print(f"note: no {gm.name}_gains.h: {exc}", file=sys.stderr)
        return None
    est = sc.estimates
    flat = {"theta_d0": est["theta_d"], "theta_k0": est["theta_k"], "theta_dk0": est["theta_dk"],
            "D0": est["D"], "P_d0": np.asarray(est["P_d"]).flatten(order="F"),
            "P_k0": np.asarray(est["P_k"]).flatten(order="F")}
    variants = []
    for opts in C_VARIANTS:
        if opts.tag not in c_out:
            continue
        scv = sc.with_overrides(scheme=opts.scheme, law=opts.law, resolution=opts.resolution)
        GL, vec = gains_layout(gm, opts), gains_vector(scv)
        blocks = [{"name": b.name, "size": b.size, "vals": [_fmt(v) for v in vec[GL.slice(b.name)]]}
                  for b in GL.blocks]
        names = ["theta_d0", "theta_k0"] + (["theta_dk0", "D0", "P_d0", "P_k0"] if opts.scheme == "ram" else [])
        init = [{"name": a, "size": len(flat[a]), "vals": [_fmt(v) for v in flat[a]]} for a in names]
        variants.append({"p": c_out[opts.tag]["c_name"], "P": c_out[opts.tag]["c_name"].upper(), "tag": opts.tag, "gains": blocks, "init": init})
    fname = f"{gm.name}_gains.h"
    ctx = {k: base[k] for k in ("generator", "robot_file", "robot_hash", "version", "tools")}
    ctx.update(robot=gm.name, guard=f"{gm.name.upper()}_GAINS_H", variants=variants, scenario=_rel(path),
               scenario_hash=hashlib.sha256(path.read_bytes()).hexdigest(), rate=sc.rate)
    render(env, dest, ctx, [("gains.h.jinja", fname, "gains and initial estimates from a scenario")])
    return {"file": fname, "scenario": _rel(path)}


C_VARIANTS = (LawOptions("ram", "default"), LawOptions("ram", "paper"), LawOptions("ch"))


def render(env, dest: Path, ctx: dict, artifacts):
    """Render each (template, output file, title) with the context: the one place that
    turns templates into files."""
    for template, fname, title in artifacts:
        (dest / fname).write_text(env.get_template(template).render(ctx=dict(ctx, file=fname, title=title)))


def plant(f, gm: GeneratedModel, dest: Path) -> dict:
    emit.write_function(f, dest / f"{f.name()}.casadi")
    return {"function": f.name(), "file": f"{f.name()}.casadi", "ops": emit.op_counts(f),
            "params": plant_layout(gm).describe()}


def _c_names(prefix: str, tag: str) -> str:
    """C name of a controller variant: <robot>_ram (default law), <robot>_ch."""
    return f"{prefix}_{'ram' if tag == 'ram_default' else tag}"


def stack_bound(scalars: int) -> int:
    """The stack figure the header states: 1.5 x the largest SX function's scalars (measured
    frames: 0.98-1.04 x at -O2/-O3 for the graph emitter's functions, up to 1.35 x for
    CasADi's unrolled ones), plus 3 kB for the step, step_flat, the kernel and the small
    kernels it inlines (up to 2.2 kB measured at -O3), rounded up to 256 bytes; the work arrays
    and copies are the caller's work struct.  tests/test_usability.py checks it against gcc's
    -fstack-usage of the deepest call chain below the step, -O0 to -O3 and -Os."""
    return -(-(12 * scalars + 3072) // 256) * 256


def task_rows(gm: GeneratedModel) -> list[str]:
    """Each task row as the header documents it: name, what it is, its unit."""
    return [f"{r.name}: {r.what} [{r.unit}]" for r in model_task_rows(gm.tasks)]


def render_c_runtime(gm: GeneratedModel, dest: Path, base: dict, env, steps: dict, sub) -> dict:
    """Embeddable C: one controller API per C variant, the plant step, the sim drivers."""
    prefix = gm.name
    common = {k: base[k] for k in ("generator", "robot_file", "robot_hash", "version", "tools")}
    IL, PL = input_layout(gm), plant_layout(gm)
    out, sim_variants = {}, []
    for opts in C_VARIANTS:
        if opts.tag not in steps:
            continue
        p = _c_names(prefix, opts.tag)
        kernel = emit.kernel_copy(steps[opts.tag], f"{p}_step_kernel")
        SL, GL, DL = state_layout(gm, opts), gains_layout(gm, opts), diag_layout(gm)
        if opts.scheme == "ram":
            init_args = [{"name": "theta_d0", "field": "theta_d", "size": len(gm.theta_d), "required": True},
                         {"name": "theta_k0", "field": "theta_k", "size": len(gm.theta_k), "required": True},
                         {"name": "theta_dk0", "field": "theta_dk", "size": len(gm.manifest["coupling"]),
                          "required": False},
                         {"name": "D0", "field": "D", "size": gm.n, "required": True},
                         {"name": "P_d0", "field": "P_d", "size": len(gm.theta_d) ** 2, "required": True,
                          "square": len(gm.theta_d)},
                         {"name": "P_k0", "field": "P_k", "size": len(gm.theta_k) ** 2, "required": True,
                          "square": len(gm.theta_k)}]
            if opts.law == "default":
                title = "RAM controller (default law, bounded Gaussian singularity-robust resolution)"
                summary = ("Robust adaptive multi-priority control, eqs 33-43 and 61-66, with ramgen's "
                           "1 kHz discretization (normalized coupling law, exact filters, information-form "
                           "bounded-gain forgetting), a resolution whose damped-inverse gain and lower-level "
                           "joint velocity are bounded, actuator limits with anti-windup, and transition "
                           "shaping.")
            else:
                title = "RAM controller (the paper's laws, forward Euler; needs ~10 kHz)"
                summary = ("Robust adaptive multi-priority control, eqs 33-43 and 61-66, every internal "
                           "state integrated by forward Euler at the control rate, as published.")
        else:
            init_args = [{"name": "theta_d0", "field": "theta_d", "size": len(gm.theta_d), "required": True},
                         {"name": "theta_k0", "field": "theta_k", "size": len(gm.theta_k), "required": True}]
            title = "C-H comparison controller"
            summary = ("Cheah's adaptive Jacobian control with priority resolution by variable-damping "
                       "DLS (eq. 60) and constant-gain gradient laws, forward Euler.")
        work = emit.function_record_work(kernel)
        if kernel.is_a("SXFunction"):   # CasADi's straight-line C keeps its work in scalars: w unused
            work["sz_w"] = 1
        # step_flat hands the kernel the caller's state as its output (the entry state copied
        # aside): every entry of it must be written
        assert all(kernel.sparsity_out(i).is_dense() for i in range(kernel.n_out())), kernel.name()
        code = emit.casadi_c(f"{p}_gen", [kernel])
        # scalar gains: > 0, or >= 0 where the gain table says nonneg (nu, f_v)
        nonneg = [b.name for b in GL.blocks if b.size == 1 and gain_spec(b.name).constraint == "nonneg"]
        positive = [b.name for b in GL.blocks if b.size == 1 and b.name not in nonneg]
        rates = [("lambda_d", "h"), ("lambda_k", "h")] if opts.scheme == "ram" else []
        ctx = dict(common, p=p, P=p.upper(), guard=f"{p.upper()}_H", robot=prefix, scheme=opts.scheme,
                   title=title, summary=summary, n=gm.n, m=gm.m,
                   state=SL.describe(), gains=GL.describe(), inputs=IL.describe(), diag=DL.describe(),
                   state_size=SL.size, gains_size=GL.size, inputs_size=IL.size, diag_size=DL.size,
                   h_offset=GL.offsets["h"], init_args=init_args, n_theta_dk=len(gm.manifest["coupling"]),
                   kernel=kernel.name(), work=work,
                   positive_offsets=[GL.offsets[k] for k in positive]
                   + ([GL.offsets["tau_limit"] + j for j in range(gm.n)] if "tau_limit" in GL else []),
                   nonneg_offsets=[GL.offsets[k] for k in nonneg], task_rows=task_rows(gm),
                   rate_products=[(GL.offsets[a], GL.offsets[b]) for a, b in rates],
                   work_size=work["sz_w"] + 2 * SL.size + GL.size + IL.size + gm.n + DL.size,
                   stack_bytes=stack_bound(emit.kernel_scalars(code)),
                   casadi_code=code)
        render(env, dest, ctx, [("controller.h.jinja", f"{p}.h", title), ("controller.c.jinja", f"{p}.c", title)])
        out[opts.tag] = {"c_name": p, "header": f"{p}.h", "source": f"{p}.c", "work_size": ctx["work_size"]}
        sim_variants.append({"p": p, "P": p.upper(), "state_size": SL.size, "diag_size": DL.size,
                             "nz": 2 * gm.n + SL.size + gm.m, "ny": gm.n + DL.size + gm.m})
    kernel = emit.kernel_copy(sub, f"{prefix}_plant_substep_kernel")
    pctx = dict(common, p=f"{prefix}_plant", P=f"{prefix}_PLANT".upper(), guard=f"{prefix.upper()}_PLANT_H",
                robot=prefix, n=gm.n, params=PL.describe(), params_size=PL.size, h_offset=PL.offsets["h"],
                kernel=kernel.name(), work=emit.function_record_work(kernel),
                casadi_code=emit.casadi_c(f"{prefix}_plant_gen", [kernel]))
    render(env, dest, pctx, [("plant.h.jinja", f"{prefix}_plant.h", "simulated plant"),
                             ("plant.c.jinja", f"{prefix}_plant.c", "simulated plant")])
    if not sim_variants:
        return out
    sctx = dict(common, robot=prefix, guard=f"{prefix.upper()}_SIM_H", n=gm.n, m=gm.m, inputs_size=IL.size,
                theta_kb_offset=PL.offsets["theta_kb"], variants=sim_variants,
                diag_tau_offset=diag_layout(gm).offsets["tau"],
                nz_doc="2 N + state size + M", max_latency=MAX_LATENCY)
    title = "closed-loop simulation drivers"
    render(env, dest, sctx, [("sim.h.jinja", f"{prefix}_sim.h", title), ("sim.c.jinja", f"{prefix}_sim.c", title)])
    return out


def variants(gm: GeneratedModel) -> list[LawOptions]:
    """The controller variants serialized for a robot (others are built on demand)."""
    out = [LawOptions("ram", "default"), LawOptions("ram", "paper")]
    if len(gm.levels) == 2:
        out += [LawOptions("ram", "default", "gaussian"), LawOptions("ram", "default", "exact"),
                LawOptions("ram", "default", "alternative")]
    out.append(LawOptions("ch"))
    return out


def controllers(gm: GeneratedModel, dest: Path) -> tuple[dict, dict]:
    """Serialize the controller steps (ramgen/control/step.py) built from the model just written;
    returns their manifest records and the Functions themselves, by variant tag."""
    out, steps = {}, {}
    for opts in variants(gm):
        f = steps[opts.tag] = build_step(gm, opts)
        emit.write_function(f, dest / f"{f.name()}.casadi")
        out[opts.tag] = {
            "function": f.name(), "file": f"{f.name()}.casadi", "scheme": opts.scheme,
            "law": opts.law, "resolution": opts.resolution, "ops": emit.op_counts(f),
            "code": "structured" if f.is_a("MXFunction") else "unrolled",
            "instructions": f.n_instructions(),
            "state": state_layout(gm, opts).describe(), "gains": gains_layout(gm, opts).describe(),
            "inputs": input_layout(gm).describe(), "diagnostics": diag_layout(gm).describe(),
        }
    return out, steps


def generate(robot_files: list[Path], out_dir: Path) -> list[str]:
    robots = [load_robot(p) for p in robot_files]  # validate all before any work
    for r in robots:
        for note in r.notes:
            print(f"warning: {note}", file=sys.stderr)
    names = [r.name for r in robots]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise DescriptionError(str(robot_files[names.index(sorted(dup)[0])]), "robot.name",
                               f"duplicate robot name {sorted(dup)[0]!r}")
    models = []
    for robot, path in zip(robots, robot_files):
        model = DERIVATIONS[type(robot)](robot)
        _check_finite(model, Path(path))
        models.append(model)
    gen_hash = generator_hash()
    created = not Path(out_dir).exists()
    staging = emit.staging_dir(out_dir)
    try:
        for model, path in zip(models, robot_files):
            render_robot(model, Path(path), staging / model.robot.name, gen_hash)
        emit.atomic_replace(staging, out_dir, names)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        if created and Path(out_dir).exists() and not any(Path(out_dir).iterdir()):
            Path(out_dir).rmdir()
        raise
    shutil.rmtree(staging, ignore_errors=True)
    return names


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="ramgen generate", description=__doc__.splitlines()[0])
    ap.add_argument("robots", nargs="+", type=Path, help="robot description files (TOML)")
    ap.add_argument("--out", type=Path, required=True, help="output folder (one subfolder per robot)")
    args = ap.parse_args(argv)
    problem = out_problem(args.out)
    if problem:
        print(f"error: --out: {problem}", file=sys.stderr)
        return 2
    try:
        names = generate(args.robots, args.out)
    except DescriptionError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:   # writing the output (the staging folder's name is ours: name --out)
        print(f"error: --out: {args.out}: cannot write it ({exc.strerror or exc})", file=sys.stderr)
        return 1
    for n in names:
        print(f"generated {args.out / n}")
    return 0
