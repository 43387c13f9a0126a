"""The native controller FMU: the controller's per-step law in C, its design done at build time.

``python -m controller_fmu build --links N --native --output F.fmu [--config FILE.toml] [--param NAME=VALUE ...]``
(or :func:`build_native_controller_fmu`).

What is the same as the pythonfmu controller FMU (:mod:`controller_fmu.build`)
------------------------------------------------------------------------------
* **The model description.** The pythonfmu controller FMU of the same parameters is built first and its
  ``modelDescription.xml`` reused: every variable with its name, value reference, causality, variability,
  unit, description and start value, ``ModelStructure``, the default experiment.  Only the ``CoSimulation``
  element changes (``modelIdentifier="ControllerNative"``, ``needsExecutionTool="false"``, the source file), and
  the ``guid`` and ``generationTool`` say that this is the native build.  So the one can stand for the other.
* **The design.** :func:`controller_fmu.runtime.design_controller` designs the controller for the build's
  parameters (what the pythonfmu FMU does at ``fmi2ExitInitializationMode``), and everything the run needs is
  written into ``controller_design.h`` as constant tables: the embedding (the GA joint, the virtual constraints'
  coefficients, the Chebyshev series of ``F`` of (53)), and per law the reference table, the ``xi`` profile,
  Theorem 3's ``V`` weights and the sampled-data LQR's gain table (law 1), or per gait of the set the path
  tables, the ``dbar11`` table, the stride sensitivity grid, the zero dynamics' phase rate and the gait's Bezier
  coefficients (law 3).  The mass matrix and bias are the generated code of :mod:`plant_fmu._codegen` for the
  controller's model, translated to C by :func:`plant_fmu.nativebuild.python_to_c` (``controller_gen.h``).
* **The law.** ``native/controller_native.c`` does what :class:`controller_fmu.runtime.ControllerCore`, the
  laws' ``_evaluate`` and :class:`controller_fmu.torque_map.TorqueMap` do, in the same order: the step and
  heel-strike bookkeeping from the inputs ``steps`` and ``t_impact``, the lazy outputs, the torque limits, the
  posture hold.  It runs what the pythonfmu controller runs to rounding (tests/test_native_controller.py).

What is different
-----------------
* Every parameter is fixed at build (FMI 2.0 has no structural parameters; these act as such): a master may
  set a parameter to the value it was built with, and any other value is refused (``fmi2Error``) with a message
  that names ``python -m controller_fmu build --native``.
* Laws 1 (the sampled-data LQR) and 3 (designed gaits, with a gait set) only, and ``measurement = 0`` (no
  observer): another law is refused at build (:class:`NativeBuildError`), ``measurement = 1`` when it is set.

The archive: ``binaries/linux64/ControllerNative.so`` (libc and libm only) and ``sources/`` (the runtime, the
generated headers and the FMI 2.0 headers with their license).
"""
from __future__ import annotations

import hashlib
import shutil
import subprocess
import tempfile
import uuid
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np

from plant_fmu.nativebuild import CFLAGS, FMI_HEADERS, NATIVE_DIR as PLANT_NATIVE_DIR, NativeBuildError, \
    _c_double, _c_string, c_compiler, python_to_c, write_native_fmu

__all__ = ["MODEL_IDENTIFIER", "NativeBuildError", "build_native_controller_fmu", "check_native_support"]

#: the native FMU's modelIdentifier (names its binary)
MODEL_IDENTIFIER = "ControllerNative"
RUNTIME_SOURCE = Path(__file__).with_name("native") / "controller_native.c"
#: the most Chebyshev terms of a table the native runtime evaluates (controller_native.c, MAX_CHEB)
MAX_CHEB = 512
#: the laws the native build has
NATIVE_LAWS = {1: "sampled-data LQR", 3: "designed-gait law"}


def check_native_support(params: dict, n: int) -> None:
    """Refuse, naming the parameter, what the native build does not have: laws 0 (Theorem 3) and 2 (the
    phase-indexed law).

    Raises
    ------
    NativeBuildError
    """
    law = params["law"]
    if law not in NATIVE_LAWS:
        raise NativeBuildError(
            f"parameter law = {law} is not in the native controller build, which has law = 1 (sampled-data LQR) "
            f"and law = 3 (designed gaits); build the pythonfmu controller FMU (python -m controller_fmu build "
            f"--links {n}, without --native) for it")


# ------------------------------------------------------------------------------------- C text

