"""Build the foreign test FMUs (run as a script, in a subprocess of the tests).

``python tests/foreign/build_foreign.py plant --links N --output F.fmu``
    compiles ``foreign_plant.c`` with gcc against the FMI 2.0 headers shipped
    with fmpy (``fmpy/c-code``) and zips it with a generated modelDescription.xml
    (model identifier ``foreign_chain``, names angle_i, rate_i, torque_i, ...).

``python tests/foreign/build_foreign.py controller --links N --names foreign|ours --output F.fmu``
    builds the PD posture-holding pythonfmu controller of ``pd_slave.py`` with
    the project's generic builder ``plant_fmu.fmubuild.build_fmu`` (unique
    module names per build, complete ModelStructure, validated).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from pathlib import Path
from xml.sax.saxutils import escape

HERE = Path(__file__).resolve().parent


def _fmpy_headers() -> Path:
    import fmpy
    return Path(fmpy.__file__).parent / "c-code"


def plant_variables(n: int):
    """[(name, vr, causality, variability, initial, start, unit, description)] of the C plant."""
    v = []
    for i in range(1, n + 1):
        v.append((f"angle_{i}", i - 1, "output", "continuous", None, None, "rad", f"joint angle {i}"))
    for i in range(1, n + 1):
        v.append((f"rate_{i}", n + i - 1, "output", "continuous", None, None, "rad/s", f"joint rate {i}"))
    for i in range(2, n + 1):
        v.append((f"torque_{i}", 2 * n + i - 2, "input", "continuous", None, 0.0, "N.m", f"torque at joint {i}"))
    for i in range(1, n + 1):
        v.append((f"tip_x_{i}", 3 * n + i - 1, "output", "continuous", None, None, "m", f"x of link {i}'s end"))
    for i in range(1, n + 1):
        v.append((f"tip_y_{i}", 4 * n + i - 1, "output", "continuous", None, None, "m", f"y of link {i}'s end"))
    for i in range(1, n + 1):
        v.append((f"length_{i}", 5 * n + i - 1, "parameter", "fixed", "exact", 0.5, "m", f"length of link {i}"))
    for i in range(1, n + 1):
        v.append((f"angle_{i}_init", 6 * n + i - 1, "parameter", "fixed", "exact", 0.0, "rad", f"start angle {i}"))
    for i in range(1, n + 1):
        v.append((f"rate_{i}_init", 7 * n + i - 1, "parameter", "fixed", "exact", 0.0, "rad/s", f"start rate {i}"))
    v.append(("torque_limit", 8 * n, "parameter", "tunable", "exact", 1e6, "N.m", "larger |torque| fails the step"))
    v.append(("nan_after", 8 * n + 1, "parameter", "tunable", "exact", -1.0, "s",
              "angles become NaN after this time (if >= 0)"))
    return v


def plant_model_description(n: int, guid: str) -> str:
    vars_ = plant_variables(n)
    index = {name: k + 1 for k, (name, *_rest) in enumerate(vars_)}
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<fmiModelDescription fmiVersion="2.0" modelName="foreign_chain" guid="{guid}" '
             'description="Foreign test plant: a chain of unit-inertia joints (C, FMI 2.0)" '
             'generationTool="tests/foreign/build_foreign.py" variableNamingConvention="flat" '
             'numberOfEventIndicators="0">',
             '  <CoSimulation modelIdentifier="foreign_chain" canHandleVariableCommunicationStepSize="true" '
             'canBeInstantiatedOnlyOncePerProcess="false" canNotUseMemoryManagementFunctions="true"/>',
             '  <UnitDefinitions>',
             '    <Unit name="rad"><BaseUnit rad="1"/></Unit>',
             '    <Unit name="rad/s"><BaseUnit rad="1" s="-1"/></Unit>',
             '    <Unit name="N.m"><BaseUnit kg="1" m="2" s="-2"/></Unit>',
             '    <Unit name="m"><BaseUnit m="1"/></Unit>',
             '    <Unit name="s"><BaseUnit s="1"/></Unit>',
             '  </UnitDefinitions>',
             '  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.001"/>',
             '  <ModelVariables>']
    for name, vr, caus, var, init, start, unit, desc in vars_:
        attrs = f'name="{name}" valueReference="{vr}" causality="{caus}" variability="{var}"'
        if init:
            attrs += f' initial="{init}"'
        real = f'<Real unit="{unit}"' + (f' start="{start!r}"' if start is not None else "") + "/>"
        lines.append(f'    <ScalarVariable {attrs} description="{escape(desc)}">{real}</ScalarVariable>')
    lines.append('  </ModelVariables>')
    lines.append('  <ModelStructure>')
    lines.append('    <Outputs>')
    outputs = [name for name, _, caus, *_ in vars_ if caus == "output"]
    for name in outputs:
        lines.append(f'      <Unknown index="{index[name]}" dependencies=""/>')
    lines.append('    </Outputs>')
    lines.append('    <InitialUnknowns>')
    for name in outputs:
        if name.startswith("angle_"):
            deps = [f"{name}_init"]
        elif name.startswith("rate_"):
            deps = [f"{name}_init"]
        else:
            i = int(name.rsplit("_", 1)[1])
            deps = [f"length_{j}" for j in range(1, i + 1)] + [f"angle_{j}_init" for j in range(1, i + 1)]
        d = " ".join(str(index[x]) for x in sorted(deps, key=lambda x: index[x]))
        lines.append(f'      <Unknown index="{index[name]}" dependencies="{d}"/>')
    lines.append('    </InitialUnknowns>')
    lines.append('  </ModelStructure>')
    lines.append('</fmiModelDescription>')
    return "\n".join(lines) + "\n"


def plant_model_description3(n: int, token: str) -> str:
    """The FMI 3.0 model description of the same plant (compiled with -DFMI3)."""
    vars_ = plant_variables(n)
    vr = {name: ref for name, ref, *_rest in vars_}
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<fmiModelDescription fmiVersion="3.0" modelName="foreign_chain3" instantiationToken="{token}" '
             'description="Foreign test plant: a chain of unit-inertia joints (C, FMI 3.0)" '
             'generationTool="tests/foreign/build_foreign.py" variableNamingConvention="flat">',
             '  <CoSimulation modelIdentifier="foreign_chain3" canHandleVariableCommunicationStepSize="true" '
             'canBeInstantiatedOnlyOncePerProcess="false"/>',
             '  <UnitDefinitions>',
             '    <Unit name="rad"><BaseUnit rad="1"/></Unit>',
             '    <Unit name="rad/s"><BaseUnit rad="1" s="-1"/></Unit>',
             '    <Unit name="N.m"><BaseUnit kg="1" m="2" s="-2"/></Unit>',
             '    <Unit name="m"><BaseUnit m="1"/></Unit>',
             '    <Unit name="s"><BaseUnit s="1"/></Unit>',
             '  </UnitDefinitions>',
             '  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.001"/>',
             '  <ModelVariables>',
             f'    <Float64 name="time" valueReference="{8 * n + 2}" causality="independent" '
             'variability="continuous" unit="s" description="simulation time"/>']
    for name, ref, caus, var, init, start, unit, desc in vars_:
        attrs = f'name="{name}" valueReference="{ref}" causality="{caus}" variability="{var}"'
        if init:
            attrs += f' initial="{init}"'
        attrs += f' unit="{unit}" description="{escape(desc)}"'
        if start is not None:
            attrs += f' start="{start!r}"'
        lines.append(f'    <Float64 {attrs}/>')
    lines.append('  </ModelVariables>')
    lines.append('  <ModelStructure>')
    outputs = [name for name, _, caus, *_ in vars_ if caus == "output"]
    for name in outputs:
        lines.append(f'    <Output valueReference="{vr[name]}" dependencies=""/>')
    for name in outputs:
        if name.startswith(("angle_", "rate_")):
            deps = [f"{name}_init"]
        else:
            i = int(name.rsplit("_", 1)[1])
            deps = [f"length_{j}" for j in range(1, i + 1)] + [f"angle_{j}_init" for j in range(1, i + 1)]
        d = " ".join(str(vr[x]) for x in deps)
        lines.append(f'    <InitialUnknown valueReference="{vr[name]}" dependencies="{d}"/>')
    lines.append('  </ModelStructure>')
    lines.append('</fmiModelDescription>')
    return "\n".join(lines) + "\n"


def _fmi3_stubs(implemented_in: Path) -> str:
    """C stubs (returning fmi3Error = 3) for every FMI 3.0 function fmpy's FMU3Slave binds but the plant
    does not implement: fmpy 0.3 looks up all of them when it loads the library. The stubs are compiled
    without the FMI headers (only the symbols matter; they are never called by a fixed-step master)."""
    import re
    from fmpy.fmi3 import FMU3Slave
    have = set(re.findall(r"\b(fmi3\w+)\s*\(", implemented_in.read_text()))
    wanted = sorted(n for n in dir(FMU3Slave) if n.startswith("fmi3") and callable(getattr(FMU3Slave, n)))
    lines = ["/* generated by build_foreign.py: unimplemented FMI 3.0 functions */"]
    lines += [f"int {n}(void) {{ return 3; }}" for n in wanted if n not in have]
    return "\n".join(lines) + "\n"


def build_foreign_plant(n: int, output, cc: str = "gcc", fmi: int = 2) -> Path:
    """Compile and zip the foreign C plant for ``n`` joints (FMI ``fmi`` = 2 or 3); returns the FMU path."""
    output = Path(output)
    with tempfile.TemporaryDirectory(prefix="foreign_plant_") as tmp:
        tmp = Path(tmp)
        if fmi == 3:
            lib = tmp / "binaries" / "x86_64-linux" / "foreign_chain3.so"
        else:
            lib = tmp / "binaries" / "linux64" / "foreign_chain.so"
        lib.parent.mkdir(parents=True)
        sources = [str(HERE / "foreign_plant.c")]
        if fmi == 3:
            stubs = tmp / "fmi3_stubs.c"
            stubs.write_text(_fmi3_stubs(HERE / "foreign_plant.c"), encoding="utf-8")
            sources.append(str(stubs))
        cmd = [cc, "-shared", "-fPIC", "-O2", "-Wall", f"-DNLINKS={int(n)}", f"-I{_fmpy_headers()}",
               *sources, "-o", str(lib), "-lm"] + (["-DFMI3"] if fmi == 3 else [])
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"gcc failed: {' '.join(cmd)}\n{proc.stderr}")
        guid = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"foreign_chain/{n}/{fmi}")) + "}"
        md = plant_model_description3(n, guid) if fmi == 3 else plant_model_description(n, guid)
        (tmp / "modelDescription.xml").write_text(md, encoding="utf-8")
        (tmp / "sources").mkdir()
        shutil.copy(HERE / "foreign_plant.c", tmp / "sources" / "foreign_plant.c")
        output.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(output, "w", zipfile.ZIP_DEFLATED) as zf:
            for f in sorted(tmp.rglob("*")):
                if f.is_file():
                    zf.write(f, f.relative_to(tmp).as_posix())
    return output


def build_pd_controller(n: int, output, names: str = "foreign", kp: float = 100.0, kd: float = 20.0,
                        target=None) -> Path:
    """Build the PD posture-holding pythonfmu controller (``names`` = "foreign" or "ours")."""
    from plant_fmu.fmubuild import build_fmu  # the project's generic builder (build time only)

    output = Path(output)
    target = list(target) if target is not None else [0.0] * n
    cls = f"{'Standin' if names == 'ours' else 'ForeignPD'}{n}"
    with tempfile.TemporaryDirectory(prefix="pd_slave_") as tmp:
        src = Path(tmp) / f"pd_slave_{names}{n}.py"
        src.write_text((HERE / "pd_slave.py").read_text().replace("class PDController(Fmi2Slave)",
                                                                    f"class {cls}(Fmi2Slave)"))
        if names == "ours":
            ins = [f"q[{i}]" for i in range(1, n + 1)] + [f"qd[{i}]" for i in range(1, n + 1)]
            outs = ([f"tau[{i}]" for i in range(2, n + 1)] + [f"e[{j}]" for j in range(1, 5)]
                    + [f"xi[{j}]" for j in range(1, 5)] + ["V"] + [f"q_ref[{i}]" for i in range(1, n + 1)]
                    + [f"qd_ref[{i}]" for i in range(1, n + 1)])
            pars = ["kp", "kd"] + [f"q_target[{i}]" for i in range(1, n + 1)]
            units = {**{f"q[{i}]": "rad" for i in range(1, n + 1)}, **{f"qd[{i}]": "rad/s" for i in range(1, n + 1)},
                     **{f"tau[{i}]": "N.m" for i in range(2, n + 1)}, **{f"q_ref[{i}]": "rad" for i in range(1, n + 1)},
                     **{f"qd_ref[{i}]": "rad/s" for i in range(1, n + 1)},
                     **{f"q_target[{i}]": "rad" for i in range(1, n + 1)}}
        else:
            ins = [f"phi_{i}" for i in range(1, n + 1)] + [f"omega_{i}" for i in range(1, n + 1)]
            outs = [f"u_{i}" for i in range(2, n + 1)]
            pars = ["gain_p", "gain_d"] + [f"setpoint_{i}" for i in range(2, n + 1)]
            units = {**{f"phi_{i}": "rad" for i in range(1, n + 1)}, **{f"omega_{i}": "rad/s" for i in range(1, n + 1)},
                     **{f"u_{i}": "N.m" for i in range(2, n + 1)}, **{f"setpoint_{i}": "rad" for i in range(2, n + 1)}}
        meta = {v: (units.get(v), f"PD stand-in variable {v}") for v in ins + outs + pars}
        ref_outs = {o for o in outs if o.startswith(("q_ref", "qd_ref"))}
        deps = {o: ([] if o in ref_outs else ins) for o in outs}
        init_deps = {o: (pars if o in ref_outs else ins + pars) for o in outs}
        build_fmu(src, cls, output, config={"n": n, "names": names, "kp": kp, "kd": kd, "target": target},
                  meta=meta, output_dependencies=deps, initial_unknown_dependencies=init_deps,
                  description=f"PD posture-holding test controller ({names} names, {n} links)")
    return output


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    a = sub.add_parser("plant")
    a.add_argument("--links", type=int, default=4)
    a.add_argument("--fmi", type=int, choices=[2, 3], default=2)
    a.add_argument("--output", required=True)
    b = sub.add_parser("controller")
    b.add_argument("--links", type=int, default=4)
    b.add_argument("--names", choices=["foreign", "ours"], default="foreign")
    b.add_argument("--kp", type=float, default=100.0)
    b.add_argument("--kd", type=float, default=20.0)
    b.add_argument("--target", type=str, default=None, help="JSON list of N target angles")
    b.add_argument("--output", required=True)
    args = p.parse_args(argv)
    if args.what == "plant":
        print(build_foreign_plant(args.links, args.output, fmi=args.fmi))
    else:
        target = json.loads(args.target) if args.target else None
        print(build_pd_controller(args.links, args.output, args.names, args.kp, args.kd, target))
    return 0


if __name__ == "__main__":
    sys.exit(main())
