"""Generic, reusable FMI 2.0 co-simulation FMU builder on top of pythonfmu's binary.

Why not ``pythonfmu build``
---------------------------
pythonfmu (0.7.0) writes neither units nor ``InitialUnknowns`` into the model description and
bundles the slave's packages under their own names.  Its binary runs the slave **inside the
importing process's interpreter**: ``fmi2Instantiate`` inserts ``<fmu>/resources`` at
``sys.path[0]``, imports the module named in ``resources/slavemodule.txt`` with
``PyImport_ImportModule`` and takes the class from the first line of ``resources/<module>.py``
that matches ``^class (\\w+)\\(\\s*Fmi2Slave\\s*\\)\\s*:``.  All FMUs (and the host program) so
share one ``sys.modules``: two FMUs whose slave module or bundled packages have the same names
silently run whichever copy was imported first.

This builder therefore

1. bundles every package of ``bundled_packages`` (plus pythonfmu itself) under a unique name
   ``_gaw_<hash>_<package>``, where ``<hash>`` is a SHA-256 over the slave source, every
   bundled file and the build configuration; it rewrites every Python *name token* equal to a
   bundled package name (``import plant_fmu.x``, ``from plant_fmu import y``, ``plant_fmu.x.f``)
   to the unique name (names inside strings are not rewritten: do not import bundled packages
   by string);
2. writes the slave module as ``resources/_gaw_<hash>_<stem>.py`` (rewritten the same way);
3. writes ``config`` (any JSON-able dict) to ``resources/fmu_config.json``; the slave reads it
   from the ``resources`` keyword argument pythonfmu passes to its constructor;
4. instantiates the slave once at build time (from the bundled copy) to get pythonfmu's model
   description, then completes it: ``UnitDefinitions`` and a ``unit`` on every Real, a
   ``description`` on every variable, exact (``repr``) Real start values (pythonfmu writes 16
   digits, which do not round-trip every double), ``ModelStructure/Outputs`` with ``dependencies`` and
   ``ModelStructure/InitialUnknowns`` with ``dependencies``, the co-simulation capability flags;
5. zips the FMU with pythonfmu's prebuilt binaries (linux64, win64) and validates it with
   ``fmpy.validation.validate_fmu`` (a non-empty list of problems raises :class:`FmuBuildError`).

The ``guid`` is derived from the same hash and the description data, so rebuilding unchanged
code gives the same guid.  Same code + same config give the same module names (so two instances of one FMU share
modules, harmlessly); any change of code or config gives new names, so FMUs built from
different versions or with different N each run their own code in one process.

Public API
----------
``build_fmu(slave_source, class_name, output, *, bundled_packages=(), config=None, meta,
output_dependencies, initial_unknown_dependencies, model_name=None, description=None,
model_options=None, default_experiment=None, extra_units=None, validate=True) -> Path``

``slave_source``
    Path of the slave module (a ``.py`` file defining ``class <class_name>(Fmi2Slave):``
    literally so, with ``from pythonfmu import Fmi2Slave``).  It must import bundled packages
    absolutely (``from plant_fmu.simulate import PlantModel``).
``class_name``
    Name of the slave class.
``output``
    Destination ``.fmu`` path (parent directories are created; an unwritable location raises
    :class:`FmuBuildError`).
``bundled_packages``
    Importable package names to bundle, e.g. ``("plant_fmu",)`` or
    ``("controller_fmu", "plant_fmu")``; located with ``importlib.util.find_spec`` and copied
    (``*.py`` files only, ``__pycache__`` and ``tests`` skipped).
``config``
    JSON-able dict written to ``resources/fmu_config.json`` (read it with :func:`plant_fmu.fmu_runtime.read_config`).
``meta``
    ``{variable name: (unit or None, description)}`` for **every** registered variable; a missing
    variable, an empty description or an unknown unit raises :class:`FmuBuildError`.  Known units:
    see :data:`UNITS` (``rad``, ``rad/s``, ``rad/s2``, ``m``, ``m/s``, ``kg``, ``kg.m2``,
    ``m/s2``, ``N.m``, ``J``, ``s``, ``1``); add more with ``extra_units={"N": {"kg": 1, "m": 1,
    "s": -2}}``.
``output_dependencies``
    ``{output name: [names of inputs it depends on directly]}`` for every output (an empty list
    writes ``dependencies=""``: no direct feed-through).  A callable ``name -> list`` is accepted.
``initial_unknown_dependencies``
    ``{output name: [names of inputs/parameters its initial value depends on]}`` for every
    output (all outputs are ``initial="calculated"`` and hence InitialUnknowns).  Callable OK.
``model_name``
    ``modelName`` (default: the class name); ``modelIdentifier`` is always the class name
    (it names the binary; it must be a C identifier).
``model_options``
    Overrides of the ``CoSimulation`` flags; defaults: ``canGetAndSetFMUstate=true``,
    ``canSerializeFMUstate=true``, ``canHandleVariableCommunicationStepSize=true``,
    ``canBeInstantiatedOnlyOncePerProcess=false``, ``needsExecutionTool=true`` (it needs Python).
``default_experiment``
    e.g. ``{"startTime": 0, "stopTime": 1, "stepSize": 1e-3}``.

``validate``
    Run ``fmpy.validation.validate_fmu`` on the result (default True).

It returns the output path.  :func:`build_id_of` returns the ``_gaw_<hash>_`` prefix of a built
FMU (from its ``fmu_config.json``, where the builder adds the keys ``build_id`` and
``slave_module`` to ``config``).

Slave-side contract (see :mod:`plant_fmu.fmu_slave` for a complete example)
---------------------------------------------------------------------------
* ``class Name(Fmi2Slave):`` literally, as the first such line of the module; register
  variables with explicit ``getter``/``setter`` (names like ``q[1]`` are not attributes).
* Read the build configuration in ``__init__`` with
  ``plant_fmu.fmu_runtime.read_config(kwargs["resources"])`` (also at build time).
* Create ``plant_fmu.fmu_runtime.MasterLog(self.instance_name, kwargs.get("logger"))`` and send
  error messages with ``.send(STATUS_ERROR, "logStatusError", msg)`` (falls back to ``.stderr``):
  pythonfmu drops queued ``self.log`` messages while the master's logging is off.
* ``do_step`` returning False gives ``fmi2Discard``; any exception raised in a slave method
  gives ``fmi2Fatal`` (pythonfmu 0.7.0's binary cannot return ``fmi2Error``).
* Override ``_get_fmu_state`` (return a fresh JSON-able snapshot of the whole internal state)
  and ``_set_fmu_state``; pythonfmu's default only re-sets registered variables.
  ``fmi2Reset`` re-runs ``__init__`` (a fresh instance), so keep no state at module level.

Runtime requirements of the FMU: a CPython 3 with numpy (the binary does not link libpython;
it resolves the Python C API from the host process, so only a Python host -- fmpy, or a
program that embeds/preloads libpython -- can load it).
"""
from __future__ import annotations

