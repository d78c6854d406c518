"""A co-simulation system as an SSP 1.0 system structure description (``.ssd``).

The subset of SSP 1.0 read and written here is what a fixed-step system of FMUs
needs, so that other SSP tools (libcosim, for one) open the same file:

* ``ssd:System`` with ``ssd:Elements`` of ``ssd:Component`` (``name``, ``source``: the
  FMU path relative to the ``.ssd`` file, ``type="application/x-fmu-sharedlibrary"``);
* per component ``ssd:Connectors`` (``kind`` input, output or parameter) and inline
  parameter values, ``ssd:ParameterBindings`` / ``ssv:ParameterSet`` with
  ``ssv:Real`` and ``ssv:Integer`` values;
* ``ssd:Connections`` of ``ssd:Connection`` (``startElement``, ``startConnector``,
  ``endElement``, ``endConnector``);
* an optional ``ssd:DefaultExperiment`` (``startTime``, ``stopTime``, s).

Errors name the file, the element and what was expected.
"""

from __future__ import annotations

import dataclasses
import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from .errors import ConfigError

SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
FMU_TYPE = "application/x-fmu-sharedlibrary"


@dataclass(frozen=True)
class Connection:
    """An output of one component driving an input of another (names as in the FMUs)."""

    source: str
    output: str
    target: str
    input: str


@dataclass(frozen=True)
class Component:
    """One FMU of the system.

    Attributes
    ----------
    name : str
        Instance name, unique in the system.
    source : pathlib.Path
        The FMU file (absolute, resolved from the ``.ssd``'s folder).
    parameters : dict of str to float or int
        Start values to set, by FMU variable name (int for Integer variables).
    """

    name: str
    source: Path
    parameters: dict[str, float | int] = field(default_factory=dict)


@dataclass(frozen=True)
class SystemStructure:
    """Components and connections of a system, and the file they came from.

    Attributes
    ----------
    name : str
        System name.
    components : tuple of Component
    connections : tuple of Connection
        ``Connection(source, output, target, input)``: an output driving an input.
    path : pathlib.Path or None
        The ``.ssd`` file read, for error messages.
    start_time, stop_time : float or None
        The ``DefaultExperiment`` (s), if given.
    """

    name: str
    components: tuple[Component, ...]
    connections: tuple[Connection, ...]
    path: Path | None = None
    start_time: float | None = None
    stop_time: float | None = None

    def component(self, name: str) -> Component:
        """The component called ``name``; ConfigError naming the file if there is none."""
        for c in self.components:
            if c.name == name:
                return c
        raise ConfigError(f"{self.path or self.name}: no component named {name!r} "
                         f"(components: {', '.join(c.name for c in self.components)})")


def _tag(namespace: str, name: str) -> str:
    return f"{{{namespace}}}{name}"


def _required(element: ET.Element, attribute: str, where: str) -> str:
    value = element.get(attribute)
    if not value:
        raise ConfigError(f"{where}: attribute {attribute!r} is missing")
    return value


