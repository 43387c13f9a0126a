"""The exported SSP against the SSP 1.0 XML schemas and against what OMSimulator's importer accepts (issue 14).

The schemas are the Modelica Association's SSP 1.0.1 files, vendored in tests/ssp_schema/ (no network at run
time). ``ssc:Annotation`` and ``ssd:ParameterValues`` take any content with ``processContents="lax"``, so the
validation loads the SSD and SSV schemas together: the inline ``ssv:ParameterSet`` is then validated too, and
the tools' annotations (osp, oms, ours) are checked to be one element each, as SSP 1.0 allows.

OMSimulator itself could not be installed here (its PyPI package downloads its binaries from the vendor's
server while it builds, and this machine reaches only the package registries), so its import rules are checked
as its source states them (``src/OMSimulatorLib/Model.cpp``, ``System.cpp``, ``SystemWC.cpp``): a top level of
only ``ssd:System``, ``ssd:Units``, ``ssd:Enumerations``, ``ssd:DefaultExperiment`` ("wrong xml schema
detected" otherwise), the system's first ``ssc:Annotation`` of type ``org.openmodelica`` with
``oms:Annotations/oms:SimulationInformation/oms:FixedStepMaster`` (else the system has no type: "[NewSystem]
internal error"), the experiment's start and stop time as ``ssd:DefaultExperiment`` attributes, the literal
prefixes (its XML reader, pugixml, matches prefixed names).
"""
from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from lxml import etree

from orchestrator.builtin import builtin_fmu

SCHEMAS = Path(__file__).parent / "ssp_schema"
SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
OMS = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"


@pytest.fixture(scope="module")
def schema():
    driver = f"""<xs:schema xmlns:xs="http://www.w3.org/2001/XMLSchema" targetNamespace="urn:ga-walker:ssp-driver">
      <xs:import namespace="{SSD}" schemaLocation="{(SCHEMAS / 'SystemStructureDescription.xsd').as_uri()}"/>
      <xs:import namespace="{SSV}" schemaLocation="{(SCHEMAS / 'SystemStructureParameterValues.xsd').as_uri()}"/>
    </xs:schema>"""
    parser = etree.XMLParser(no_network=True)
    return etree.XMLSchema(etree.fromstring(driver.encode(), parser, base_url=str(SCHEMAS) + "/"))


def _export(tmp_path, *args):
    builtin_fmu("plant", 4), builtin_fmu("controller", 4)
    out = tmp_path / "walker.ssp"
    p = subprocess.run([sys.executable, "-m", "orchestrator", "export-ssp", *args, "--out", str(out)],
                       capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    with zipfile.ZipFile(out) as zf:
        return out, zf.read("SystemStructure.ssd")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    return _export(tmp_path_factory.mktemp("ssp"), "--step", "5e-4", "--stop", "0.25")


def test_the_exported_ssd_is_valid_ssp_1_0(schema, exported):
    _, xml = exported
    doc = etree.fromstring(xml)
    assert schema.validate(doc), schema.error_log
    ps = doc.findall(f".//{{{SSV}}}ParameterSet")
    assert len(ps) == 2 and all(p.get("version") == "1.0" for p in ps)


def test_the_validation_catches_a_broken_ssd(schema, exported):
    """Negative controls: the schemas are really applied (a missing required attribute, a second element in a
    tool annotation, a misplaced element, a bad ssv value are refused)."""
    _, xml = exported

    def broken(edit):
        doc = etree.fromstring(xml)
        edit(doc)
        return schema.validate(doc)

    assert not broken(lambda d: d.find(f".//{{{SSD}}}Component").attrib.pop("source"))
    assert not broken(lambda d: d.find(f".//{{{SSC}}}Annotation").append(etree.Element(f"{{{OMS}}}Extra")))
    assert not broken(lambda d: d.append(etree.Element(f"{{{SSD}}}Elements")))
    assert not broken(lambda d: d.find(f".//{{{SSV}}}Real").set("value", "fast"))


def test_the_archive_follows_omsimulators_import_rules(exported):
    _, xml = exported
    text = xml.decode()
    doc = etree.fromstring(xml)
    top = [etree.QName(c).localname for c in doc]
    assert set(top) <= {"System", "Units", "Enumerations", "DefaultExperiment"} and top[0] == "System"
    system = doc.find(f"{{{SSD}}}System")
    first = system.find(f"{{{SSD}}}Annotations/{{{SSC}}}Annotation")
    assert first.get("type") == "org.openmodelica"
    master = first.find(f"{{{OMS}}}Annotations/{{{OMS}}}SimulationInformation/{{{OMS}}}FixedStepMaster")
    assert master.get("description") == "oms-ma" and float(master.get("stepSize")) == 5e-4
    exp = doc.find(f"{{{SSD}}}DefaultExperiment")
    assert (float(exp.get("startTime")), float(exp.get("stopTime"))) == (0.0, 0.25)
    # the literal prefixes OMSimulator's and libcosim's readers match
    for tag in ("<ssd:System ", "<ssc:Annotation type=\"org.openmodelica\">", "<oms:Annotations>",
                "<oms:FixedStepMaster ", "<osp:FixedStepAlgorithm baseStepSize=\"0.0005\""):
        assert tag in text, tag
    assert all(c.get("type") == "application/x-fmu-sharedlibrary" for c in system.iter(f"{{{SSD}}}Component"))


def test_run_reads_it_back_and_reads_the_older_layout(exported, tmp_path):
    """`run` reads the archive to the configuration it was written from; an archive of the earlier layout (our
    annotation at the top level) is read alike."""
    from orchestrator.config import load_config
    path, xml = exported
    a = load_config(path)
    assert a.simulation.step_size == 5e-4 and a.simulation.stop_time == 0.25
    assert a.initialization.reference == "controller" and a.initialization.plant == "plant"
    assert [(g.variable, g.min) for g in a.guards] == [("plant.y[2]", 0.0)]
    doc = etree.fromstring(xml)
    system = doc.find(f"{{{SSD}}}System")
    ours = [x for x in system.find(f"{{{SSD}}}Annotations") if x.get("type") == "org.ga-walker.orchestrator"][0]
    ours.getparent().remove(ours)
    top = etree.SubElement(doc, f"{{{SSD}}}Annotations")
    top.append(ours)
    old = tmp_path / "old.ssp"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(old, "w") as dst:
        for name in src.namelist():
            dst.writestr(name, etree.tostring(doc) if name == "SystemStructure.ssd" else src.read(name))
    b = load_config(old)
    key = lambda c: json.dumps([c.simulation.step_size, c.simulation.stop_time, c.simulation.ordering,
                                c.initialization.reference, dict(c.initialization.perturbation),
                                sorted(c.components)], sort_keys=True)
    assert key(a) == key(b)
