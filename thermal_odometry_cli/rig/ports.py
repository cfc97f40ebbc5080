"""Finding the rig's serial ports and saying what each looks like."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from thermal_odometry_cli.errors import ThermalOdometryError


@dataclass(frozen=True)
class PortInfo:
    """One serial port and what answered on it."""

    device: str
    description: str
    kind: str  # "camera", "servo" or "unknown"
    detail: str

    def to_dict(self) -> dict[str, str]:
        """The port as ``todo rig ports --json`` prints it."""
        return asdict(self)


def probe(device: str, timeout: float = 1.0) -> tuple[str, str]:
    """What answers on ``device``: ("camera", baud), ("servo", firmware) or ("unknown", why)."""
    from thermal_odometry_cli.rig.camera import detect_baud
    from thermal_odometry_cli.rig.servo import ServoController

    try:
        with ServoController(device, timeout=timeout) as s:
            assert s.info is not None
            return "servo", f"todo servo controller, firmware {s.info.firmware}"
    except ThermalOdometryError:
        pass
    try:
        return "camera", f"GY-MCU90640 at {detect_baud(device, timeout)} baud"
    except ThermalOdometryError as e:
        return "unknown", str(e).split(":")[0]


def list_ports(extra: list[str] | None = None, probe_ports: bool = True) -> list[PortInfo]:
    """The system's serial ports (plus ``extra`` paths), each probed unless told not to."""
    from serial.tools import list_ports as lp

    found = [(p.device, p.description or "") for p in lp.comports()]
    found += [(d, "given") for d in extra or []]
    out = []
    for device, desc in found:
        kind, detail = probe(device) if probe_ports else ("unknown", "not probed")
        out.append(PortInfo(device, desc, kind, detail))
    return out


def find_rig(camera: str | None, servo: str | None) -> tuple[str, str]:
    """The camera's and the servo controller's ports: as given, or the one port that
    answers like each.

    Raises:
        ThermalOdometryError: none or several ports answer like a device (it lists them).
    """
    if camera and servo:
        return camera, servo
    ports = list_ports()
    found = {}
    for kind, given in (("camera", camera), ("servo", servo)):
        if given:
            found[kind] = given
            continue
        matches = [p.device for p in ports if p.kind == kind]
        if len(matches) != 1:
            listing = "; ".join(f"{p.device}: {p.kind} ({p.detail})" for p in ports) or "none"
            what = "no port" if not matches else f"{len(matches)} ports"
            raise ThermalOdometryError(
                f"{what} answered like the {kind}; pass --{kind} PORT. Ports: {listing}"
            )
        found[kind] = matches[0]
    return found["camera"], found["servo"]
