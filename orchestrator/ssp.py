"""SSP (System Structure and Parameterization 1.0): a reader and a writer of configurations, beside TOML.

:func:`read_ssp` turns an archive into the mapping a TOML configuration parses to (format 1;
:func:`orchestrator.config.load_config` reads ``.ssp`` files with it, as it reads TOML with
``tomllib``); :func:`write_ssp` writes a checked system as an archive, and
:func:`orchestrator.api.export_ssp` (``ga-walker export-ssp``) checks the configuration and
computes the plant's start first. This module imports no other layer of the orchestrator:
neither the configuration classes, nor the check, nor the master.

:func:`write_ssp` writes ``SystemStructure.ssd`` plus every FMU under ``resources/``. The SSD holds

* one ``ssd:Component`` per FMU with its inputs and outputs as connectors and a
  parameter binding (``ssv:ParameterSet``) with the configured parameters and the
  plant's start ``q_start[i]``, ``qd_start[i]`` as computed by the initialization
  sequence (the controller is instantiated and initialized once at export time to
  read its ``q_ref``, ``qd_ref`` at t0; the perturbation is added) -- so a master
  that knows nothing of the sequence (libcosim) starts from the same state;
* the connections;
* ``ssd:DefaultExperiment`` with start and stop time and the Open Simulation
  Platform annotation ``osp:FixedStepAlgorithm baseStepSize = h`` that libcosim reads;
* no ``[[inputs]]`` signal: SSP 1.0 cannot express one (:func:`inputs_left_out` says so; ``export-ssp``
  prints it); they are kept in our annotation only;
* the system's annotations: first OMSimulator's (``org.openmodelica``: a weakly coupled system with its
  fixed-step master ``oms:FixedStepMaster stepSize = h``; OMSimulator needs it to import the system), then
  ours of type ``org.ga-walker.orchestrator`` holding the orchestrator's
  configuration as JSON (ordering, initialization, guards, name mappings,
  recording), so that ``ga-walker run system.ssp`` reproduces ``run system.toml`` (OMSimulator refuses
  top-level annotations; archives written before kept ours there and are still read);

:func:`read_ssp` reads such an archive back (or any SSP 1.0 archive of FMI 2.0
co-simulation FMUs: then components, parameter values, connections and the step come
from the SSD alone; roles from component names ``plant`` / ``controller``). An archive is
unpacked once into ``ssp/`` of the cache folder (:mod:`orchestrator.cache`).

The SSD uses the literal prefixes ``ssd:``, ``ssc:``, ``ssv:``, ``osp:`` (libcosim's
parser matches prefixed names, not namespaces).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from .cache import cache_folder, make_temp, prune, publish
from .errors import ConfigError
from .inputs import input_to_mapping
from .names import NameMap

__all__ = ["read_ssp", "write_ssp", "check_destination", "config_to_mapping", "inputs_left_out", "GAW_ANNOTATION"]

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    "gaw": "https://ga-walker.invalid/ssp/orchestrator",
    "oms": "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd",
}
GAW_ANNOTATION = "org.ga-walker.orchestrator"
_SSC_TYPES = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean", "String": "String"}


def config_to_mapping(cfg, fmu_paths: dict | None = None) -> dict:
    """The TOML-equivalent mapping of a :class:`~orchestrator.config.SystemConfig` (format 1).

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
                                         ("description", g.description),
                                         ("outcome", None if g.outcome == "stop" else g.outcome)) if v is not None}
                      for g in cfg.guards]
    if cfg.record is not None:
        data["record"] = {"variables": list(cfg.record)}
    if cfg.inputs:
        data["inputs"] = [input_to_mapping(s) for s in cfg.inputs]
    return data


def inputs_left_out(cfg) -> list[str]:
    """What the SSD cannot hold of ``cfg``: one sentence per ``[[inputs]]`` signal. SSP 1.0 has no signal sources
    in its core standard (no time-varying value of a connector), so a signal is not written into the SSD's
    standard content -- libcosim and OMSimulator run the archive without it -- and kept only in the ga-walker
    annotation (a CSV table as its rows), which ``ga-walker run FILE.ssp`` and ``orchestrator.libcosim_run``
    apply."""
    return [f"{s.label}: the [[inputs]] {s.kind} on {s.variable} ({s.describe()}) is not expressible in SSP 1.0: "
            "left out of the SSD, so libcosim and OMSimulator run the archive without it; it is kept in the ga-walker "
            "annotation, which `ga-walker run FILE.ssp` and `python -m orchestrator.libcosim_run FILE.ssp` apply"
            for s in cfg.inputs]


def _q(prefix: str, tag: str) -> str:
    return f"{prefix}:{tag}"


