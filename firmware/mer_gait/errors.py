"""Errors the user can cause. ``__main__`` prints each as one line and exits with its code."""

from __future__ import annotations


class FirmwareError(Exception):
    """Base of the firmware's user-facing errors; ``exit_code`` is the process exit code."""

    exit_code = 1


class ConfigError(FirmwareError):
    """The config file or a command-line override is invalid (names the field)."""

    exit_code = 2


class PortError(FirmwareError):
    """The serial port cannot be opened or set to the baud."""

    exit_code = 3


class MissingServoError(FirmwareError):
    """An expected device did not answer its ping."""

    exit_code = 4


class WrongModelError(FirmwareError):
    """A device answered its ping with another Model Number than the config expects."""

    exit_code = 4


class BusError(FirmwareError):
    """Communication failed during set-up, or for too long while running."""

    exit_code = 5


class ServoFaultError(FirmwareError):
    """A servo died or latched a hardware error, and the config says stop (torque off)."""

    exit_code = 6
