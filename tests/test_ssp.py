"""SSP export/import and the FMUs' declared dependencies (ModelStructure).

* ModelStructure: a master that builds the signal-dependency graph from the two model
  descriptions (``fmpy.read_model_description``: ``Outputs/Unknown dependencies``) and the
  standard wiring finds no algebraic loop: the plant's outputs depend on no input, the
  controller's torques depend on q, qd (direct feedthrough). A plant that declared (or left
  undeclared) a dependency of q on tau would close a loop -- checked on an edited copy, so
  the test detects what it claims to.
* The exported .ssp: valid against the SSP 1.0 schemas (fmpy's ``read_ssd(validate=True)``),
  one component per FMU with its connectors, one connection per signal, the fixed step, the
  parameter set; libcosim (which parses the SSD by literal ``ssd:``/``ssv:`` prefixes) loads it.
* Import: a plain SSP written by another tool (no ga-walker annotation) runs with its own
  parameter values and connections; our annotation round-trips roles, initialization, guards.

Model descriptions are read in-process (no FMU is loaded); runs go through subprocesses.
"""
from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from orchestrator.builtin import builder_available

PY = sys.executable
pytestmark = pytest.mark.skipif(not (builder_available("plant") and builder_available("controller")),
                                reason="the builtin FMU builders do not exist yet")


@pytest.fixture(scope="module")
def fmus(builtin_fmus):
    return {"plant": Path(builtin_fmus["plant", 4]), "controller": Path(builtin_fmus["controller", 4])}


# ----------------------------------------------------------------------------- dependency analysis


def dependency_graph(mds: dict, connections: list, override: dict | None = None) -> dict:
    """Directed graph over (component, variable): input -> output within an FMU (declared direct
    dependencies; an undeclared list means 'depends on every input'), output -> input along connections."""
    graph: dict = {}
    for comp, md in mds.items():
        inputs = [v.name for v in md.modelVariables if v.causality == "input"]
        for u in md.outputs:
            out = u.variable.name
            if override and (comp, out) in override:
                deps = override[(comp, out)]
            elif u.dependencies is None:
                deps = inputs
            else:
                deps = [d.name for d in u.dependencies if d.causality == "input"]
            for d in deps:
                graph.setdefault((comp, d), set()).add((comp, out))
    for (sc, sv), (tc, tv) in connections:
        graph.setdefault((sc, sv), set()).add((tc, tv))
    return graph


def find_cycle(graph: dict):
    """A cycle as a list of nodes, or None (iterative DFS, white/grey/black)."""
    colour, parent = {}, {}
    for start in list(graph):
        if colour.get(start):
            continue
        stack = [(start, iter(sorted(graph.get(start, ()))))]
        colour[start] = 1
        while stack:
            node, it = stack[-1]
            nxt = next(it, None)
            if nxt is None:
                colour[node] = 2
                stack.pop()
                continue
            if colour.get(nxt) == 1:
                cyc, cur = [nxt], node
                while cur != nxt:
                    cyc.append(cur)
                    cur = parent[cur]
                return cyc[::-1]
            if not colour.get(nxt):
                colour[nxt], parent[nxt] = 1, node
                stack.append((nxt, iter(sorted(graph.get(nxt, ())))))
    return None


def standard_wiring(n=4):
    c = [(("plant", f"q[{i}]"), ("controller", f"q[{i}]")) for i in range(1, n + 1)]
    c += [(("plant", f"qd[{i}]"), ("controller", f"qd[{i}]")) for i in range(1, n + 1)]
    c += [(("controller", f"tau[{i}]"), ("plant", f"tau[{i}]")) for i in range(2, n + 1)]
    c += [(("plant", name), ("controller", name)) for name in ("steps", "t_impact")]   # heel strikes
    return c


