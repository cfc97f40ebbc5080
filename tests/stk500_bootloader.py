"""An emulated Arduino bootloader for `todo rig firmware --flash`: the STK500 v1 subset
that optiboot speaks and ``avrdude -c arduino`` uses, on a pseudo-terminal.

It answers avrdude's sync, parameter, device, signature (the ATmega328P's), address,
page write and page read requests, keeping the pages in a 32 KB flash image; on
"leave programming mode" it boots the image: the simavr harness runs what avrdude
wrote (:class:`~thermal_odometry_cli.sim.avr_servo.FirmwareServo` with the image as
its HEX), behind the same port link, so the host's ``HELLO`` after the upload is
answered by the uploaded program itself.

Debian's ``optiboot_atmega328.hex`` cannot serve: it is 544 bytes, more than the
512-byte boot section, and crashes in simavr (docs/hardware.md).
"""

from __future__ import annotations

import os
import pty
import threading
import tty
from pathlib import Path

from thermal_odometry_cli.sim.avr_servo import FirmwareServo

INSYNC, OK, EOP = 0x14, 0x10, 0x20
SIGNATURE = bytes([0x1E, 0x95, 0x0F])  # ATmega328P
FLASH = 32768


def to_ihex(image: bytes) -> str:
    """``image`` (from address 0, trailing 0xFF dropped) as Intel HEX."""
    end = len(image.rstrip(b"\xff"))
    lines = []
    for at in range(0, end, 16):
        chunk = image[at : min(at + 16, end)]
        rec = bytes([len(chunk), at >> 8, at & 0xFF, 0]) + chunk
        lines.append(":" + (rec + bytes([-sum(rec) & 0xFF])).hex().upper())
    return "\n".join([*lines, ":00000001FF"]) + "\n"


class EmulatedBootloader:
    """The board as avrdude finds it after a reset: the bootloader on ``link``."""

    def __init__(self, link: Path, harness: Path, work: Path) -> None:
        self.link, self.harness, self.work = link, harness, work
        self.flash = bytearray(b"\xff" * FLASH)
        self.written: set[int] = set()
        self.booted: FirmwareServo | None = None
        self._master, slave = pty.openpty()
        tty.setraw(slave)
        self._slave = slave
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(os.ttyname(slave))
        self._stop = False
        self._thread = threading.Thread(target=self._serve, daemon=True)

    def __enter__(self) -> EmulatedBootloader:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop = True
        os.close(self._master)
        os.close(self._slave)
        if self.booted is not None:
            self.booted.stop()

    def _read(self, n: int) -> bytes:
        out = b""
        while len(out) < n:
            chunk = os.read(self._master, n - len(out))
            if not chunk:
                raise EOFError
            out += chunk
        return out

    def _serve(self) -> None:
        address = 0
        try:
            while not self._stop:
                cmd = self._read(1)[0]
                if cmd == 0x30:  # get sync
                    args = b""
                elif cmd == 0x41:  # get parameter
                    args = self._read(1)
                elif cmd == 0x42:  # set device
                    args = self._read(20)
                elif cmd == 0x45:  # set device, extended
                    args = self._read(5)
                elif cmd == 0x55:  # load address (words)
                    args = self._read(2)
                    address = (args[0] | args[1] << 8) * 2
                elif cmd == 0x56:  # universal SPI command
                    args = self._read(4)
                elif cmd in (0x64, 0x74):  # program / read a page
                    head = self._read(3)
                    size = head[0] << 8 | head[1]
                    args = head + (self._read(size) if cmd == 0x64 else b"")
                elif cmd in (0x50, 0x51, 0x75):  # enter / leave programming, signature
                    args = b""
                else:
                    continue  # noise before the first sync: the real one ignores it too
                if self._read(1)[0] != EOP:
                    continue
                reply = b""
                if cmd == 0x41:
                    reply = bytes([{0x81: 4, 0x82: 4}.get(args[0], 3)])
                elif cmd == 0x56:
                    reply = b"\x00"
                elif cmd == 0x75:
                    reply = SIGNATURE
                elif cmd == 0x64 and head[2] == ord("F"):
                    self.flash[address : address + size] = args[3:]
                    self.written.update(range(address, address + size))
                elif cmd == 0x74:
                    reply = bytes(self.flash[address : address + size])
                elif cmd == 0x51:
                    self._boot()
                os.write(self._master, bytes([INSYNC]) + reply + bytes([OK]))
        except (EOFError, OSError):
            return

    def _boot(self) -> None:
        """Run the uploaded program behind the same link (a watchdog reset into it)."""
        image = self.work / "uploaded.hex"
        image.write_text(to_ihex(bytes(self.flash)))
        self.booted = FirmwareServo(
            None, self.link, speedup=1.0, harness=self.harness, hex_image=image
        ).start()
