"""The AUTOSAR output format (`--autosar`): the routine as an AUTOSAR Classic software
component. OUT/autosar/ gets PREFIX_swc.arxml (AUTOSAR 4.3.0: the application component, its
port interfaces and data types and, for a --calibration build, a parameter component that
provides the calibration), PREFIX_platform_types.arxml (the platform types it refers to),
PREFIX_swc.c (the runnable, Rte_Read/Rte_Write/Rte_Prm around the routine) and a test RTE
(test_rte/: the Rte_PREFIX_swc.h an RTE generator would write, a double of the RTE behind it
and a self-test), so the wrapper builds and runs without an AUTOSAR tool chain. The ARXML is
loaded back in autosar-data's strict mode before OUT is written."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..errors import EcogearError

SCHEMA = "AUTOSAR_4_3_0"  # the schema the ARXML names and is checked against
# the component's own templates -> generated files (beside the routine's)
AUTOSAR_FILES = {"swc.arxml.j2": "autosar/{p}_swc.arxml",
                 "platform_types.arxml.j2": "autosar/{p}_platform_types.arxml",
                 "swc.c.j2": "autosar/{p}_swc.c",
                 "rte_test.h.j2": "autosar/test_rte/Rte_{p}_swc.h",
                 "rte_test.c.j2": "autosar/test_rte/{p}_rte_test.c",
                 "swc_test.c.j2": "autosar/test_rte/{p}_swc_test.c"}
# the eco-drive routine's runnable and self-test (its ports differ; the rest is shared)
ECODRIVE_AUTOSAR_FILES = {{"swc.c.j2": "swc_ecodrive.c.j2",
                           "swc_test.c.j2": "swc_ecodrive_test.c.j2"}.get(src, src): dst
                          for src, dst in AUTOSAR_FILES.items()}


def autosar_files(controller: str) -> dict[str, str]:
    return ECODRIVE_AUTOSAR_FILES if controller == "ecodrive" else AUTOSAR_FILES
ARXML = ("{p}_swc.arxml", "{p}_platform_types.arxml")
PLATFORM = "/AUTOSAR_Platform/ImplementationDataTypes"
# (name, bits, encoding, C declaration): the AUTOSAR platform types used
PLATFORM_TYPES = [("float32", 32, "IEEE754", "float"), ("sint32", 32, "2C", "signed int")]


@dataclass(frozen=True)
class Element:
    name: str
    type: str  # the implementation data type's path
    desc: str
    window: bool  # an array of N float32 (else one value of c_type)
    c_type: str = "sint32"  # the platform type of one value (float32 for arrays)


@dataclass(frozen=True)
class Port:
    name: str
    required: bool  # an R-port (read by the runnable), else a P-port (written)
    interface: str  # the interface's path
    elements: tuple[Element, ...]
    init: int = 0  # a P-port's initial value

    @property
    def interface_name(self) -> str:
        return self.interface.rsplit("/", 1)[1]


@dataclass(frozen=True)
class RteCall:
    """One Rte_ call of the runnable: Rte_Read/Rte_Write_PORT_ELEMENT, or Rte_Prm for the
    calibration."""
    port: str
    element: str
    read: bool
    window: bool  # an array of N float32 (else one c_type, or the calibration struct)
    kind: str  # Read, Write or Prm
    c_type: str = "sint32"

    @property
    def name(self) -> str:
        return f"Rte_{self.kind}_{self.port}_{self.element}"


def _ports(eco: bool, p: str, n: int, ifs: str, window: str) -> list[Port]:
    """The gear-only routines': the preview window and the gear in, the gear and the status
    out. The eco-drive routine's: the map's horizon, the speed now, the driver's set speed
    and time weight and the gear in; the gear, the target speed and the status out."""
    float32, sint32 = f"{PLATFORM}/float32", f"{PLATFORM}/sint32"
    gear = (Element("gear", sint32, "a gear, 0-based", False),)
    gears = [Port("CurrentGear", True, f"{ifs}/{p}_GearIf", gear),
             Port("NextGear", False, f"{ifs}/{p}_GearIf", gear)]
    if not eco:
        preview = (Element("speed_mps", window,
                           f"speed at the start of each step, m/s ({n} steps)", True),
                   Element("accel_mps2", window, "acceleration over each step, m/s2", True),
                   Element("grade", window, "road grade of each step, rise over run (from the "
                           "map; 0 on a flat road)", True))
        return [Port("Preview", True, f"{ifs}/{p}_PreviewIf", preview), *gears,
                Port("Status", False, f"{ifs}/{p}_StatusIf", (Element(
                    "status", sint32, "the call's status: 0 OK, 1 HELD, 2 SHIELDED, -1 ERR_ARG",
                    False),), init=1)]
    horizon = (Element("grade", window, "road grade of each step ahead, rise over run", True,
                       "float32"),
               Element("limit_mps", window, "speed limit at the end of each step ahead, m/s (0 "
                       "at a stop)", True, "float32"))
    driver = (Element("set_speed_mps", float32, "the driver's set speed, m/s", False,
                      "float32"),
              Element("time_weight_w", float32, "what a second of trip time is worth, W (the "
                      "eco/time trade-off)", False, "float32"))
    speed = (Element("speed", float32, "a speed, m/s", False, "float32"),)
    return [Port("Horizon", True, f"{ifs}/{p}_HorizonIf", horizon),
            Port("SpeedNow", True, f"{ifs}/{p}_SpeedIf", speed),
            Port("Driver", True, f"{ifs}/{p}_DriverIf", driver), gears[0], gears[1],
            Port("TargetSpeed", False, f"{ifs}/{p}_SpeedIf", speed),
            Port("Status", False, f"{ifs}/{p}_StatusIf", (Element(
                "status", sint32, "the call's status: 0 OK, 1 HELD, 2 SHIELDED, 3 STANDBY, "
                "-1 ERR_ARG, -2 ERR_INTEGRITY", False),), init=1)]


def autosar_context(ctx: dict) -> dict:
    """The component's names, ports and calls, for the ARXML, the runnable and the test RTE."""
    eco = ctx["controller"] == "ecodrive"
    if ctx["measured"]:
        raise EcogearError(
            f"--autosar: the model was trained for the {ctx['preview']['model']} preview, which "
            "the routine predicts from measured signals; the component takes a preview "
            "window (train for the perfect or planner preview)")
    if ctx["controller"] == "dp" and ctx["dwell"] > 1:
        raise EcogearError(
            f"--autosar: the DP's minimum dwell ({ctx['dwell']} steps) needs the held steps, "
            "which the component does not carry between calls yet (problem.min_dwell_s = 0, "
            "or the network)")
    p = ctx["prefix"]
    pkg = f"/{p}"
    types, ifs = f"{pkg}/ImplementationDataTypes", f"{pkg}/PortInterfaces"
    window, sint32 = f"{types}/{p}_Window", f"{PLATFORM}/sint32"
    ports = _ports(eco, p, ctx["N"], ifs, window)
    # one port per interface but the gear's, which CurrentGear and NextGear share
    interfaces = list({port.interface: port for port in ports}.values())
    calls = [RteCall(port.name, e.name, port.required, e.window,
                     "Read" if port.required else "Write", e.c_type)
             for port in ports for e in port.elements]
    if ctx["calibration"]:
        calls.append(RteCall("Calibration", "cal", True, False, "Prm"))
    swc = f"{p}_swc"
    swc_path = f"{pkg}/SwComponentTypes/{swc}"
    sources = [f"{p}_swc.c", f"{p}_controller.c"]
    if ctx["controller"] != "dp":
        sources.append(f"{p}_weights.c")
    what = {"dp": "the exact MPC of the gear choice, solved by dynamic programming",
            "ecodrive": "a neural network trained on the eco-drive MPC (the speed within a "
                        "band and the gear together, from the map's horizon)"}.get(
        ctx["controller"], "a neural network trained on the MPC of the gear choice")
    return {
        "pkg": p, "types_pkg": types, "ifs_pkg": ifs, "window_type": f"{p}_Window",
        "float32": f"{PLATFORM}/float32", "sint32": sint32, "swc": swc, "swc_path": swc_path,
        "swc_cal": f"{p}_cal_params", "behavior": f"{swc_path}/Behavior",
        "runnable": f"{p}_swc_Run", "cal_type": f"{p}_CalType", "cal_if": f"{p}_CalIf",
        "ports": ports, "interfaces": interfaces,
        "rte_calls": calls, "sources": sources, "what": what[0].upper() + what[1:],
        "platform_types": [{"name": a, "bits": b, "encoding": c, "native": d}
                           for a, b, c, d in PLATFORM_TYPES],
        # the eco-drive runnable runs when the map's horizon arrives (every step of road),
        # the gear-only ones on a timing event
        "trigger": ({"port": "Horizon", "interface": f"{ifs}/{p}_HorizonIf",
                     "element": "grade"} if eco else None),
    }


