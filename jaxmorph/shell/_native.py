"""A compiled CPU kernel for the MITC3 residual and tangent (XLA FFI custom call).

The JAX element (`_element_prepared` over `lax.map` chunks) is the reference and stays the
path for GPUs, for MITC3+, for differentiation and wherever this kernel is unavailable. On CPU
`residual` and `residual_and_tangent` hand the per-element work, and the scatter of the element
tangents into the sparse values, to `_native_mitc3.cc`: the same arithmetic, one C++ loop over
elements with fixed-size stack arrays (XLA's batched small products spent most of their time
writing and re-reading per-element intermediates, and its scatter with traced indices ~4 µs per
element; `benchmarks/README.md`, "A compiled element kernel").
It is an XLA custom call, so it runs inside `jit`, `lax.while_loop` and `vmap` (batched
designs) with no host round-trip.

Material laws (`AbstractShellMaterial.native_law`): St. Venant–Kirchhoff (`"linear"`: its
prepared data is its constant tangent), the Neo-Hookean print law (`"neohookean"`) and the
print's stripe laminate (`"laminate"`, `verify.StripeLaminate`) run entirely in C++; any
other law (`"general"`) keeps its stress and tangent in JAX, evaluated at the strains, and the
kernel does the element's kinematics. Derivatives of the kernel's outputs
(`jax.jvp`, `jax.grad` through `residual_and_tangent`) are the JAX element's (a `custom_jvp`
in `_model.py`).

The library is built on first use by `jaxmorph.native` (the system C++ compiler, cached per
machine; `JAXMORPH_NATIVE=off` disables it; without a compiler one warning and the JAX element).
`native_status()` says which and why.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .. import native

_SOURCE = Path(__file__).with_name("_native_mitc3.cc")
_TARGETS = {"linear": "jaxmorph_mitc3_linear", "neohookean": "jaxmorph_mitc3_neohookean",
            "laminate": "jaxmorph_mitc3_laminate", "general": "jaxmorph_mitc3_general"}
_SYMBOLS = {"jaxmorph_mitc3_linear": "JaxmorphMitc3Linear",
            "jaxmorph_mitc3_neohookean": "JaxmorphMitc3NeoHookean",
            "jaxmorph_mitc3_laminate": "JaxmorphMitc3Laminate",
            "jaxmorph_mitc3_general": "JaxmorphMitc3General"}


def native_status() -> tuple[bool, str]:
    """`(available, reason)`: whether `residual_and_tangent` can use the compiled CPU kernel on
    this machine (the library path, or why not)."""
    return native.load(_SOURCE, _SYMBOLS)


def use_native(element: str) -> bool:
    """Whether the tangent of an `element` model runs through the compiled kernel now: MITC3,
    the CPU backend, the kernel available (a failed build warns once)."""
    return element == "mitc3" and native.use(
        _SOURCE, _SYMBOLS, "the compiled shell kernel (the JAX element is used: correct, slower)")


def element_residual_tangent(law, closed, De, x0, tri, Lam, w, A, B, m, p, scatter, nnz,
                             elements, steps=0, tangent=True):
    """Element residuals `(Mp, 3, 5)` and the assembled tangent values `(nnz,)` of MITC3 from
    prepared data, by the compiled kernel (no derivative rule: `shell.residual` and
    `residual_and_tangent` give it one).

    **Arguments** (leading axis `Mp` element rows, padded as `PreparedElements`): `law`
    `"linear"` (`A` = `Q_ref` `(Mp, 6, 6)`, `B` = the constant plane-stress matrices
    `(Mp, 6, 5, 5)`), `"neohookean"` (`A` = `Q_ref`, `B` = `(C10, D1, √k)` `(Mp, 3)`, `steps`
    local Newton steps), `"laminate"` (`A` = `Q_ref`, `B` = `StripeLaminate.native_data`
    `(Mp, 160)`) or `"general"` (`A` = stresses `(Mp, 6, 5)`, `B` = tangents
    `(Mp, 6, 5, 5)` at the current strains); `closed`: pressure as a volume potential; `De`
    `(Mp, 3, 5)` increments; `x0` `(Mp, 3, 3)` positions; `tri` `(Mp, 3, 3, 3)` triads; `Lam`
    `(Mp, 6, 5, 6, 6)`, `w` `(Mp, 6)` as in `PreparedElements`; `m` `(Mp, 3, 3)` nodal
    moments; `p` `(Mp,)` pressure (MPa); `scatter` `(elements, 15, 15)` int32 the pattern's
    positions of the mesh's elements (`SparsityPattern.scatter`), `nnz` the pattern's size;
    `elements` the mesh's element count `M ≤ Mp` (rows beyond it are padding: residual zero,
    not assembled); `tangent`: False for the residuals only (the values are then `(1,)`).
    """
    ok, reason = native_status()
    if not ok:
        raise RuntimeError(f"jaxmorph: the compiled shell kernel is unavailable: {reason}")
    f64 = jnp.float64
    n_values = int(nnz) if tangent else 1
    call = jax.ffi.ffi_call(_TARGETS[law], (jax.ShapeDtypeStruct(p.shape + (3, 5), f64),
                                            jax.ShapeDtypeStruct((n_values,), f64)),
                            vmap_method="broadcast_all")
    sc = jnp.asarray(scatter, jnp.int32) if tangent else jnp.zeros((1,), jnp.int32)
    return call(De, x0, tri, Lam, w, A, B, m, p, sc, closed=np.int64(bool(closed)),
                steps=np.int64(steps), rows=np.int64(p.shape[-1]), elements=np.int64(elements),
                tangent=np.int64(bool(tangent)))
