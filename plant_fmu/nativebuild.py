"""The native plant FMU: the same plant in C, compiled at build time, no Python at run time.

``python -m plant_fmu build --links N --native --output F.fmu`` (or :func:`build_native_plant_fmu`).

What is the same as the pythonfmu plant FMU (:mod:`plant_fmu.build`)
--------------------------------------------------------------------
* **The model description.** The pythonfmu plant FMU is built first (same N, same start values) and its
  ``modelDescription.xml`` is reused: every variable with its name, value reference, causality,
  variability, unit, description and start value, the units, ``ModelStructure``, the default experiment.
  Only the ``CoSimulation`` element changes: ``modelIdentifier="PlantNative"``,
  ``needsExecutionTool="false"`` and the ``SourceFiles`` of the source FMU; the ``guid`` and
  ``generationTool`` say that this is the native build.
* **The arithmetic.** The generated straight-line code of :mod:`plant_fmu._codegen` -- the Dormand--Prince
  5(4) substep with the state derivative inlined, the state derivative, the mass matrix and bias, the link
  ends and the energy -- is generated once more with the chain's parameters as symbols
  (:class:`plant_fmu._codegen.Symbol`: the C code reads them at run time, so every parameter stays settable)
  and translated to C by :func:`python_to_c`, expression tree by expression tree, every operation
  parenthesized in Python's evaluation order (compiled with ``-ffp-contract=off``: no fused multiply-add).
  The hand-written runtime ``native/plant_native.c`` does what :func:`plant_fmu.integrate.step`,
  :func:`plant_fmu.walking.walk_step`, :class:`plant_fmu.simulate.PlantModel` and
  :mod:`plant_fmu.contact` do, in the same order: the substep control, the mean ground force, the contact
  check, the heel strike located by Brent's method (the same iteration as scipy's ``brentq``), the plastic
  impact, the leg swap, scuffs and falls.  Pinned, the native FMU's numbers equal the Python FMU's bit for
  bit (the libm is the same); walking, the impact's linear solve (LAPACK in numpy, Gaussian elimination
  with partial pivoting here) rounds differently, so the two agree to rounding (measured in
  ``tests/test_native_plant.py``).

The archive: ``binaries/linux64/PlantNative.so`` (built with the machine's C compiler: ``$CC``, else
``gcc``, else ``cc``) and ``sources/`` (``plant_native.c``, the generated ``plant_config.h`` and
``plant_gen.h``, the FMI 2.0 headers with their license), so that a tool on another platform can compile
it (FMI 2.0 source FMU).
"""
from __future__ import annotations

import ast
import hashlib
import os
import shutil
import subprocess
import tempfile
import uuid
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from .fmubuild import FmuBuildError

__all__ = ["MODEL_IDENTIFIER", "NativeBuildError", "build_native_plant_fmu", "c_compiler", "generated_c",
           "python_to_c"]

#: the native FMU's modelIdentifier (names its binary)
MODEL_IDENTIFIER = "PlantNative"
NATIVE_DIR = Path(__file__).with_name("native")
RUNTIME_SOURCE = NATIVE_DIR / "plant_native.c"
FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
#: compiler flags: IEEE double arithmetic in the source's order (no contraction into fused multiply-adds)
CFLAGS = ("-O2", "-fPIC", "-shared", "-std=c99", "-ffp-contract=off", "-fno-fast-math", "-fvisibility=hidden",
          "-Wall", "-Wno-unused-variable", "-Wno-unused-function")


class NativeBuildError(FmuBuildError):
    """The native plant FMU could not be built (no C compiler, a compiler error)."""


# ------------------------------------------------------------------------------------- Python -> C

#: parameters of the generated code: the Python source names them ``_P[a][b]`` ... (Symbols); C reads ``c->P``
_PARAMS = {"_P": "c->P", "_s": "c->s", "_J": "c->J", "_g": "c->g", "_l": "c->l"}
_FUNCS = {"sin": "sin", "cos": "cos", "sqrt": "sqrt", "abs": "fabs"}
_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/"}
_CMPOPS = {ast.LtE: "<=", ast.Lt: "<", ast.GtE: ">=", ast.Gt: ">", ast.Eq: "==", ast.NotEq: "!="}


