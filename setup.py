"""Builds the plain C shared libraries on ``pip install`` (the virtual-time shim,
preloaded into firmware; the tap's relay, loaded with ctypes); everything else is in
pyproject.toml."""

import hashlib
from pathlib import Path

from setuptools import Extension, setup

SHIM = "firmware_bridge/vtime/shim.c"
# the shim's source hash, compiled in: an editable install whose shim.c has moved on
# since (a git pull) is told to rebuild instead of failing on a missing symbol
SHA = hashlib.sha256((Path(__file__).parent / SHIM).read_bytes()).hexdigest()

setup(ext_modules=[
    Extension(
        "firmware_bridge.vtime.libvtime",
        sources=[SHIM],
        define_macros=[("MC_SOURCE_SHA", f'"{SHA}"')],
        extra_compile_args=["-O2", "-std=gnu11", "-fvisibility=default"],
        libraries=["dl", "pthread"],
        py_limited_api=False,
    ),
    Extension(
        "firmware_bridge.librelay",
        sources=["firmware_bridge/relay.c"],
        extra_compile_args=["-O2", "-std=gnu11", "-fvisibility=default"],
        libraries=["pthread"],
        py_limited_api=False,
    ),
])
