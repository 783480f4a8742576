"""jaxmorph: differentiable design of inflatable shape-morphing structures.

The pipeline of Tanaka et al. (Sci. Adv. 2023), one subpackage per stage, data flowing one way:

    materials -> mesh -> shell -> (linalg) -> tube -> design/optim -> turing -> verify
                                                              -> refine (beyond the paper)

Units throughout the package (see `jaxmorph.units`): length in mm, force in N, stress and
pressure in MPa (1 MPa = 1000 kPa), energy in N·mm = mJ.

Importing jaxmorph enables float64 in JAX: the Newton solves and the MMA subproblem fail in
float32.
"""

import jax

jax.config.update("jax_enable_x64", True)

from importlib.metadata import PackageNotFoundError, version as _version  # noqa: E402

try:
    __version__ = _version("jaxmorph")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+local"

from . import io, materials, mesh, testing, units  # noqa: E402

# The later stages import on first use (`jaxmorph.shell`, ...), keeping `import jaxmorph` light.
_LAZY = ("linalg", "newton", "shell", "sensitivity", "tube", "optim", "design", "turing", "verify",
         "refine", "sweep", "export", "pipeline", "native", "compilation_cache", "cli")


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["io", "materials", "mesh", "testing", "units", "__version__", *_LAZY]