def _expr(node) -> str:
    """C text of a Python expression of the generated code (every operation parenthesized)."""
    if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
        return f"({_expr(node.left)} {_BINOPS[type(node.op)]} {_expr(node.right)})"
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        return f"(-{_expr(node.operand)})"
    if isinstance(node, ast.Constant) and type(node.value) in (int, float):
        text = repr(float(node.value))
        if text in ("inf", "nan", "-inf"):
            raise NotImplementedError(f"non-finite constant {text}")
        return text
    if isinstance(node, ast.Name):
        return _PARAMS.get(node.id, node.id)
    if isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Constant) and type(node.slice.value) is int:
        return f"{_expr(node.value)}[{node.slice.value}]"
    if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in _FUNCS
            and len(node.args) == 1 and not node.keywords):
        return f"{_FUNCS[node.func.id]}({_expr(node.args[0])})"
    if isinstance(node, ast.IfExp):
        return f"({_expr(node.test)} ? {_expr(node.body)} : {_expr(node.orelse)})"
    if isinstance(node, ast.Compare) and len(node.ops) == 1 and type(node.ops[0]) in _CMPOPS:
        return f"({_expr(node.left)} {_CMPOPS[type(node.ops[0])]} {_expr(node.comparators[0])})"
    raise NotImplementedError(f"cannot translate {ast.dump(node)[:200]}")


def python_to_c(source: str, c_signature: str, outputs: int) -> str:
    """Translate one generated function of :mod:`plant_fmu._codegen` to a C function.

    ``source`` is straight-line Python (assignments, tuple unpacking of an argument, ``+=``, ``if ...:
    raise``, one final ``return``); ``c_signature`` the C declaration (``static int name(...)``) whose last
    ``outputs`` parameters are the outputs ``o0``, ``o1``, ...: the returned value is a list (``o0[j]``) or a
    tuple of lists, nested lists (row-major ``oK[i * cols + j]``) and scalars (``*oK``).  The C function
    returns 0, or -1 where the Python raises (the mass matrix not positive definite).  Anything else in the
    source raises NotImplementedError, so a change of the generator that this translator does not know is
    caught (tests/test_native_plant.py translates every generator).
    """
    fn = ast.parse(source).body[0]
    assert isinstance(fn, ast.FunctionDef)
    declared = {a.arg for a in fn.args.args}
    out = [c_signature + " {"]
    w = out.append

    def assign(name, text):
        if name in declared:
            w(f"    {name} = {text};")
        else:
            declared.add(name)
            w(f"    double {name} = {text};")

    for st in fn.body:
        if isinstance(st, ast.Assign) and len(st.targets) == 1:
            tgt = st.targets[0]
            if isinstance(tgt, ast.Name):
                assign(tgt.id, _expr(st.value))
            elif isinstance(tgt, ast.Tuple) and isinstance(st.value, ast.Name):
                for j, e in enumerate(tgt.elts):
                    assign(e.id, f"{st.value.id}[{j}]")
            else:
                raise NotImplementedError(f"assignment {ast.dump(st)[:200]}")
        elif isinstance(st, ast.AugAssign) and isinstance(st.op, ast.Add) and isinstance(st.target, ast.Name):
            w(f"    {st.target.id} += {_expr(st.value)};")
        elif (isinstance(st, ast.If) and len(st.body) == 1 and isinstance(st.body[0], ast.Raise)
              and not st.orelse):
            w(f"    if ({_expr(st.test)}) return -1;")
        elif isinstance(st, ast.Return):
            parts = st.value.elts if isinstance(st.value, ast.Tuple) else [st.value]
            if len(parts) != outputs:
                raise NotImplementedError(f"return of {len(parts)} values, expected {outputs}")
            for k, part in enumerate(parts):
                if isinstance(part, ast.List):
                    flat = []
                    for e in part.elts:
                        flat.extend(e.elts if isinstance(e, ast.List) else [e])
                    for j, e in enumerate(flat):
                        w(f"    o{k}[{j}] = {_expr(e)};")
                else:
                    w(f"    *o{k} = {_expr(part)};")
            w("    return 0;")
        else:
            raise NotImplementedError(f"statement {ast.dump(st)[:200]}")
    w("}")
    return "\n".join(out) + "\n"