def _arr(name: str, values, ctype: str = "double") -> str:
    """A C definition ``static const double NAME[k] = {...};`` of the values flattened in row-major order (exact
    doubles; an empty array as one 0)."""
    vals = [float(v) for v in np.asarray(values, dtype=float).reshape(-1)]
    if not vals:
        vals = [0.0]
    body = ", ".join(_c_double(v) for v in vals)
    return f"static const {ctype} {name}[{len(vals)}] = {{{body}}};\n"


def _ints(values) -> str:
    """A C initializer ``{a, b, ...}`` of integers."""
    return "{" + ", ".join(str(int(v)) for v in values) + "}"


def _embed(prefix: str, coords, lin, kp: float, kd: float, out: list) -> str:
    """C arrays of one embedding (appended to ``out``) and its ``Embed`` initializer."""
    from .constraints import Poly63
    from .bezier import BezierConstraint
    cs = coords.cset
    nc = len(coords.r)
    cons = []
    for k, fn in enumerate(cs.funcs):
        obj = getattr(fn, "obj", fn)
        if isinstance(obj, Poly63) and cs._poly:
            cons.append(f"{{0, {_c_double(obj._coef())}, {_c_double(obj.h0)}, {_c_double(obj.hT)}, "
                        f"{_c_double(obj.k0)}, 0.0, 0.0, 0, 0, 0, NULL, NULL, NULL, 0.0}}")
        elif isinstance(obj, Poly63):
            A, B = obj._slope_coef() if obj.sloped else (0.0, 0.0)
            cons.append(f"{{1, {_c_double(obj._coef())}, {_c_double(obj.h0)}, {_c_double(obj.hT)}, "
                        f"{_c_double(obj.k0)}, {_c_double(A)}, {_c_double(B)}, 0, 0, 0, NULL, NULL, NULL, 0.0}}")
        elif isinstance(obj, BezierConstraint):
            for tag, arr in (("p", obj._p), ("p1", obj._p1), ("p2", obj._p2)):
                out.append(_arr(f"{prefix}_C{k}_{tag}", arr))
            cons.append(f"{{2, 0.0, {_c_double(obj.h0)}, 0.0, 0.0, 0.0, 0.0, {len(obj._p)}, {len(obj._p1)}, "
                        f"{len(obj._p2)}, {prefix}_C{k}_p, {prefix}_C{k}_p1, {prefix}_C{k}_p2, {_c_double(obj._inv)}}}")
        else:
            raise NativeBuildError(f"the native controller build has no constraint of the type {type(obj).__name__} "
                                   f"(joint {coords.r[k] + 1})")
    if not cons:
        cons = ["{0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0, 0, 0, NULL, NULL, NULL, 0.0}"]
    if len(lin._Fcoef) > MAX_CHEB:
        raise NativeBuildError(f"F's Chebyshev series has {len(lin._Fcoef)} terms (the native runtime: <= {MAX_CHEB})")
    out.append(_arr(f"{prefix}_F", lin._Fcoef))
    lo, hi = lin.domain
    r = list(coords.r) if nc else [0]
    return (f"{{{int(coords.g)}, {_ints(r)}, {_ints(coords.aperm)}, {{{', '.join(cons)}}}, {len(lin._Fcoef)}, "
            f"{prefix}_F, {_c_double(lin._mid)}, {_c_double(lin._half)}, {_c_double(lo)}, {_c_double(hi)}, "
            f"{_c_double(lin.h0)}, {_c_double(kp)}, {_c_double(kd)}}}")


