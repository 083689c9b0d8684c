"""Every numba kernel of the trackers releases the interpreter lock (the GUI's processing thread runs them)."""

import importlib
import pkgutil

import numba.core.registry

import evsort.plugins.tracking as tracking


def _kernels():
    for info in pkgutil.iter_modules(tracking.__path__):
        mod = importlib.import_module(f"{tracking.__name__}.{info.name}")
        for name, obj in vars(mod).items():
            if isinstance(obj, numba.core.registry.CPUDispatcher) and obj.__module__ == mod.__name__:
                yield f"{mod.__name__}.{name}", obj


def test_every_tracker_kernel_is_compiled_without_the_gil():
    kernels = dict(_kernels())
    # the packet kernel, detection, the split and the sample kernels are all found
    assert {"evsort.plugins.tracking._table.track_packet", "evsort.plugins.tracking._density.detect"} <= set(kernels)
    assert "evsort.plugins.tracking._split.partition_touching" in kernels
    holding = [name for name, k in kernels.items() if not k.targetoptions.get("nogil")]
    assert holding == []