def _symbols(n: int):
    from ._codegen import Symbol
    P = [[Symbol(f"_P[{a}][{b}]") for b in range(n)] for a in range(n)]

    def vec(name):
        return [Symbol(f"{name}[{a}]") for a in range(n)]
    return P, vec("_s"), vec("_J"), Symbol("_g"), vec("_l")


def generated_c(n: int) -> str:
    """The C translation of the generated functions for n links (``plant_gen.h``), chain parameters read
    from ``const Chain *c`` (``c->P[a][b]``, ``c->s[a]``, ``c->J[a]``, ``c->g``, ``c->l[a]``)."""
    from ._codegen import dp5_substep_source, mass_bias_source, outputs_source, state_derivative_source
    from .integrate import _A, _E
    P, s, J, g, l = _symbols(n)
    parts = [f"/* Generated by plant_fmu.nativebuild from plant_fmu._codegen for n = {n}: do not edit. */\n"]
    parts.append(python_to_c(state_derivative_source(P, s, J, g, name="f"),
                             "static int gen_f(const Chain *c, const double *x, const double *u, double *o0)", 1))
    parts.append(python_to_c(dp5_substep_source(P, s, J, g, _A, _E, name="dp5"),
                             "static int gen_dp5(const Chain *c, const double *_x, const double *_k1, "
                             "const double *_u, double dt, double tol, double *o0, double *o1, double *o2)", 3))
    # the same two with a push at the hip (u has NL + 2 entries: F_ext_x, F_ext_y last); used when the push is not 0
    parts.append(python_to_c(state_derivative_source(P, s, J, g, name="fp", push=l),
                             "static int gen_fp(const Chain *c, const double *x, const double *u, double *o0)", 1))
    parts.append(python_to_c(dp5_substep_source(P, s, J, g, _A, _E, name="dp5p", push=l),
                             "static int gen_dp5p(const Chain *c, const double *_x, const double *_k1, "
                             "const double *_u, double dt, double tol, double *o0, double *o1, double *o2)", 3))
    parts.append(python_to_c(mass_bias_source(P, s, J, g, name="mb"),
                             "static int gen_mb(const Chain *c, const double *q, const double *qd, double *o0, "
                             "double *o1)", 2))
    parts.append(python_to_c(outputs_source(P, s, J, g, l, name="kin"),
                             "static int gen_kin(const Chain *c, const double *q, const double *qd, double *o0, "
                             "double *o1, double *o2)", 3))
    return "\n".join(parts)


# ------------------------------------------------------------------------------------- configuration

_VECTORS = ("m", "l", "lc", "J", "q_start", "qd_start")
_SCALARS = ("g", "max_substep", "tol", "slope", "m_hip", "mu", "terrain_spread")
_OUTPUTS_AFTER_Y = ("energy", "t_impact", "stance_x", "stance_y", "impact_loss", "impact_friction_ratio",
                    "grf_x", "grf_y", "friction_ratio")


def _c_double(v: float) -> str:
    text = repr(float(v))
    if text in ("inf", "-inf", "nan"):
        raise NativeBuildError(f"start value {text} cannot be compiled in")
    return text


def _c_string(s: str) -> str:
    """A C string literal of ``s`` (UTF-8; every byte outside printable ASCII, the backslash and the quote as an
    octal escape, so that newlines and tabs in a start value compile)."""
    out = []
    for b in s.encode("utf-8"):
        c = chr(b)
        out.append(c if 32 <= b < 127 and c not in '\\"?' else f"\\{b:03o}")
    return '"' + "".join(out) + '"'


def _variable_table(n: int, variables) -> list:
    """``[(vr, type code, kind code, index, name)]`` of every model variable (see plant_native.c)."""
    base, flat = {}, {}
    for k, name in enumerate(_VECTORS):
        for i in range(1, n + 1):
            base[f"{name}[{i}]"] = k * n + i - 1
    for k, name in enumerate(_SCALARS):
        base[name] = 6 * n + k
    for k, name in enumerate(("q", "qd", "x", "y")):
        for i in range(1, n + 1):
            flat[f"{name}[{i}]"] = k * n + i - 1
    for k, name in enumerate(_OUTPUTS_AFTER_Y):
        flat[name] = 4 * n + k
    for k, name in enumerate(("q_plus", "qd_plus")):
        for i in range(1, n + 1):
            flat[f"{name}[{i}]"] = 4 * n + len(_OUTPUTS_AFTER_Y) + k * n + i - 1
    for k, name in enumerate(("ground_height", "ground_height_next")):
        flat[name] = 6 * n + len(_OUTPUTS_AFTER_Y) + k
    rows = []
    for name, vr, typ in variables:
        t = {"Real": 0, "Integer": 1, "Boolean": 2, "String": 3}[typ]
        if name.startswith("tau["):
            kind, idx = "K_TAU", int(name[4:-1]) - 2
        elif name in ("F_ext_x", "F_ext_y"):
            kind, idx = "K_FEXT", 0 if name == "F_ext_x" else 1
        elif name == "terrain_seed":
            kind, idx = "K_SEED", 0
        elif name == "terrain_heights":
            kind, idx = "K_STRING", 0
        elif name in flat:
            kind, idx = "K_OUT", flat[name]
        elif name in base:
            kind, idx = "K_PAR", base[name]
        elif name == "walking":
            kind, idx = "K_WALKING", 0
        elif name == "contact_check":
            kind, idx = "K_CONTACT", 0
        elif name in ("steps", "scuffs"):
            kind, idx = "K_COUNT", 0 if name == "steps" else 1
        else:
            raise NativeBuildError(f"the native runtime does not know the plant variable {name!r}")
        rows.append((vr, t, kind, idx, name))
    return rows


def config_header(n: int, start: dict, variables, guid: str, model_name: str) -> str:
    """``plant_config.h``: N, the guid, the parameters' start values, the value-reference table."""
    rows = _variable_table(n, variables)
    vrs = sorted(r[0] for r in rows)
    if vrs != list(range(len(rows))):
        raise NativeBuildError(f"value references are not 0..{len(rows) - 1}: {vrs}")
    par = [start[name][i] for name in _VECTORS for i in range(n)] + [start[name] for name in _SCALARS]
    lines = [f"/* Generated by plant_fmu.nativebuild for n = {n}: do not edit. */",
             f"#define NL {n}", f"#define NVARS {len(rows)}", f"#define GAW_GUID {_c_string(guid)}",
             f"#define GAW_MODEL_NAME {_c_string(model_name)}",
             f"static const double PAR_DEFAULT[6 * NL + {len(_SCALARS)}] = {{" + ", ".join(_c_double(v) for v in par)
             + "};",
             f"static const int DEFAULT_WALKING = {1 if start['walking'] else 0};",
             f"static const int DEFAULT_CONTACT_CHECK = {int(start['contact_check'])};",
             f"static const int DEFAULT_TERRAIN_SEED = {int(start['terrain_seed'])};",
             f"static const char DEFAULT_TERRAIN_HEIGHTS[] = {_c_string(start['terrain_heights'])};",
             "static const VarDef VARS[NVARS] = {"]
    for vr, t, kind, idx, name in sorted(rows):
        lines.append(f"    {{{t}, {kind}, {idx}, {_c_string(name)}}},  /* vr {vr} */")
    lines.append("};")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------- build

def c_compiler() -> str:
    """The C compiler to use: ``$CC``, else ``gcc``, else ``cc`` (NativeBuildError if none is found)."""
    for cand in ([os.environ["CC"]] if os.environ.get("CC") else []) + ["gcc", "cc"]:
        path = shutil.which(cand.split()[0]) if cand.strip() else None
        if path:
            return path
    raise NativeBuildError("no C compiler found: the native plant FMU is compiled when it is built (tried $CC, "
                           "gcc, cc on PATH); install one (Debian/Ubuntu: apt-get install gcc) or set CC, or build "
                           "the pythonfmu plant FMU (without --native)")