def _lqr_design(sl, n: int) -> str:
    """``controller_design.h`` of a :class:`~controller_fmu.sampled.SampledLQR`."""
    ctrl = sl.ctrl
    out = ["/* law 1: the sampled-data LQR (controller_fmu.sampled.SampledLQR) */\n"]
    em = _embed("E0", ctrl.coords, ctrl.lin, ctrl.kp, ctrl.kd, out)
    tab = np.asarray(ctrl._table.coef, dtype=float)
    if tab.shape[0] > MAX_CHEB:
        raise NativeBuildError(f"the reference table has {tab.shape[0]} Chebyshev terms (the native runtime: "
                               f"<= {MAX_CHEB})")
    out.append(_arr("L_TAB", tab))
    prof = ctrl.ref.profile
    for tag, arr in (("C2", prof.c2), ("C3", prof.c3), ("C4", prof.c4)):
        out.append(_arr(f"L_{tag}", arr[::-1]))          # Horner: highest power first
    rows, kff, inv_h, last = sl._gains[:4]
    cone = sl._gains[4] if len(sl._gains) > 4 else None
    out.append(_arr("L_KZ", np.asarray(rows, dtype=float)))
    out.append(_arr("L_KFF", kff))
    out.append(_arr("L_TGRID", sl.t_grid))
    S = np.asarray(ctrl._S, dtype=float)
    sc = [float(v) for v in ctrl._scale]
    mu, fmin = cone if cone is not None else (0.0, 0.0)
    out.append(
        f"static const Lqr LQR = {{{em}, {_c_double(ctrl.T)}, {tab.shape[0]}, L_TAB, {len(prof.c2)}, {len(prof.c3)}, "
        f"{len(prof.c4)}, L_C2, L_C3, L_C4, {{{', '.join(map(_c_double, sc))}}}, "
        "{" + ", ".join("{" + ", ".join(map(_c_double, row)) + "}" for row in S) + "}, "
        f"L_KZ, L_KFF, {_c_double(inv_h)}, {int(last)}, {1 if cone is not None else 0}, {_c_double(mu)}, "
        f"{_c_double(fmin)}, {{{', '.join(map(_c_double, ctrl._q_ref_T))}}}, "
        f"{{{', '.join(map(_c_double, ctrl._qd_ref_T))}}}, {{{', '.join(map(_c_double, ctrl._xi_r_T))}}}, "
        f"{_c_double(ctrl._end_mu3)}, {_c_double(ctrl._end_N)}, {_c_double(ctrl.hold_kp)}, "
        f"{_c_double(ctrl.hold_kd)}}};\n")
    # checks the runtime relies on
    if not np.asarray(rows).shape[1] == 2 * n:
        raise NativeBuildError(f"the LQR gain table has {np.asarray(rows).shape[1]} columns, not {2 * n}")
    return "".join(out)


def _gait_law(prefix: str, law, n: int, out: list) -> str:
    """C arrays of one :class:`~controller_fmu.gait_law.GaitLaw` (appended to ``out``) and its initializer."""
    from . import gait_law as gl
    if law.output != "qga":
        raise NativeBuildError(f"the native controller build has the gait law's output 'qga' only, not {law.output!r}")
    em = _embed(f"{prefix}E", law.coords, law.lin, law.tmap.kp, law.tmap.kd, out)
    tab = np.asarray(law._tab.coef, dtype=float)
    Pd = np.asarray(law._Pd, dtype=float)
    if max(tab.shape[0], law._d11.coef.shape[0]) > MAX_CHEB:
        raise NativeBuildError(f"the gait's tables have {tab.shape[0]} Chebyshev terms (the native runtime: "
                               f"<= {MAX_CHEB})")
    if tab.shape[1] != 6 + n - 1 or Pd.shape != (tab.shape[0], 4):
        raise NativeBuildError(f"the gait's path table has {tab.shape[1]} columns, the native runtime reads "
                               f"{6 + n - 1} "
                               f"(P, H, s, zeta, Gamma, sdot and the torques' rates)")
    out.append(_arr(f"{prefix}_TAB", tab))
    out.append(_arr(f"{prefix}_PD", Pd))
    d11 = np.asarray(law._d11.coef, dtype=float)
    out.append(_arr(f"{prefix}_D11", d11))
    sig, wdens, wq = law._stride_grid
    out.append(_arr(f"{prefix}_SG", sig))
    out.append(_arr(f"{prefix}_WD", wdens))
    out.append(_arr(f"{prefix}_WQ", wq))
    if law.fixed_point:
        ps, psd = law.profile.s, law.profile.sdot
    else:
        ps, psd = np.array([0.0, 1.0]), np.array([0.0, 0.0])
    out.append(_arr(f"{prefix}_PS", ps))
    out.append(_arr(f"{prefix}_PSD", psd))
    gait = law.gait
    out.append(_arr(f"{prefix}_Q1", gait.q1))
    out.append(_arr(f"{prefix}_QGA", gait.qga))
    phis = [gait.phi[int(j) + 1] for j in law.coords.r]
    nphi = len(phis[0]) if phis else 1
    if any(len(a) != nphi for a in phis) or nphi > 32 or len(gait.q1) > 32 or len(gait.qga) > 32:
        raise NativeBuildError("the native runtime needs the gait's constraint polynomials of one degree <= 31")
    out.append(_arr(f"{prefix}_PHI", np.array(phis, dtype=float) if phis else [0.0]))
    mu, fmin = law._cone if law._cone is not None else (0.0, 0.0)
    mask = [1 if v else 0 for v in law._blend_mask]
    T = law.T
    return (f"{{{em}, {tab.shape[0]}, {tab.shape[1]}, {prefix}_TAB, {prefix}_PD, {_c_double(law._tab.mid)}, "
            f"{_c_double(law._tab.half)}, {_c_double(law._tab.a)}, {_c_double(law._tab.b)}, {_c_double(law._sign)}, "
            f"{_c_double(law._dx)}, {_c_double(law.x1_0)}, {1 if law.hold_end else 0}, {_c_double(gl.HOLD_END_SPAN)}, "
            f"{d11.shape[0]}, {prefix}_D11, {_c_double(law._d11.mid)}, {_c_double(law._d11.half)}, {len(sig)}, "
            f"{prefix}_SG, {prefix}_WD, {prefix}_WQ, {1 if law.fixed_point else 0}, {_c_double(law.zeta_minus)}, "
            f"{_c_double(law.xi3_scale)}, {_c_double(law.eps_max)}, {_c_double(law.stride_gain)}, {_c_double(T)}, "
            f"{_c_double(law.pole)}, {_c_double(law.kp_y)}, {_c_double(law.kd_y)}, {_c_double(law.blend_rate)}, "
            f"{_c_double(law.correction)}, {_c_double(law.hold)}, {_c_double(gl.MIN_CORRECTION_SPAN)}, "
            f"{_ints(mask)}, {1 if law._cone is not None else 0}, {_c_double(mu)}, {_c_double(fmin)}, {len(ps)}, "
            f"{prefix}_PS, {prefix}_PSD, {len(gait.q1)}, {len(gait.qga)}, {nphi}, {prefix}_Q1, {prefix}_QGA, "
            f"{prefix}_PHI, {_c_double(gait.h0)}, {_c_double(gait.hT)}}}")