import hashlib
import importlib
import importlib.util
import io
import json
import re
import sys
import tempfile
import tokenize
import uuid
import zipfile
from pathlib import Path
from typing import Callable, Mapping, Sequence, Union
from xml.dom.minidom import parseString
from xml.etree.ElementTree import Element, SubElement, tostring

from .fmu_runtime import CONFIG_FILE, read_config

__all__ = [
    "BUILDER_VERSION",
    "UNITS",
    "FmuBuildError",
    "build_fmu",
    "build_id_of",
    "read_config",
    "rewrite_imports",
    "CONFIG_FILE",
]

#: bump when the builder's output format changes (enters the build hash)
BUILDER_VERSION = "1"
#: prefix of every bundled module name
PREFIX_STEM = "_gaw_"

#: known units: name -> SI base-unit exponents (FMI 2.0 BaseUnit attributes)
UNITS: dict = {
    "1": {},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "kg": {"kg": 1},
    "kg.m2": {"kg": 1, "m": 2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "J": {"kg": 1, "m": 2, "s": -2},
    "s": {"s": 1},
    "1/s": {"s": -1},
    "1/s2": {"s": -2},
}

_DEFAULT_OPTIONS = {
    "needsExecutionTool": True,
    "canHandleVariableCommunicationStepSize": True,
    "canInterpolateInputs": False,
    "canBeInstantiatedOnlyOncePerProcess": False,
    "canGetAndSetFMUstate": True,
    "canSerializeFMUstate": True,
}

Deps = Union[Mapping[str, Sequence[str]], Callable[[str], Sequence[str]]]


class FmuBuildError(RuntimeError):
    """The FMU could not be built; the message says what and where."""


def rewrite_imports(source: str, renames: Mapping[str, str]) -> str:
    """Replace every NAME token of ``source`` found in ``renames`` by its new name.

    Only code tokens are touched (strings and comments are left alone), so ``import a.b``,
    ``from a import c`` and ``a.b.f()`` are all renamed consistently.
    """
    lines = source.splitlines(keepends=True)
    edits = []  # (row, col_start, col_end, new)
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.NAME and tok.string in renames:
            (r0, c0), (_, c1) = tok.start, tok.end
            edits.append((r0, c0, c1, renames[tok.string]))
    for row, c0, c1, new in sorted(edits, reverse=True):
        line = lines[row - 1]
        lines[row - 1] = line[:c0] + new + line[c1:]
    return "".join(lines)


def _package_files(name: str):
    spec = importlib.util.find_spec(name)
    if spec is None or not spec.submodule_search_locations:
        raise FmuBuildError(f"bundled package {name!r} is not an importable package")
    root = Path(list(spec.submodule_search_locations)[0])
    files = []
    for f in sorted(root.rglob("*.py")):
        rel = f.relative_to(root)
        if "__pycache__" in rel.parts or (rel.parts and rel.parts[0] == "tests"):
            continue
        files.append((rel, f.read_text(encoding="utf-8")))
    return files


def _build_hash(slave_text: str, packages: dict, config) -> str:
    h = hashlib.sha256()
    h.update(f"builder {BUILDER_VERSION}\n".encode())
    h.update(slave_text.encode("utf-8"))
    for name in sorted(packages):
        for rel, text in packages[name]:
            h.update(f"\n--{name}/{rel.as_posix()}\n".encode())
            h.update(text.encode("utf-8"))
    h.update(json.dumps(config, sort_keys=True).encode("utf-8"))
    return h.hexdigest()[:12]


def _deps(spec: Deps, name: str, what: str):
    if callable(spec):
        return list(spec(name))
    if name not in spec:
        raise FmuBuildError(f"{what} has no entry for output {name!r}")
    return list(spec[name])


def _complete_model_description(root: Element, meta, output_dependencies, initial_deps,
                                options, default_experiment, description, model_name,
                                units_table) -> None:
    """pythonfmu's model description completed: names, capability flags, each variable's description and
    unit, the unit definitions, the default experiment and the model structure (declared dependencies)."""
    root.set("variableNamingConvention", "structured")
    if model_name:
        root.set("modelName", model_name)
    if description:
        root.set("description", description)
    cs = root.find("CoSimulation")
    for k, v in options.items():
        cs.set(k, str(v).lower())
    variables = root.find("ModelVariables")
    svs = list(variables)
    used_units = _describe_variables(svs, meta, units_table)
    # FMI 2.0 element order: UnitDefinitions, TypeDefinitions, LogCategories,
    # DefaultExperiment, VendorAnnotations, ModelVariables, ModelStructure
    if used_units:
        ud = Element("UnitDefinitions")
        for u in used_units:
            ue = SubElement(ud, "Unit", name=u)
            SubElement(ue, "BaseUnit", {k: str(v) for k, v in units_table[u].items()})
        pos = list(root).index(cs) + 1
        root.insert(pos, ud)
    if default_experiment:
        old = root.find("DefaultExperiment")
        if old is not None:
            root.remove(old)
        de = Element("DefaultExperiment", {k: repr(float(v)) for k, v in default_experiment.items()})
        root.insert(list(root).index(variables), de)
    _model_structure(root.find("ModelStructure"), svs, output_dependencies, initial_deps)
    for sv in svs:
        if sv.get("causality") == "output" and sv.get("initial") is None:
            sv.set("initial", "calculated")


def _describe_variables(svs: list, meta, units_table) -> list:
    """Each variable's description and unit from ``meta`` (every variable, and only those); the units used."""
    names = [sv.get("name") for sv in svs]
    missing = [n for n in names if n not in meta]
    if missing:
        raise FmuBuildError(f"meta has no (unit, description) for variables {missing}")
    extra = sorted(set(meta) - set(names))
    if extra:
        raise FmuBuildError(f"meta names variables the slave does not register: {extra}")
    used_units = []
    for sv in svs:
        name = sv.get("name")
        unit, desc = meta[name]
        if not desc:
            raise FmuBuildError(f"variable {name!r} needs a non-empty description")
        sv.set("description", desc)
        typ = sv[0]
        if typ.tag == "Real" and unit is not None:
            if unit not in units_table:
                raise FmuBuildError(f"unit {unit!r} of variable {name!r} is unknown; "
                                    f"known: {sorted(units_table)} (pass extra_units)")
            typ.set("unit", unit)
            if unit not in used_units:
                used_units.append(unit)
        elif typ.tag != "Real" and unit is not None:
            raise FmuBuildError(f"variable {name!r} is a {typ.tag}: only Reals carry units")
    return used_units


def _model_structure(structure: Element, svs: list, output_dependencies, initial_deps) -> None:
    """``ModelStructure``: each output with its direct dependencies (inputs) and its initial dependencies
    (inputs and parameters)."""
    index = {sv.get("name"): i + 1 for i, sv in enumerate(svs)}
    outputs = [sv.get("name") for sv in svs if sv.get("causality") == "output"]
    known_initial = {sv.get("name") for sv in svs
                     if sv.get("causality") in ("input", "parameter")}
    inputs = {sv.get("name") for sv in svs if sv.get("causality") == "input"}
    for child in list(structure):
        structure.remove(child)
    if not outputs:
        return
    out_el = SubElement(structure, "Outputs")
    for o in outputs:
        deps = _deps(output_dependencies, o, "output_dependencies")
        bad = [d for d in deps if d not in inputs]
        if bad:
            raise FmuBuildError(f"output {o!r}: direct dependencies must be inputs, got {bad}")
        SubElement(out_el, "Unknown", index=str(index[o]),
                   dependencies=" ".join(str(index[d]) for d in sorted(deps, key=index.get)))
    init_el = SubElement(structure, "InitialUnknowns")
    for o in outputs:
        deps = _deps(initial_deps, o, "initial_unknown_dependencies")
        bad = [d for d in deps if d not in known_initial]
        if bad:
            raise FmuBuildError(f"output {o!r}: initial dependencies must be inputs or "
                                f"parameters, got {bad}")
        SubElement(init_el, "Unknown", index=str(index[o]),
                   dependencies=" ".join(str(index[d]) for d in sorted(set(deps), key=index.get)))


def build_fmu(slave_source, class_name: str, output, *, bundled_packages: Sequence[str] = (),
              config: dict | None = None, meta: Mapping[str, tuple], output_dependencies: Deps,
              initial_unknown_dependencies: Deps, model_name: str | None = None,
              description: str | None = None, model_options: Mapping[str, bool] | None = None,
              default_experiment: Mapping[str, float] | None = None,
              extra_units: Mapping[str, Mapping[str, int]] | None = None,
              validate: bool = True, resource_files: Mapping[str, bytes] | None = None) -> Path:
    """Build an isolated, fully described FMI 2.0 CS FMU (see the module docstring).

    ``resource_files`` (``{file name: bytes}``) are written into ``resources/`` beside the
    configuration (the controller's precomputed default design).

    Returns
    -------
    Path
        The written FMU.

    Raises
    ------
    FmuBuildError
        Bad arguments, incomplete ``meta``/dependencies, unwritable output, or validation
        problems (listed in the message).
    """
    import pythonfmu  # build-time only
    from pythonfmu.osutil import get_platform  # noqa: F401  (ensures a pythonfmu with binaries)

    slave_text = _check_build_args(slave_source, class_name, output)
    slave_source, output = Path(slave_source), Path(output)
    config = {} if config is None else dict(config)
    pfmu_root = Path(pythonfmu.__file__).parent
    packages_all = {name: _package_files(name) for name in bundled_packages}
    packages_all["pythonfmu"] = [(f.relative_to(pfmu_root), f.read_text(encoding="utf-8"))
                                 for f in sorted(pfmu_root.glob("*.py"))]
    digest = _build_hash(slave_text, packages_all, config)
    prefix = f"{PREFIX_STEM}{digest}_"
    renames = {name: prefix + name for name in packages_all}
    module_name = prefix + slave_source.stem
    config = dict(config, build_id=prefix, slave_module=module_name)

    units_table = dict(UNITS)
    units_table.update({k: dict(v) for k, v in (extra_units or {}).items()})
    options = dict(_DEFAULT_OPTIONS)
    options.update(model_options or {})
    bad_opts = sorted(set(options) - set(_DEFAULT_OPTIONS))
    if bad_opts:
        raise FmuBuildError(f"unknown model_options {bad_opts}; known {sorted(_DEFAULT_OPTIONS)}")

    with tempfile.TemporaryDirectory(prefix="gaw_fmubuild_") as tmp:
        res = Path(tmp)
        _write_resources(res, packages_all, renames, slave_text, module_name, config, resource_files)
        root, starts = _pythonfmu_description(res, module_name, class_name, options, prefix)
        model_identifier = root.find("CoSimulation").get("modelIdentifier")
        # a guid that identifies the model description: derived from the code and config
        # hash and the description data (pythonfmu's default is a fresh uuid1 per build)
        desc_data = json.dumps([digest, sorted((k, list(v)) for k, v in meta.items()),
                                {k: str(v) for k, v in sorted(options.items())},
                                model_name, description, default_experiment],
                               sort_keys=True, default=str)
        root.set("guid", "{%s}" % uuid.UUID(hashlib.sha256(desc_data.encode()).hexdigest()[:32]))
        for sv in root.find("ModelVariables"):
            if sv[0].tag == "Real" and sv.get("name") in starts:
                sv[0].set("start", repr(float(starts[sv.get("name")])))
        _complete_model_description(root, meta, output_dependencies,
                                    initial_unknown_dependencies, options, default_experiment,
                                    description, model_name, units_table)
        xml = parseString(tostring(root, "UTF-8")).toprettyxml(encoding="UTF-8")
        _write_archive(output, xml, res, pfmu_root / "resources" / "binaries", model_identifier)

    if validate:
        from fmpy.validation import validate_fmu
        problems = validate_fmu(str(output))
        if problems:
            raise FmuBuildError(f"{output} fails fmpy validation: {problems}")
    return output


def _check_build_args(slave_source, class_name: str, output) -> str:
    """The slave's source text, after checking the arguments (pythonfmu's binary takes the first
    ``class X(Fmi2Slave):`` of the file, so the class must come first)."""
    slave_source = Path(slave_source)
    if not slave_source.is_file() or slave_source.suffix != ".py":
        raise FmuBuildError(f"slave_source must be an existing .py file, got {slave_source}")
    if not re.fullmatch(r"[A-Za-z_]\w*", class_name or ""):
        raise FmuBuildError(f"class_name must be a Python/C identifier, got {class_name!r}")
    if Path(output).suffix != ".fmu":
        raise FmuBuildError(f"output must be a .fmu file path, got {output}")
    slave_text = slave_source.read_text(encoding="utf-8")
    pattern = re.compile(r"^class (\w+)\(\s*Fmi2Slave\s*\)\s*:", re.M)
    found = pattern.findall(slave_text)
    if not found or found[0] != class_name:
        raise FmuBuildError(
            f"pythonfmu's binary takes the first line matching 'class X(Fmi2Slave):' in "
            f"{slave_source.name}; found {found}, need {class_name!r} first")
    return slave_text


def _write_resources(res: Path, packages_all: dict, renames: dict, slave_text: str, module_name: str,
                     config: dict, resource_files) -> None:
    """The FMU's ``resources/``: the renamed packages, the slave module, the configuration and the extra
    resource files."""
    for name, files in packages_all.items():
        for rel, text in files:
            dest = res / renames[name] / rel
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_text(rewrite_imports(text, renames), encoding="utf-8")
    (res / f"{module_name}.py").write_text(rewrite_imports(slave_text, renames), encoding="utf-8")
    (res / CONFIG_FILE).write_text(json.dumps(config, indent=1, sort_keys=True), encoding="utf-8")
    (res / "slavemodule.txt").write_text(module_name, encoding="utf-8")
    for name, data in (resource_files or {}).items():
        if Path(name).name != name or name in (CONFIG_FILE, "slavemodule.txt"):
            raise FmuBuildError(f"resource_files: {name!r} must be a plain file name other than the builder's own")
        (res / name).write_bytes(data)


def _pythonfmu_description(res: Path, module_name: str, class_name: str, options: dict, prefix: str):
    """pythonfmu's model description of the slave, instantiated once from the bundled copy, and the exact
    Real start values (pythonfmu writes 16 significant digits, which do not round-trip every double)."""
    sys.path.insert(0, str(res))
    try:
        importlib.invalidate_caches()
        mod = importlib.import_module(module_name)
        cls = getattr(mod, class_name)
        instance = cls(instance_name="build", resources=str(res))
        root = instance.to_xml({k: v for k, v in options.items()})
        starts = {v.name: v.start for v in instance.vars.values()
                  if type(v).__name__ == "Real" and getattr(v, "start", None) is not None}
    except FmuBuildError:
        raise
    except Exception as exc:
        raise FmuBuildError(f"instantiating {class_name} at build time failed: "
                            f"{type(exc).__name__}: {exc}") from exc
    finally:
        sys.path.remove(str(res))
        for key in [k for k in sys.modules if k.startswith(prefix)]:
            del sys.modules[key]
    return root, starts


def _write_archive(output: Path, xml: bytes, res: Path, bins: Path, model_identifier: str) -> None:
    """The FMU archive: the model description, ``resources/`` and pythonfmu's binaries renamed to the model
    identifier; written under a temporary name and renamed whole."""
    try:
        output.parent.mkdir(parents=True, exist_ok=True)
        tmp_out = output.with_name(output.name + ".part")
        with zipfile.ZipFile(tmp_out, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("modelDescription.xml", xml)
            for f in sorted(res.rglob("*")):
                if f.is_file() and "__pycache__" not in f.parts:
                    zf.write(f, arcname=(Path("resources") / f.relative_to(res)).as_posix())
            for f in sorted(bins.rglob("*")):
                if f.suffix in (".so", ".dll", ".dylib"):
                    rel = f.relative_to(bins)
                    zf.write(f, arcname=(Path("binaries") / rel.parent /
                                         f"{model_identifier}{f.suffix}").as_posix())
        tmp_out.replace(output)
    except OSError as exc:
        raise FmuBuildError(f"cannot write the FMU to {output}: {exc.strerror or exc}") from exc


def build_id_of(fmu_path) -> str:
    """The ``_gaw_<hash>_`` prefix of the bundled modules of a built FMU."""
    with zipfile.ZipFile(fmu_path) as zf:
        cfg = json.loads(zf.read(f"resources/{CONFIG_FILE}").decode("utf-8"))
    return cfg["build_id"]