def _native_model_description(xml: bytes, guid: str) -> bytes:
    root = ET.fromstring(xml)
    root.set("guid", guid)
    root.set("generationTool", "ga-walker plant_fmu.nativebuild (C, from plant_fmu._codegen)")
    root.set("description", root.get("description", "") + "; native C build (no Python at run time)")
    cs = root.find("CoSimulation")
    cs.set("modelIdentifier", MODEL_IDENTIFIER)
    cs.set("needsExecutionTool", "false")
    cs.set("canNotUseMemoryManagementFunctions", "true")
    for old in cs.findall("SourceFiles"):
        cs.remove(old)
    sf = ET.SubElement(cs, "SourceFiles")
    ET.SubElement(sf, "File", name="plant_native.c")
    ET.indent(root, "\t")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def write_native_fmu(output: Path, model_description: bytes, lib: Path, src: Path, model_identifier: str) -> None:
    """Write a native FMU: the model description, the compiled ``lib`` as
    ``binaries/linux64/<model_identifier>.so`` and the files of ``src`` under ``sources/``; under a temporary name,
    renamed whole, then validated with fmpy (:class:`NativeBuildError` names what failed)."""
    try:
        output.parent.mkdir(parents=True, exist_ok=True)
        part = output.with_name(output.name + ".part")
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("modelDescription.xml", model_description)
            zf.write(lib, f"binaries/linux64/{model_identifier}.so")
            for f in sorted(src.iterdir()):
                zf.write(f, f"sources/{f.name}")
        part.replace(output)
    except OSError as exc:
        raise NativeBuildError(f"cannot write the FMU to {output}: {exc.strerror or exc}") from exc
    from fmpy.validation import validate_fmu
    problems = validate_fmu(str(output))
    if problems:
        raise NativeBuildError(f"{output} fails fmpy validation: {problems}")


def build_native_plant_fmu(n: int, output, **param_overrides) -> Path:
    """Build the native (C) plant FMU for n links; the same arguments as
    :func:`plant_fmu.build.build_plant_fmu` (the start values' overrides).

    Raises
    ------
    ParameterError, ShapeError
        Invalid n or parameter (named).
    NativeBuildError
        No C compiler, a compiler error, an unwritable output, fmpy validation problems.
    """
    from .build import build_plant_fmu, plant_start_values

    start = plant_start_values(n, **param_overrides)
    n = int(n)
    output = Path(output)
    if output.suffix != ".fmu":
        raise NativeBuildError(f"output must be a .fmu file path, got {output}")
    cc = c_compiler()
    with tempfile.TemporaryDirectory(prefix="gaw_native_") as tmp:
        tmp = Path(tmp)
        py_fmu = build_plant_fmu(n, tmp / "python_plant.fmu", **param_overrides)
        with zipfile.ZipFile(py_fmu) as zf:
            xml = zf.read("modelDescription.xml")
        root = ET.fromstring(xml)
        variables = [(sv.get("name"), int(sv.get("valueReference")), sv[0].tag)
                     for sv in root.find("ModelVariables")]
        gen = generated_c(n)
        runtime = RUNTIME_SOURCE.read_text(encoding="utf-8")
        digest = hashlib.sha256(xml + gen.encode() + runtime.encode()).hexdigest()
        guid = "{%s}" % uuid.UUID(digest[:32])
        src = tmp / "sources"
        src.mkdir()
        (src / "plant_config.h").write_text(config_header(n, start, variables, guid, root.get("modelName")),
                                            encoding="utf-8")
        (src / "plant_gen.h").write_text(gen, encoding="utf-8")
        shutil.copy(RUNTIME_SOURCE, src / "plant_native.c")
        for h in FMI_HEADERS + ("LICENSE.txt", "README.txt"):
            shutil.copy(NATIVE_DIR / "fmi2" / h, src / (h if h.endswith(".h") else f"fmi2_{h}"))
        lib = tmp / "binaries" / "linux64" / f"{MODEL_IDENTIFIER}.so"
        lib.parent.mkdir(parents=True)
        cmd = [cc, *CFLAGS, f"-I{src}", str(src / "plant_native.c"), "-o", str(lib), "-lm"]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        except OSError as exc:
            raise NativeBuildError(f"cannot run the C compiler {cc}: {exc}") from exc
        if proc.returncode != 0 or not lib.is_file():
            raise NativeBuildError(f"compiling the native plant failed (exit {proc.returncode}): {' '.join(cmd)}\n"
                                   + "\n".join((proc.stderr or proc.stdout).splitlines()[-30:]))
        md = _native_model_description(xml, guid)
        write_native_fmu(output, md, lib, src, MODEL_IDENTIFIER)
    return output