def _fmt(x: float) -> str:
    return repr(float(x))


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
                   description="Exported by ga-walker (orchestrator.api.export_ssp)")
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
    # the system's annotations (SSP 1.0: ssd:System/ssd:Annotations, after the connections). OMSimulator reads
    # the first ssc:Annotation there and needs its org.openmodelica one to know the system's kind (without it:
    # "[NewSystem] internal error"): a weakly coupled system with its fixed-step master at h. Our own annotation
    # comes second (OMSimulator refuses any top-level element besides System, Enumerations, Units and
    # DefaultExperiment: "wrong xml schema detected"; it ignores further annotations of a system).
    sys_anns = el(system_el, "ssd", "Annotations")
    oms = el(el(el(sys_anns, "ssc", "Annotation", type="org.openmodelica"), "oms", "Annotations"),
             "oms", "SimulationInformation")
    el(oms, "oms", "FixedStepMaster", description="oms-ma", stepSize=_fmt(sim.step_size),
       absoluteTolerance="1e-06", relativeTolerance="1e-06")
    gaw = el(sys_anns, "ssc", "Annotation", type=GAW_ANNOTATION)
    mapping = config_to_mapping(cfg, fmu_paths=sources)
    cfg_el = el(gaw, "gaw", "Configuration", format="1")
    cfg_el.text = json.dumps(mapping, sort_keys=True)
    # the experiment: start and stop time as attributes (where libcosim and OMSimulator read them); the result
    # file OMSimulator writes; the fixed step libcosim reads (osp:FixedStepAlgorithm)
    exp = el(root, "ssd", "DefaultExperiment", startTime=_fmt(sim.start_time), stopTime=_fmt(sim.stop_time))
    exp_anns = el(exp, "ssd", "Annotations")
    el(el(el(exp_anns, "ssc", "Annotation", type="org.openmodelica"), "oms", "Annotations"), "oms",
       "SimulationInformation", resultFile="ga_walker_system_res.mat", loggingInterval="0.0", bufferSize="10")
    ann = el(exp_anns, "ssc", "Annotation", type="com.opensimulationplatform")
    el(el(ann, "osp", "Algorithm"), "osp", "FixedStepAlgorithm", baseStepSize=_fmt(sim.step_size))
    # schema order: System (Elements, Connections, Annotations), DefaultExperiment
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def check_destination(path) -> Path:
    """``path`` as a Path; ConfigError unless it ends in ``.ssp``."""
    path = Path(path)
    if path.suffix.lower() != ".ssp":
        raise ConfigError(f"export: the destination must end in .ssp, got {str(path)!r}")
    return path


def write_ssp(system, starts: dict, path) -> Path:
    """Write a checked system as an SSP archive that libcosim (and ``ga-walker run``) can load.

    Parameters
    ----------
    system : orchestrator.check.ResolvedSystem
        The system, checked against its FMUs.
    starts : dict
        ``{(component, variable name): value}``: the plant's start of the initialization
        sequence (:meth:`orchestrator.master.Master.plant_start`), written into its parameter set.
    path : path
        Destination ``.ssp`` file (written to a temporary file, then moved into place).

    Raises
    ------
    ConfigError
        For a destination that is not ``.ssp`` or not writable.
    """
    path = check_destination(path)
    sources = {name: f"resources/{name}.fmu" for name in system.components}
    xml = _ssd_xml(system, starts, sources)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".ga-walker-", suffix=".ssp.part", dir=path.parent)
    except OSError as e:
        raise ConfigError(f"export: cannot write {str(path)!r}: {e}") from None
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


#: unpacked archives kept in the cache (the least recently unpacked are deleted first)
KEEP_UNPACKED = 8


def _has_ssd(folder: Path) -> bool:
    return (folder / "SystemStructure.ssd").is_file()


def _extract(path: Path) -> Path:
    """The archive unpacked in ``ssp/`` of the cache folder (once per content), checked for unsafe paths."""
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    folder = cache_folder("ssp")
    target = folder / digest
    if _has_ssd(target):
        return target
    try:
        tmp = make_temp(folder, "unpack")
    except OSError as e:
        raise ConfigError(f"{str(path)!r}: cannot unpack it into the cache folder {str(folder)!r}: {e} "
                          "(set GA_WALKER_CACHE to another folder)") from None
    try:
        with zipfile.ZipFile(path) as zf:
            for member in zf.namelist():
                dest = (tmp / member).resolve()
                if not str(dest).startswith(str(tmp.resolve())):
                    raise ConfigError(f"{str(path)!r}: unsafe path {member!r} in the archive")
            zf.extractall(tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    publish(tmp, target, _has_ssd)
    prune(folder, "", keep=KEEP_UNPACKED)
    return target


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


def read_ssp(path) -> tuple[dict, Path]:
    """Read an ``.ssp`` archive (or an extracted folder / an ``.ssd`` file) as a configuration mapping.

    Returns
    -------
    data : dict
        The mapping a TOML configuration parses to (format 1), for
        :func:`orchestrator.config.config_from_mapping`.
    folder : Path
        The folder that relative FMU paths in ``data`` are relative to.

    Raises
    ------
    ConfigError
        When the file is no SSP archive, its SSD is not valid XML, or its annotation not valid JSON.
    """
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
    # ours is in the system's annotations (older exports: the top-level annotations)
    for ann in (root.findall("ssd:System/ssd:Annotations/ssc:Annotation", ns)
                + root.findall("ssd:Annotations/ssc:Annotation", ns)):
        if ann.get("type") == GAW_ANNOTATION:
            node = ann.find("gaw:Configuration", ns)
            if node is not None and node.text:
                try:
                    data = json.loads(node.text)
                except ValueError as e:
                    raise ConfigError(f"{str(path)!r}: the ga-walker annotation is not valid JSON: {e}") from None
                if isinstance(data, dict):
                    _merge_ssd_parameters(root, ns, data)
                return data, folder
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
    return data, folder
