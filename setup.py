"""Builds the plain C shared libraries on ``pip install`` (the virtual-time shim,
preloaded into firmware; the tap's relay, loaded with ctypes); everything else is in
pyproject.toml."""

from setuptools import Extension, setup

setup(ext_modules=[
    Extension(
        "firmware_bridge.vtime.libvtime",
        sources=["firmware_bridge/vtime/shim.c"],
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