def _gait_design(ctrl, n: int) -> str:
    """``controller_design.h`` of a :class:`~controller_fmu.gait_law.GaitLaw` or a
    :class:`~controller_fmu.gait_set.GaitSet`."""
    from .gait_set import GaitSet
    laws = list(ctrl.laws) if isinstance(ctrl, GaitSet) else [ctrl]
    slopes = [float(v) for v in ctrl.slopes] if isinstance(ctrl, GaitSet) else [0.0]
    out = ["/* law 3: designed gaits (controller_fmu.gait_law.GaitLaw, controller_fmu.gait_set.GaitSet) */\n",
           f"#define NGAITS {len(laws)}\n", _arr("GAIT_SLOPES", slopes)]
    inits = [_gait_law(f"G{m}", law, n, out) for m, law in enumerate(laws)]
    out.append("static const Gait GAITS[NGAITS] = {\n    " + ",\n    ".join(inits) + "\n};\n")
    return "".join(out)


def _variable_rows(variables, n: int, kinds: dict, meas: list) -> list:
    """``[(vr, type code, kind, index, name)]`` of every model variable (see controller_native.c)."""
    nm = n - 1
    flat = {}
    for i in range(2, n + 1):
        flat[f"tau[{i}]"] = i - 2
    for k in range(1, 5):
        flat[f"e[{k}]"] = nm + k - 1
        flat[f"xi[{k}]"] = nm + 4 + k - 1
    flat["V"] = nm + 8
    for i in range(1, n + 1):
        flat[f"q_ref[{i}]"] = nm + 9 + i - 1
        flat[f"qd_ref[{i}]"] = nm + 9 + n + i - 1
    par = {name: k for k, name in enumerate(kinds)}
    mpar = {name: k for k, name in enumerate(meas)}
    rows = []
    for name, vr, typ in variables:
        t = {"Real": 0, "Integer": 1, "Boolean": 2}[typ]
        base, _, rest = name.partition("[")
        idx = int(rest[:-1]) - 1 if rest and rest[:-1].isdigit() else 0
        if base in ("q", "qd") and rest:
            kind = "K_Q" if base == "q" else "K_QD"
        elif base == "q_meas":
            kind = "K_QMEAS"
        elif name in flat:
            kind, idx = "K_OUT", flat[name]
        elif name == "saturated":
            kind, idx = "K_SAT", 0
        elif name == "steps":
            kind, idx = "K_STEPS", 0
        elif name == "t_impact":
            kind, idx = "K_TIMPACT", 0
        elif name in par:
            kind, idx = "K_PAR", par[name]
        elif name in mpar:
            kind, idx = "K_MEAS", mpar[name]
        else:
            raise NativeBuildError(f"the native runtime does not know the controller variable {name!r}")
        rows.append((vr, t, kind, idx, name))
    return rows


