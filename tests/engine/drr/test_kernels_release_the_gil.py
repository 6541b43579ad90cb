"""Every compiled kernel the engine calls from Python releases the GIL (``nogil=True``).

A kernel that holds it freezes every other Python thread for its whole run — the GUI
thread first (a layout for a new view axis or the first shot's volume copy: tens to
hundreds of ms of frozen console). Functions only ever inlined into other kernels
(``inline="always"``) are not entered from Python and are left out."""

import importlib

import numba
import pytest

MODULES = ("engine.drr.layout", "engine.drr.cpu_kernel", "engine.drr.reference", "engine.assessment.kernels")


def kernels(module):
    mod = importlib.import_module(module)
    for name in dir(mod):
        f = getattr(mod, name)
        if isinstance(f, numba.core.registry.CPUDispatcher) and f.__module__ == module:
            yield name, f


@pytest.mark.parametrize("module", MODULES)
def test_every_kernel_entered_from_python_releases_the_gil(module):
    entered = [(n, f) for n, f in kernels(module) if f.targetoptions.get("inline") != "always"]
    assert entered, f"no kernels found in {module}"
    holding = [n for n, f in entered if not f.targetoptions.get("nogil")]
    assert holding == [], f"{module}: {holding} hold the GIL"
