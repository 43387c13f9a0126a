"""SSP (System Structure and Parameterization 1.0) export and import.

:func:`export_ssp` writes a system as an ``.ssp`` archive: ``SystemStructure.ssd``
plus every FMU under ``resources/``. The SSD holds

* one ``ssd:Component`` per FMU with its inputs and outputs as connectors and a
  parameter binding (``ssv:ParameterSet``) with the configured parameters and the
  plant's start ``q_start[i]``, ``qd_start[i]`` as computed by the initialization
  sequence (the controller is instantiated and initialized once at export time to
  read its ``q_ref``, ``qd_ref`` at t0; the perturbation is added) -- so a master
  that knows nothing of the sequence (libcosim) starts from the same state;
* the connections;
* ``ssd:DefaultExperiment`` with start and stop time and the Open Simulation
  Platform annotation ``osp:FixedStepAlgorithm baseStepSize = h`` that libcosim reads;
* an annotation of type ``org.ga-walker.orchestrator`` holding the orchestrator's
  configuration as JSON (ordering, initialization, guards, name mappings,
  recording), so that ``ga-walker run system.ssp`` reproduces ``run system.toml``.

:func:`config_from_ssp` reads such an archive back (or any SSP 1.0 archive of FMI 2.0
co-simulation FMUs: then components, parameter values, connections and the step come
from the SSD alone; roles from component names ``plant`` / ``controller``).

The SSD uses the literal prefixes ``ssd:``, ``ssc:``, ``ssv:``, ``osp:`` (libcosim's
parser matches prefixed names, not namespaces).
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from .config import ConfigError, SystemConfig, config_from_mapping, load_config

__all__ = ["export_ssp", "config_from_ssp", "config_to_mapping", "GAW_ANNOTATION"]

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    "gaw": "https://ga-walker.invalid/ssp/orchestrator",
}
GAW_ANNOTATION = "org.ga-walker.orchestrator"
_SSC_TYPES = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean", "String": "String"}


def config_to_mapping(cfg: SystemConfig, fmu_paths: dict | None = None) -> dict:
    """The TOML-equivalent mapping of a configuration (format 1).

    ``fmu_paths`` (component -> path string) replaces each component's FMU (builtin
    components then become ``fmu = ...`` entries).
    """
    sim = cfg.simulation
    data: dict = {"format": 1, "simulation": {"start_time": sim.start_time, "stop_time": sim.stop_time,
                                              "step_size": sim.step_size, "ordering": sim.ordering,
                                              "record_every": sim.record_every}}
    if sim.order is not None:
        data["simulation"]["order"] = list(sim.order)
    comps = {}
    for name, c in cfg.components.items():
        t: dict = {}
        if fmu_paths and name in fmu_paths:
            t["fmu"] = fmu_paths[name]
        elif c.builtin is not None:
            t["builtin"], t["links"] = c.builtin, c.links
        else:
            t["fmu"] = str(c.fmu)
        t["role"] = c.role
        if c.parameters:
            t["parameters"] = dict(c.parameters)
        if c.names:
            t["names"] = dict(c.names)
        comps[name] = t
    data["components"] = comps
    if cfg.connections is not None:
        data["connections"] = [{"from": c.source, "to": c.target} for c in cfg.connections]
    init = cfg.initialization
    data["initialization"] = {"reference": init.reference or "none", "perturbation": dict(init.perturbation)}
    if init.plant:
        data["initialization"]["plant"] = init.plant
    data["guards"] = [{k: v for k, v in (("variable", g.variable), ("min", g.min), ("max", g.max),
                                         ("description", g.description)) if v is not None}
                      for g in cfg.guards]
    if cfg.record is not None:
        data["record"] = {"variables": list(cfg.record)}
    return data


def _q(prefix: str, tag: str) -> str:
    return f"{prefix}:{tag}"


def _fmt(x: float) -> str:
    return repr(float(x))


def _reference_start(system) -> dict:
    """Plant start values of the initialization sequence: {(component, variable name): value}."""
    from .master import FMUFailure, _Slave

    cfg = system.config
    init = cfg.initialization
    out: dict = {}
    if system.start_vars is None or init.plant is None:
        return out
    starts = []
    if init.reference is not None and system.reference_vars is not None:
        workdir = Path(tempfile.mkdtemp(prefix="ga-walker-ssp-"))
        s = _Slave(system.components[init.reference], workdir)
        try:
            try:
                s.fmu.instantiate(callbacks=s._callbacks, loggingOn=True)
            except Exception as e:
                raise ConfigError(f"export: cannot instantiate {init.reference}: {e}") from None
            s.instantiated = True
            t0 = cfg.simulation.start_time
            s.call("fmi2SetupExperiment", t0, s.fmu.setupExperiment, None, t0, None)
            for var, value in system.parameters[init.reference]:
                s.set_value(var, value, t0)
            s.call("fmi2EnterInitializationMode", t0, s.fmu.enterInitializationMode)
            s.call("fmi2ExitInitializationMode", t0, s.fmu.exitInitializationMode)
            for qv, qdv in system.reference_vars:
                starts.append(list(s.fmu.getReal([qv.valueReference, qdv.valueReference])))
        except FMUFailure as e:
            raise ConfigError(f"export: initializing {init.reference} failed: {e}") from None
        finally:
            s.free()
            shutil.rmtree(workdir, ignore_errors=True)
    else:
        overrides = {id(var): val for var, val in system.parameters[init.plant]}
        for pair in system.start_vars:
            starts.append([float(overrides.get(id(v), v.start or 0.0)) if v is not None else 0.0 for v in pair])
    for i, pair in enumerate(system.start_vars):
        for j, base in enumerate(("q", "qd")):
            if pair[j] is not None:
                out[(init.plant, pair[j].name)] = starts[i][j] + init.perturbation.get(f"{base}[{i + 1}]", 0.0)
    return out


def _ssd_xml(system, starts: dict, sources: dict) -> bytes:
    for p, uri in NS.items():
        ET.register_namespace(p, uri)
    cfg = system.config
    sim = cfg.simulation

    def el(parent, prefix, tag, **attrs):
        e = ET.SubElement(parent, f"{{{NS[prefix]}}}{tag}")
        for k, v in attrs.items():
            e.set(k, str(v))
        return e

    root = ET.Element(f"{{{NS['ssd']}}}SystemStructureDescription", {"version": "1.0", "name": "ga_walker_system"})
    system_el = el(root, "ssd", "System", name="ga_walker_system",
                   description="Exported by ga-walker (orchestrator.ssp.export_ssp)")
    elements = el(system_el, "ssd", "Elements")
    for name in system.order:
        comp = system.components[name]
        ce = el(elements, "ssd", "Component", name=name, source=sources[name], type="application/x-fmu-sharedlibrary")
        conns = el(ce, "ssd", "Connectors")
        for v in comp.model_description.modelVariables:
            if v.causality in ("input", "output") and v.type in _SSC_TYPES:
                c = el(conns, "ssd", "Connector", name=v.name, kind=v.causality)
                el(c, "ssc", _SSC_TYPES[v.type])
        values = [(var, value) for var, value in system.parameters[name]]
        start_overrides = {vname: val for (cname, vname), val in starts.items() if cname == name}
        values = [(v, x) for v, x in values if v.name not in start_overrides]
        values += [(comp.variables[vname], val) for vname, val in start_overrides.items()]
        if values:
            pb = el(el(ce, "ssd", "ParameterBindings"), "ssd", "ParameterBinding")
            ps = el(el(pb, "ssd", "ParameterValues"), "ssv", "ParameterSet", version="1.0", name="default")
            params = el(ps, "ssv", "Parameters")
            for var, value in values:
                p = el(params, "ssv", "Parameter", name=var.name)
                t = _SSC_TYPES.get(var.type, "Real")
                if t == "Real":
                    el(p, "ssv", "Real", value=_fmt(value))
                elif t == "Integer":
                    el(p, "ssv", "Integer", value=int(value))
                elif t == "Boolean":
                    el(p, "ssv", "Boolean", value=str(bool(value)).lower())
                else:
                    el(p, "ssv", "String", value=str(value))
    conns_el = el(system_el, "ssd", "Connections")
    for c in system.connections:
        el(conns_el, "ssd", "Connection", startElement=c.source, startConnector=c.source_var.name,
           endElement=c.target, endConnector=c.target_var.name)
    exp = el(root, "ssd", "DefaultExperiment", startTime=_fmt(sim.start_time), stopTime=_fmt(sim.stop_time))
    ann = el(el(exp, "ssd", "Annotations"), "ssc", "Annotation", type="com.opensimulationplatform")
    el(el(ann, "osp", "Algorithm"), "osp", "FixedStepAlgorithm", baseStepSize=_fmt(sim.step_size))
    anns = el(root, "ssd", "Annotations")
    gaw = el(anns, "ssc", "Annotation", type=GAW_ANNOTATION)
    mapping = config_to_mapping(cfg, fmu_paths=sources)
    cfg_el = el(gaw, "gaw", "Configuration", format="1")
    cfg_el.text = json.dumps(mapping, sort_keys=True)
    # schema order: System, ..., DefaultExperiment, Annotations
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def export_ssp(config, path) -> Path:
    """Write the system as an SSP archive that libcosim (and ``ga-walker run``) can load.

    Parameters
    ----------
    config : None, path, mapping or SystemConfig
        The system (None: the embedded default scenario); checked first.
    path : path
        Destination ``.ssp`` file (written to a temporary file, then moved into place).

    Raises
    ------
    ConfigError
        For any configuration problem, a destination that is not ``.ssp`` or not writable.
    """
    from .check import resolve_system

    path = Path(path)
    if path.suffix.lower() != ".ssp":
        raise ConfigError(f"export: the destination must end in .ssp, got {str(path)!r}")
    system = resolve_system(load_config(config))
    starts = _reference_start(system)
    sources = {name: f"resources/{name}.fmu" for name in system.components}
    xml = _ssd_xml(system, starts, sources)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".ga-walker-", suffix=".ssp.part", dir=path.parent)
    except OSError as e:
        raise ConfigError(f"export: cannot write {str(path)!r}: {e}") from None
    import os
    os.close(fd)
    try:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("SystemStructure.ssd", xml)
            for name, comp in system.components.items():
                zf.write(comp.path, sources[name])
        umask = os.umask(0)           # mkstemp makes 0600; give the archive a new file's mode (0644 at umask 022)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def _extract(path: Path) -> Path:
    from .builtin import cache_dir
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    target = cache_dir().parent / "ssp" / digest
    if (target / "SystemStructure.ssd").is_file():
        return target
    tmp = Path(tempfile.mkdtemp(prefix=".ssp-", dir=_mk(target.parent)))
    try:
        with zipfile.ZipFile(path) as zf:
            for member in zf.namelist():
                dest = (tmp / member).resolve()
                if not str(dest).startswith(str(tmp.resolve())):
                    raise ConfigError(f"{str(path)!r}: unsafe path {member!r} in the archive")
            zf.extractall(tmp)
        try:
            tmp.replace(target)          # atomic; fails if another process put a folder there first
        except OSError:
            if (target / "SystemStructure.ssd").is_file():
                return target            # a concurrent extraction of the same archive won: use it
            # a damaged leftover (not made by this function, which only renames complete folders):
            # move it aside atomically so that no reader sees it half deleted, then take its place
            trash = Path(tempfile.mkdtemp(prefix=".ssp-trash-", dir=target.parent))
            target.replace(trash / "old")
            shutil.rmtree(trash, ignore_errors=True)
            tmp.replace(target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target


def _mk(p: Path) -> Path:
    p.mkdir(parents=True, exist_ok=True)
    return p


def _value(pe) -> object:
    for child in pe:
        tag = child.tag.split("}")[-1]
        v = child.get("value")
        if tag == "Real":
            return float(v)
        if tag == "Integer":
            return int(v)
        if tag == "Boolean":
            return v.strip().lower() in ("true", "1")
        if tag == "String":
            return v
    return None


def _ssd_parameters(root, ns) -> dict:
    """{component: {variable: value}} from the SSD's inline parameter sets."""
    out: dict = {}
    system = root.find("ssd:System", ns)
    if system is None:
        return out
    for ce in system.findall("ssd:Elements/ssd:Component", ns):
        params = out.setdefault(ce.get("name"), {})
        for pe in ce.findall("ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues/"
                             "ssv:ParameterSet/ssv:Parameters/ssv:Parameter", ns):
            val = _value(pe)
            if val is not None:
                params[pe.get("name")] = val
    return out


