"""Scripted faults: the fault script (``spec``) and its timeline on a run (``timeline``);
what they do on the wire is ``firmware_bridge.bus_faults``."""

from .spec import FAULT_KINDS, Fault, FaultScript, check_against, load_faults, parse_faults
from .timeline import FaultTimeline

__all__ = ["FAULT_KINDS", "Fault", "FaultScript", "FaultTimeline", "check_against",
           "load_faults", "parse_faults"]