def test_model_structure_declares_no_algebraic_loop(fmus):
    from fmpy import read_model_description
    mds = {k: read_model_description(str(p)) for k, p in fmus.items()}
    plant, ctrl = mds["plant"], mds["controller"]
    # the plant: every output declared, none depends on an input
    outs = {u.variable.name for u in plant.outputs}
    assert outs == {v.name for v in plant.modelVariables if v.causality == "output"}
    assert all(u.dependencies == [] for u in plant.outputs)
    # the controller: tau[i] depends directly on every q, qd (feedthrough), on the sensor's q_meas (measurement = 1)
    # and on the plant's heel strikes (steps, t_impact restart the step), the reference on the heel strikes (and
    # q_meas: with measurement = 1 the state it is taken at is the observer's)
    deps = {u.variable.name: {d.name for d in u.dependencies} for u in ctrl.outputs}
    walk = {"steps", "t_impact"}
    qs = ({f"q[{i}]" for i in range(1, 5)} | {f"qd[{i}]" for i in range(1, 5)} | {f"q_meas[{i}]" for i in range(1, 5)}
          | walk)
    for i in range(2, 5):
        assert deps[f"tau[{i}]"] == qs
    for i in range(1, 5):
        meas = {f"q_meas[{j}]" for j in range(1, 5)}
        assert deps[f"q_ref[{i}]"] == walk | meas and deps[f"qd_ref[{i}]"] == walk | meas
    graph = dependency_graph(mds, standard_wiring())
    assert find_cycle(graph) is None
    # the evaluation order that follows: plant outputs -> controller -> plant inputs
    assert ("controller", "tau[2]") in graph[("controller", "q[1]")]
    # negative controls: a plant whose q[1] depended on tau[2], or left its dependencies undeclared,
    # closes the loop plant.q -> controller.q -> controller.tau -> plant.tau -> plant.q
    cyc = find_cycle(dependency_graph(mds, standard_wiring(), override={("plant", "q[1]"): ["tau[2]"]}))
    assert cyc is not None and ("plant", "tau[2]") in cyc and ("controller", "tau[2]") in cyc
    undeclared = {("plant", u.variable.name): [v.name for v in plant.modelVariables if v.causality == "input"]
                  for u in plant.outputs}
    assert find_cycle(dependency_graph(mds, standard_wiring(), override=undeclared)) is not None