def _merge_ssd_parameters(root, ns, data: dict) -> None:
    """Make the SSD's parameter sets authoritative over the embedded configuration.

    libcosim (and any SSP tool) applies the SSD's parameter values; so does ``run X.ssp``, so
    that an archive edited after export runs alike everywhere and a misspelt name is refused
    by the check. The plant start written by the export (``q_start[i]``, ``qd_start[i]``,
    the result of the initialization sequence) is left out when the embedded configuration
    has that sequence, which recomputes it.
    """
    from .config import NameMap

    comps = data.get("components")
    if not isinstance(comps, dict):
        return
    init = data.get("initialization") or {}
    plant = init.get("plant")
    sequence = plant is not None and (init.get("reference", "none") not in (None, "none", "None")
                                      or bool(init.get("perturbation")))
    for name, params in _ssd_parameters(root, ns).items():
        comp = comps.get(name)
        if not isinstance(comp, dict) or not params:
            continue
        if sequence and name == plant:
            names = NameMap(comp.get("names") or {})
            skip = {names.to_actual(f"{base}[{i}]") for base in ("q_start", "qd_start") for i in range(1, 1000)}
            params = {k: v for k, v in params.items() if k not in skip}
        comp.setdefault("parameters", {}).update(params)


def config_from_ssp(path) -> SystemConfig:
    """Read an ``.ssp`` archive (or an extracted folder / an ``.ssd`` file) as a configuration."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"SSP file {str(path)!r} does not exist")
    if path.is_file() and path.suffix.lower() == ".ssp":
        if not zipfile.is_zipfile(path):
            raise ConfigError(f"{str(path)!r} is not an SSP archive (not a zip file)")
        folder = _extract(path)
        ssd = folder / "SystemStructure.ssd"
    elif path.is_dir():
        folder, ssd = path, path / "SystemStructure.ssd"
    else:
        folder, ssd = path.parent, path
    if not ssd.is_file():
        raise ConfigError(f"{str(path)!r}: no SystemStructure.ssd")
    try:
        root = ET.parse(ssd).getroot()
    except ET.ParseError as e:
        raise ConfigError(f"{str(ssd)!r} is not valid XML: {e}") from None
    ns = {k: v for k, v in NS.items()}
    for ann in root.findall("ssd:Annotations/ssc:Annotation", ns):
        if ann.get("type") == GAW_ANNOTATION:
            node = ann.find("gaw:Configuration", ns)
            if node is not None and node.text:
                try:
                    data = json.loads(node.text)
                except ValueError as e:
                    raise ConfigError(f"{str(path)!r}: the ga-walker annotation is not valid JSON: {e}") from None
                _merge_ssd_parameters(root, ns, data)
                return config_from_mapping(data, base_dir=folder, source=str(path))
    # a plain SSP: components, parameters, connections, default experiment
    system = root.find("ssd:System", ns)
    if system is None:
        raise ConfigError(f"{str(ssd)!r}: no ssd:System element")
    comps = {}
    for ce in system.findall("ssd:Elements/ssd:Component", ns):
        name = ce.get("name")
        params = {}
        for pe in ce.findall("ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues/"
                             "ssv:ParameterSet/ssv:Parameters/ssv:Parameter", ns):
            val = _value(pe)
            if val is not None:
                params[pe.get("name")] = val
        comps[name] = {"fmu": ce.get("source", ""), "parameters": params}
    conns = [{"from": f"{c.get('startElement')}.{c.get('startConnector')}",
              "to": f"{c.get('endElement')}.{c.get('endConnector')}"}
             for c in system.findall("ssd:Connections/ssd:Connection", ns)]
    sim: dict = {}
    exp = root.find("ssd:DefaultExperiment", ns)
    if exp is not None:
        if exp.get("startTime"):
            sim["start_time"] = float(exp.get("startTime"))
        if exp.get("stopTime"):
            sim["stop_time"] = float(exp.get("stopTime"))
        fs = exp.find("ssd:Annotations/ssc:Annotation/osp:Algorithm/osp:FixedStepAlgorithm", ns)
        if fs is not None and fs.get("baseStepSize"):
            sim["step_size"] = float(fs.get("baseStepSize"))
    data = {"simulation": sim, "components": comps, "connections": conns,
            "initialization": {"reference": "none"}}
    if not math.isfinite(sim.get("step_size", 1e-3)):
        raise ConfigError(f"{str(path)!r}: baseStepSize is not finite")
    return config_from_mapping(data, base_dir=folder, source=str(path))