def _out_of_order(model) -> str | None:
    """The first element whose children break its schema sequence (strict loading checks
    names, values and multiplicity, not the order), as "PATH: CHILD after SIBLING", a
    sibling the schema puts after it."""
    import autosar_data

    for _depth, e in model.elements_dfs:
        t = e.element_type
        if t.content_mode != autosar_data.ContentMode.Sequence:
            continue
        rank = {s.element_name: i for i, s in enumerate(t.sub_elements_spec)}
        last, last_name = -1, ""
        for child in e.sub_elements:
            r = rank.get(child.element_name, -1)
            if r < last:
                return f"{e.xml_path}: {child.element_name} after {last_name}"
            last, last_name = r, child.element_name
    return None


def check_arxml(out: Path, prefix: str) -> None:
    """The generated ARXML loaded in autosar-data's strict mode (against SCHEMA), every
    element in its schema order and every reference resolved; else the file and the first
    problem in one line."""
    import autosar_data

    want = getattr(autosar_data.AutosarVersion, SCHEMA)
    for name in ARXML:
        model = autosar_data.AutosarModel()
        path = out / "autosar" / name.format(p=prefix)
        try:
            f, warnings = model.load_file(str(path), strict=True)
        except autosar_data.AutosarDataError as e:
            raise EcogearError(f"{path}: not valid AUTOSAR: {e}") from None
        if warnings:
            raise EcogearError(f"{path}: {warnings[0]}")
        if f.version != want:
            raise EcogearError(f"{path}: schema {f.version}, expected {SCHEMA}")
        if (where := _out_of_order(model)) is not None:
            raise EcogearError(f"{path}: out of the schema's order: {where}")
    model = autosar_data.AutosarModel()
    for name in ARXML:
        model.load_file(str(out / "autosar" / name.format(p=prefix)), strict=True)
    if broken := model.check_references():
        raise EcogearError(f"{out / 'autosar'}: a reference that resolves to nothing: "
                           f"{broken[0].character_data}")