def config_header(n: int, params: dict, q0, qd0, ctrl, variables, guid: str, model_name: str, command: str) -> str:
    """``controller_config.h``: N, the law, the guid, the built parameter values, the value-reference table, the
    model chain's constants."""
    from .observer import MEASUREMENT_PARAMETERS
    from .linearization import _GL_X, _GL_W
    from .runtime import parameter_kinds
    kinds = parameter_kinds(n)
    meas = list(MEASUREMENT_PARAMETERS)
    rows = _variable_rows(variables, n, kinds, meas)
    vrs = sorted(r[0] for r in rows)
    if vrs != list(range(len(rows))):
        raise NativeBuildError(f"value references are not 0..{len(rows) - 1}")
    parv = [float(params[k]) for k in kinds]
    measv = [float(MEASUREMENT_PARAMETERS[k][1]) for k in meas]
    base = getattr(ctrl, "ctrl", None) or getattr(ctrl, "main", None) or ctrl
    chain = base.chain
    fast = base.lin.fast
    tau_max = [float(params[f"tau_max[{j}]"]) for j in range(2, n + 1)]
    lines = [f"/* Generated by controller_fmu.nativebuild for n = {n}: do not edit. */",
             f"#define NL {n}", f"#define LAW {int(params['law'])}", f"#define NVARS {len(rows)}",
             f"#define NPARV {len(parv)}", f"#define NMEAS {len(measv)}",
             f"#define INPUT_DELAY {int(params['input_delay'])}",
             f"#define GAW_GUID {_c_string(guid)}", f"#define GAW_MODEL_NAME {_c_string(model_name)}",
             f"#define BUILD_COMMAND {_c_string(command)}",
             _arr("PARV", parv), _arr("MEASV", measv), _arr("Q_START", q0), _arr("QD_START", qd0),
             f"static const double SAMPLE_PERIOD = {_c_double(params['sample_period'])};",
             _arr("TAU_MAX", tau_max), f"static const int HAS_TAU_MAX = {1 if any(v > 0 for v in tau_max) else 0};",
             "/* the controller's model: ManifoldFunctions' P, J, g s; TorqueMap's s and M g; the link lengths */",
             f"static const double MF_P[{n}][{n}] = {{" + ", ".join(
                 "{" + ", ".join(map(_c_double, row)) + "}" for row in fast._Pl) + "};",
             _arr("MF_J", fast._Jl), _arr("MF_GS", fast._gsl), _arr("LINK_S", chain._d.s),
             f"static const double MG_TOTAL = {_c_double(chain.total_mass * chain.g)};",
             _arr("LINK_L", chain.l), _arr("GL_X", _GL_X), _arr("GL_W", _GL_W),
             "static const VarDef VARS[NVARS] = {"]
    for vr, t, kind, idx, name in sorted(rows):
        lines.append(f"    {{{t}, {kind}, {idx}, {_c_string(name)}}},  /* vr {vr} */")
    lines.append("};")
    return "\n".join(lines) + "\n"


def generated_mass_bias(chain) -> str:
    """``controller_gen.h``: ``gen_mb(q, qd, D, b)``, the generated mass matrix and bias of the controller's model
    (:func:`plant_fmu._codegen.mass_bias_source` with its numbers) in C."""
    from plant_fmu._codegen import mass_bias_source
    src = mass_bias_source(chain._d.P.tolist(), chain._d.s.tolist(), chain.J.tolist(), chain.g, name="mb")
    return ("/* Generated by controller_fmu.nativebuild from plant_fmu._codegen: do not edit. */\n"
            + python_to_c(src, "static int gen_mb(const double *q, const double *qd, double *o0, double *o1)", 2))


# ------------------------------------------------------------------------------------- build

def _native_model_description(xml: bytes, guid: str) -> bytes:
    root = ET.fromstring(xml)
    root.set("guid", guid)
    root.set("generationTool", "ga-walker controller_fmu.nativebuild (C; the design done at build time)")
    root.set("description", root.get("description", "") + "; native C build (no Python at run time; every "
             "parameter fixed at its built value)")
    cs = root.find("CoSimulation")
    cs.set("modelIdentifier", MODEL_IDENTIFIER)
    cs.set("needsExecutionTool", "false")
    cs.set("canNotUseMemoryManagementFunctions", "true")
    for old in cs.findall("SourceFiles"):
        cs.remove(old)
    sf = ET.SubElement(cs, "SourceFiles")
    ET.SubElement(sf, "File", name="controller_native.c")
    ET.indent(root, "\t")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def _compile(cc: str, src: Path, lib: Path) -> None:
    cmd = [cc, *CFLAGS, f"-I{src}", str(src / "controller_native.c"), "-o", str(lib), "-lm"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    except OSError as exc:
        raise NativeBuildError(f"cannot run the C compiler {cc}: {exc}") from exc
    if proc.returncode != 0 or not lib.is_file():
        raise NativeBuildError(f"compiling the native controller failed (exit {proc.returncode}): {' '.join(cmd)}\n"
                               + "\n".join((proc.stderr or proc.stdout).splitlines()[-30:]))


def build_native_controller_fmu(n: int, output, command: str = None, **overrides) -> Path:
    """Build the native (C) controller FMU for n links; ``overrides`` as for
    :func:`controller_fmu.build.build_controller_fmu` (FMU parameter names or grouped keywords).

    Parameters
    ----------
    n : int
    output : str or Path
        Destination ``.fmu`` file.
    command : str, optional
        The build command to name in the FMU's refusal messages (default: a ``python -m controller_fmu build
        --native`` line of the overrides given by name).
    **overrides
        Parameter values to build in (every parameter is fixed in the native FMU).

    Raises
    ------
    ParameterError, ShapeError, DesignError
        Invalid n or parameter, infeasible design (named).
    NativeBuildError
        A law the native build does not have, no C compiler, a compiler error, an unwritable output,
        fmpy validation problems.
    """
    from .build import build_controller_fmu, controller_start_values
    from .runtime import design_controller

    params = controller_start_values(n, **overrides)
    n = int(n)
    output = Path(output)
    if output.suffix != ".fmu":
        raise NativeBuildError(f"output must be a .fmu file path, got {output}")
    check_native_support(params, n)
    ctrl = design_controller(params, n)
    q0, qd0 = ctrl.reference(0.0)
    if command is None:
        command = f"python -m controller_fmu build --native --links {n}" + "".join(
            f" --param {k}={v!r}" for k, v in overrides.items())
    cc = c_compiler()
    with tempfile.TemporaryDirectory(prefix="gaw_native_ctrl_") as tmp:
        tmp = Path(tmp)
        py_fmu = build_controller_fmu(n, tmp / "python_controller.fmu", **overrides)
        with zipfile.ZipFile(py_fmu) as zf:
            xml = zf.read("modelDescription.xml")
        root = ET.fromstring(xml)
        variables = [(sv.get("name"), int(sv.get("valueReference")), sv[0].tag) for sv in root.find("ModelVariables")]
        design = _lqr_design(ctrl, n) if params["law"] == 1 else _gait_design(ctrl, n)
        base = getattr(ctrl, "ctrl", None) or getattr(ctrl, "main", None) or ctrl
        gen = generated_mass_bias(base.chain)
        runtime = RUNTIME_SOURCE.read_text(encoding="utf-8")
        digest = hashlib.sha256(xml + design.encode() + gen.encode() + runtime.encode()).hexdigest()
        guid = "{%s}" % uuid.UUID(digest[:32])
        src = tmp / "sources"
        src.mkdir()
        (src / "controller_config.h").write_text(
            config_header(n, params, q0, qd0, ctrl, variables, guid, root.get("modelName"), command), encoding="utf-8")
        (src / "controller_design.h").write_text(design, encoding="utf-8")
        (src / "controller_gen.h").write_text(gen, encoding="utf-8")
        shutil.copy(RUNTIME_SOURCE, src / "controller_native.c")
        for h in FMI_HEADERS + ("LICENSE.txt", "README.txt"):
            shutil.copy(PLANT_NATIVE_DIR / "fmi2" / h, src / (h if h.endswith(".h") else f"fmi2_{h}"))
        lib = tmp / "binaries" / "linux64" / f"{MODEL_IDENTIFIER}.so"
        lib.parent.mkdir(parents=True)
        _compile(cc, src, lib)
        md = _native_model_description(xml, guid)
        write_native_fmu(output, md, lib, src, MODEL_IDENTIFIER)
    return output