def test_orchestrator_orders_plant_before_controller(fmus, tmp_path):
    """Our master derives the same order from ModelStructure (validate prints it)."""
    p = subprocess.run([PY, "-m", "orchestrator", "validate"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    assert "evaluation order plant -> controller" in p.stdout


# ----------------------------------------------------------------------------- the exported .ssp

SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"


@pytest.fixture(scope="module")
def default_ssp(tmp_path_factory, fmus):
    out = tmp_path_factory.mktemp("ssp") / "default.ssp"
    p = subprocess.run([PY, "-m", "orchestrator", "export-ssp", "--output", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    return out


def test_exported_ssp_is_valid_and_complete(default_ssp):
    from fmpy.ssp.ssd import read_ssd
    ssd = read_ssd(str(default_ssp), validate=True)          # SSP 1.0 XML schemas
    names = {e.name for e in ssd.system.elements}
    assert names == {"plant", "controller"}
    with zipfile.ZipFile(default_ssp) as zf:
        members = set(zf.namelist())
        root = ET.fromstring(zf.read("SystemStructure.ssd"))
    assert {"SystemStructure.ssd", "resources/plant.fmu", "resources/controller.fmu"} <= members
    conns = root.findall(f"{{{SSD}}}System/{{{SSD}}}Connections/{{{SSD}}}Connection")
    assert len(conns) == 4 + 4 + 3 + 2          # q, qd, tau and the heel strikes (steps, t_impact)
    pairs = {(c.get("startElement"), c.get("startConnector"), c.get("endElement"), c.get("endConnector"))
             for c in conns}
    assert ("controller", "tau[3]", "plant", "tau[3]") in pairs and ("plant", "qd[4]", "controller", "qd[4]") in pairs
    # literal prefixes (libcosim matches them textually) and the fixed step libcosim reads
    with zipfile.ZipFile(default_ssp) as zf:
        text = zf.read("SystemStructure.ssd").decode()
    assert "<ssd:SystemStructureDescription" in text and '<osp:FixedStepAlgorithm baseStepSize="0.001"' in text
    de = root.find(f"{{{SSD}}}DefaultExperiment")
    assert float(de.get("startTime")) == 0.0 and float(de.get("stopTime")) == 0.5


def test_ssp_round_trip_keeps_the_orchestrator_configuration(default_ssp):
    from orchestrator.config import load_config
    a, b = load_config(None), load_config(default_ssp)
    assert b.initialization.reference == a.initialization.reference == "controller"
    assert b.initialization.plant == "plant" and b.initialization.perturbation == a.initialization.perturbation
    assert [(g.variable, g.min) for g in b.guards] == [(g.variable, g.min) for g in a.guards]
    assert b.simulation.step_size == a.simulation.step_size and b.simulation.ordering == a.simulation.ordering
    assert {n: c.role for n, c in b.components.items()} == {"plant": "plant", "controller": "controller"}
    assert all(c.fmu is not None and Path(c.fmu).is_file() for c in b.components.values())


PLAIN_SSD = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
    xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="plain">
  <ssd:System name="only_a_plant">
    <ssd:Elements>
      <ssd:Component name="chain" source="resources/chain.fmu" type="application/x-fmu-sharedlibrary">
        <ssd:Connectors>
          <ssd:Connector name="tau[2]" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="q[1]" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
        <ssd:ParameterBindings>
          <ssd:ParameterBinding>
            <ssd:ParameterValues>
              <ssv:ParameterSet version="1.0" name="p">
                <ssv:Parameters>
                  <ssv:Parameter name="q_start[1]"><ssv:Real value="0.125"/></ssv:Parameter>
                  <ssv:Parameter name="g"><ssv:Real value="0.0"/></ssv:Parameter>
                </ssv:Parameters>
              </ssv:ParameterSet>
            </ssd:ParameterValues>
          </ssd:ParameterBinding>
        </ssd:ParameterBindings>
      </ssd:Component>
    </ssd:Elements>
  </ssd:System>
  <ssd:DefaultExperiment startTime="0" stopTime="0.01"/>
</ssd:SystemStructureDescription>
"""


def test_plain_ssp_from_another_tool_runs_with_its_parameters(tmp_path, fmus):
    """No ga-walker annotation: components, parameter values and the experiment come from the SSD."""
    from fmpy.ssp.ssd import read_ssd
    ssp = tmp_path / "plain.ssp"
    with zipfile.ZipFile(ssp, "w") as zf:
        zf.writestr("SystemStructure.ssd", PLAIN_SSD)
        zf.write(fmus["plant"], "resources/chain.fmu")
    read_ssd(str(ssp), validate=True)
    p = subprocess.run([PY, "-m", "orchestrator", "run", str(ssp), "--out", str(tmp_path / "o"), "--no-plots",
                        "-q"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    from fmpy.util import read_csv
    r = read_csv(str(tmp_path / "o" / "results.csv"))
    # g = 0 and zero torque (unconnected inputs keep their start 0): the chain does not move
    assert len(r) == 11 and r["time"][-1] == pytest.approx(0.01)
    assert np.all(r["q[1]"] == 0.125) and np.all(r["qd[1]"] == 0.0)
    assert "tau[2] is not connected" in p.stderr


def _edit_ssd(src: Path, dst: Path, edit) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "SystemStructure.ssd":
                data = edit(data.decode("utf-8")).encode("utf-8")
            zout.writestr(item, data)
    return dst


def _add_controller_parameter(text: str, name: str, value: float) -> str:
    i = text.index('<ssd:Component name="controller"')
    j = text.index("</ssd:Connectors>", i) + len("</ssd:Connectors>")
    binding = ('<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>'
               '<ssv:ParameterSet version="1.0" name="edited"><ssv:Parameters>'
               f'<ssv:Parameter name="{name}"><ssv:Real value="{value!r}"/></ssv:Parameter>'
               '</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding>'
               '</ssd:ParameterBindings>')
    return text[:j] + binding + text[j:]


def test_edited_ssp_parameters_apply_to_our_run_as_to_libcosim(default_ssp, tmp_path):
    """The SSD's parameter sets are authoritative (libcosim applies them): an edit after export is
    used by `run X.ssp`, and a misspelt name is refused by the check (libcosim would only warn)."""
    from orchestrator.config import load_config
    edited = _edit_ssd(default_ssp, tmp_path / "theta22.ssp", lambda t: _add_controller_parameter(t, "theta", 22.0))
    cfg = load_config(edited)
    # (the export wrote the sampled-data controller's sample_period and input_delay for its master)
    assert cfg.components["controller"].parameters == {"theta": 22.0, "sample_period": 1e-3, "input_delay": 0}
    # the exported plant start is not taken as a parameter: the initialization sequence recomputes it
    assert not any(k.startswith(("q_start", "qd_start")) for k in cfg.components["plant"].parameters)
    bad = _edit_ssd(default_ssp, tmp_path / "thetta.ssp", lambda t: _add_controller_parameter(t, "thetta", 22.0))
    p = subprocess.run([PY, "-m", "orchestrator", "validate", str(bad)], capture_output=True, text=True, timeout=600)
    assert p.returncode == 2 and "unknown variable controller.thetta" in p.stderr, p.stderr


def test_the_mapping_of_a_configuration_keeps_a_guards_outcome():
    """config_to_mapping (what export-ssp stores in its annotation) keeps a guard's outcome: an exported walk's
    "done" guard comes back as "done", not as the default "stop"."""
    from orchestrator.config import config_from_mapping
    from orchestrator.ssp import config_to_mapping
    data = {"format": 1, "simulation": {"stop_time": 1.0, "step_size": 1e-3},
            "components": {"plant": {"builtin": "plant", "links": 4}, "controller": {"builtin": "controller", "links": 4}},
            "guards": [{"variable": "plant.steps", "max": 9.5, "outcome": "done", "description": "ten steps"},
                       {"variable": "plant.y[2]", "min": 0.0}]}
    cfg = config_from_mapping(data)
    back = config_from_mapping(config_to_mapping(cfg))
    assert [g.outcome for g in back.guards] == ["done", "stop"]
    assert [g.outcome for g in cfg.guards] == ["done", "stop"]