def _number(text: str, where: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"{where}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ConfigError(f"{where}: {text!r}: expected a finite number")
    return value


def read_ssd(path: Path) -> SystemStructure:
    """Read an ``.ssd`` file (the subset of the module docstring)."""
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except OSError as error:
        raise ConfigError(f"{path}: cannot be read ({error.strerror or error})") from None
    except ET.ParseError as error:
        raise ConfigError(f"{path}: not well-formed XML ({error})") from None
    if root.tag != _tag(SSD, "SystemStructureDescription"):
        raise ConfigError(f"{path}: root element {root.tag!r}: expected ssd:SystemStructureDescription (SSP 1.0)")
    system = root.find(_tag(SSD, "System"))
    if system is None:
        raise ConfigError(f"{path}: no ssd:System element")
    components = []
    for element in system.iterfind(f"{_tag(SSD, 'Elements')}/{_tag(SSD, 'Component')}"):
        name = _required(element, "name", f"{path}: a Component")
        where = f"{path}: Component {name!r}"
        source = (path.parent / _required(element, "source", where)).resolve()
        parameters: dict[str, float | int] = {}
        for parameter in element.iterfind(f".//{_tag(SSV, 'Parameter')}"):
            pname = _required(parameter, "name", f"{where}: a Parameter")
            value = next(iter(parameter), None)
            if value is None or value.tag not in (_tag(SSV, "Real"), _tag(SSV, "Integer")):
                raise ConfigError(f"{where}: Parameter {pname!r}: expected an ssv:Real or ssv:Integer value")
            number = _number(_required(value, "value", f"{where}: Parameter {pname!r}"), f"{where}: Parameter {pname!r}")
            if value.tag == _tag(SSV, "Integer"):
                if number != int(number):
                    raise ConfigError(f"{where}: Parameter {pname!r}: {number!r} is not an integer")
                number = int(number)
            parameters[pname] = number
        components.append(Component(name, source, parameters))
    names = [c.name for c in components]
    if len(set(names)) != len(names):
        raise ConfigError(f"{path}: component names repeat: {sorted(n for n in set(names) if names.count(n) > 1)}")
    connections = []
    for element in system.iterfind(f"{_tag(SSD, 'Connections')}/{_tag(SSD, 'Connection')}"):
        where = f"{path}: a Connection"
        connections.append(Connection(*(_required(element, a, where) for a in
                                        ("startElement", "startConnector", "endElement", "endConnector"))))
    experiment = root.find(_tag(SSD, "DefaultExperiment"))
    times = [None, None]
    if experiment is not None:
        for k, attribute in enumerate(("startTime", "stopTime")):
            if experiment.get(attribute) is not None:
                times[k] = _number(experiment.get(attribute), f"{path}: DefaultExperiment {attribute}")
    return SystemStructure(root.get("name") or system.get("name") or path.stem, tuple(components),
                           tuple(connections), path, times[0], times[1])


def rerooted(system: SystemStructure, fmu_dir: Path) -> SystemStructure:
    """The same system with every component's FMU taken from ``fmu_dir`` (by file name)."""
    return dataclasses.replace(system, components=tuple(
        dataclasses.replace(c, source=(Path(fmu_dir) / c.source.name).resolve()) for c in system.components))


def write_ssd(system: SystemStructure, path: Path, kinds: dict[tuple[str, str], str] | None = None,
              absolute_sources: bool = False) -> None:
    """Write ``system`` as an ``.ssd`` file; FMU sources relative to the file's folder, or absolute.

    ``kinds`` gives the connector kind ("input", "output") of connected variables by
    (component, variable); without it the kind follows the connections.
    """
    path = Path(path)
    ET.register_namespace("ssd", SSD)
    ET.register_namespace("ssc", SSC)
    ET.register_namespace("ssv", SSV)
    root = ET.Element(_tag(SSD, "SystemStructureDescription"), {"version": "1.0", "name": system.name})
    element = ET.SubElement(root, _tag(SSD, "System"), {"name": system.name})
    elements = ET.SubElement(element, _tag(SSD, "Elements"))
    for component in system.components:
        source = component.source.resolve() if absolute_sources else Path(_relative(component.source, path.parent))
        node = ET.SubElement(elements, _tag(SSD, "Component"),
                             {"name": component.name, "type": FMU_TYPE, "source": source.as_posix()})
        connectors = ET.SubElement(node, _tag(SSD, "Connectors"))
        for c in system.connections:
            for owner, variable, kind in ((c.source, c.output, "output"), (c.target, c.input, "input")):
                if owner == component.name:
                    kind = (kinds or {}).get((owner, variable), kind)
                    ET.SubElement(ET.SubElement(connectors, _tag(SSD, "Connector"), {"name": variable, "kind": kind}),
                                  _tag(SSC, "Real"))
        if component.parameters:
            for name, value in component.parameters.items():
                connector = ET.SubElement(connectors, _tag(SSD, "Connector"), {"name": name, "kind": "parameter"})
                ET.SubElement(connector, _tag(SSC, "Integer" if isinstance(value, int) else "Real"))
            bindings = ET.SubElement(node, _tag(SSD, "ParameterBindings"))
            values = ET.SubElement(ET.SubElement(bindings, _tag(SSD, "ParameterBinding")),
                                   _tag(SSD, "ParameterValues"))
            parameter_set = ET.SubElement(values, _tag(SSV, "ParameterSet"),
                                          {"version": "1.0", "name": f"{component.name}_parameters"})
            parameters = ET.SubElement(parameter_set, _tag(SSV, "Parameters"))
            for name, value in component.parameters.items():
                parameter = ET.SubElement(parameters, _tag(SSV, "Parameter"), {"name": name})
                kind = "Integer" if isinstance(value, int) else "Real"
                ET.SubElement(parameter, _tag(SSV, kind), {"value": str(value) if kind == "Integer" else repr(value)})
    connections = ET.SubElement(element, _tag(SSD, "Connections"))
    for c in system.connections:
        ET.SubElement(connections, _tag(SSD, "Connection"), {"startElement": c.source, "startConnector": c.output,
                                                             "endElement": c.target, "endConnector": c.input})
    if system.start_time is not None or system.stop_time is not None:
        attributes = {}
        if system.start_time is not None:
            attributes["startTime"] = repr(system.start_time)
        if system.stop_time is not None:
            attributes["stopTime"] = repr(system.stop_time)
        ET.SubElement(root, _tag(SSD, "DefaultExperiment"), attributes)
    ET.indent(root)
    path.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(root).write(path, encoding="UTF-8", xml_declaration=True)


def _relative(target: Path, folder: Path) -> str:
    return os.path.relpath(Path(target).resolve(), Path(folder).resolve())
