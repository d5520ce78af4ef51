"""EEPROM kept across bench restarts, as a real servo keeps it across power cycles.

The state file is JSON: ``{"version": 1, "devices": {slot: {"model": ..., "eeprom":
hex}}}``, keyed by each device's slot (its ID in the bus spec, so a device whose ID the
firmware changed is still found). It is rewritten atomically on every EEPROM change:
write a temporary file in the same directory, fsync it, rename it over the old one,
fsync the directory. A missing file means factory-fresh devices.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

from .errors import MerbenchError

if TYPE_CHECKING:
    from .devices.base import Device

VERSION = 1


class EepromStore:
    """The state file of one bus.

    Args:
        path: the JSON state file (created on the first save).
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._devices: list[Device] = []
        self.saves = 0

    def load(self) -> dict[str, dict]:
        """The stored entries by slot ({} if there is no file yet)."""
        try:
            data = json.loads(self.path.read_text())
        except FileNotFoundError:
            return {}
        except (OSError, ValueError) as e:
            raise MerbenchError(f"{self.path}: cannot read the EEPROM state file: {e}") from None
        if not isinstance(data, dict) or data.get("version") != VERSION or not isinstance(data.get("devices"), dict):
            raise MerbenchError(f"{self.path}: not a merbench EEPROM state file (version {VERSION})")
        return data["devices"]

    def attach(self, devices: list["Device"]) -> None:
        """Restore each device's stored EEPROM (same slot and model) and save on change."""
        stored = self.load()
        self._devices = list(devices)
        for dev in devices:
            entry = stored.get(dev.slot)
            if entry and entry.get("model") == dev.model:
                try:
                    image = bytes.fromhex(entry["eeprom"])
                except (KeyError, TypeError, ValueError):
                    raise MerbenchError(f"{self.path}: device {dev.slot}: bad EEPROM image") from None
                dev.load_eeprom_image(image)
            dev.on_eeprom_change = lambda _dev: self.save()

    def save(self) -> None:
        """Write every attached device's EEPROM atomically."""
        data = {"version": VERSION, "devices": {
            d.slot: {"model": d.model, "eeprom": d.eeprom_image().hex()} for d in self._devices}}
        write_atomic(self.path, json.dumps(data, indent=1, sort_keys=True).encode())
        self.saves += 1


def write_atomic(path: Path, payload: bytes, sync: bool = True) -> None:
    """Replace ``path`` with ``payload`` so a crash leaves the old or the new file.

    The file gets the mode that ``open()`` would give it (0666 less the umask), not
    the temporary file's private 0600. ``sync=False`` skips the two fsyncs: readers and
    a killed process still see the old or the new file whole (the rename is atomic and
    the kernel keeps the bytes); only a crash of the machine may lose the new one.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            f.write(payload)
            f.flush()
            if sync:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    if not sync:
        return
    dfd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


def _umask() -> int:
    """The process's umask, read without changing it where Linux allows."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask
