"""The plain C libraries the install builds (setup.py): where each one is."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

from .errors import MerbenchError


def built_library(module: str, what: str) -> Path:
    """The file of the extension ``module`` (e.g. ``firmware_bridge.librelay``).

    Raises:
        MerbenchError: naming ``what`` when the install did not build it.
    """
    spec = importlib.util.find_spec(module)
    if spec is None or not spec.origin or not os.path.exists(spec.origin):
        raise MerbenchError(f"{what} is not built (reinstall merbench: pip install -e . "
                            "builds it with the system C compiler)")
    return Path(spec.origin)
