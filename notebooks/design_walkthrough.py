# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # A differentiable design walkthrough: the C-shape
#
# The first stage of the pipeline (Tanaka et al., Sci. Adv. 2023, seed S5): find the fibre
# orientation field of a closed composite tube (base clamped) so that, inflated, its centreline
# follows a C (a circular arc bending towards +x). The chain that is differentiated is
#
# design variables `x (N, 2)` (in-plane fibre vector per node) → orientation tensors
# `a = n ⊗ n` → rule-of-mixtures stiffness (Eq. S5) → nonlinear MITC3 shell equilibrium under
# pressure (Newton) → centroids of the cross-sections → `J = Σ |c_k − c_k^target|²`.
#
# The gradient `dJ/dx` comes from one adjoint solve with the converged tangent (implicit
# differentiation; Newton is never unrolled) and a closed-form `dC/da`. We check it against
# finite differences, then let MMA use it, then hand the design to the next stages.
#
# `python notebooks/design_walkthrough.py` runs a tiny tube (CI size, about a minute);
# `JAXMORPH_FULL=1 python notebooks/design_walkthrough.py` the `--quick` C-shape.
# Figures and the design directory go to `$JAXMORPH_OUT` (default: the current directory).

# %%
import os
from pathlib import Path

import jax.numpy as jnp
import matplotlib

matplotlib.use(os.environ.get("MPLBACKEND", "Agg"))
import matplotlib.pyplot as plt
import numpy as np

from jaxmorph import design
from jaxmorph.testing import check_gradient

FULL = os.environ.get("JAXMORPH_FULL", "0") == "1"
OUT = Path(os.environ.get("JAXMORPH_OUT", "."))
OUT.mkdir(parents=True, exist_ok=True)

# %% [markdown]
# ## 1. The problem as data
#
# A built-in case is a validated nested dict (the same sections as a TOML config); the tiny CI
# size overrides the geometry. `build()` makes the mesh, supports, node frames and objective.

# %%
over = {} if FULL else {"geometry": {"length": 24.0, "radius": 4.0, "n_circ": 6},
                        "load": {"pressure_kpa": 40.0}, "objective": {"weight_tangent": 1.0},
                        "newton": {"n_steps": 3}}
# (the tiny tube at the settings its checks were measured at: 40 kPa, tip weight 1, and the
# single-diagonal wall mesh; the c-shape case itself: README "Reaching the target")
if not FULL:
    over["geometry"]["diagonals"] = "uniform"
over["optimiser"] = {"max_iter": 6 if FULL else 2}
problem = design.builtin_problem("c-shape", quick=FULL, overrides=over)
built = problem.build()
m = built.mesh
print(f"{problem.name}: {problem.description}")
print(f"mesh: {m.n_nodes} nodes, {m.n_elements} triangles; objective {problem.objective}")

# %% [markdown]
# ## 2. Objective and adjoint gradient, checked against finite differences
#
# `DesignEvaluator` compiles the forward model once. At a random non-uniform design we compare
# the adjoint gradient with central differences along a random direction.

# %%
ev = design.DesignEvaluator(problem)
rng = np.random.default_rng(0)
x = ev.x0 + 0.3 * jnp.asarray(rng.uniform(-1.0, 1.0, ev.x0.shape))
f, g = ev.value_and_grad(x)


def cold_objective(y):
    # A design run warm starts each equilibrium from the previous one (`[newton] warm_start`):
    # those agree with a cold solve to the Newton tolerance, but a finite difference of step 1e-5
    # needs solves that agree to ~1e-12, so every evaluation here starts from the load path.
    ev.reset_warm_start()
    return ev.value_and_grad(y)[0]


res = check_gradient(cold_objective, x, grad=g, steps=(1e-4, 1e-5), n_directions=1)
print(f"J = {float(f):.6g}, |dJ/dx| = {float(jnp.linalg.norm(g)):.4g}")
print(f"directional derivative {res.directional[0]:.8g}, finite differences "
      f"{res.finite_difference[0]}, best relative error {res.best_error[0]:.2e}")
assert res.passed(1e-5), str(res)

# %% [markdown]
# ## 3. Optimise with MMA
#
# `run_design` starts from the uniform axial field (no bending: by symmetry the tube only
# extends) and writes the design directory the Turing stage reads (`design.npz`), VTUs, the
# history and the unrolled fibre field.

# %%
summary = design.run_design(problem, OUT / "design", progress=None, evaluator=ev)
print(f"J: {summary['objective_initial']:.4g} -> {summary['objective']:.4g} "
      f"({summary['reduction']:.2f}x) in {summary['iterations']} iterations; bend angle "
      f"{summary['initial_bend_angle_deg']:.3g} -> {summary['bend_angle_deg']:.3g} deg")
# measured at the time of writing: 1.7x after 2 iterations on the tiny tube (tests/test_design)
assert summary["reduction"] >= 1.5
assert summary["bend_angle_deg"] > summary["initial_bend_angle_deg"] + 0.1

# %% [markdown]
# ## 4. Centreline against the target
#
# The objective's section centroids of the initial and the designed inflated tube, in the
# bending plane xz, and their distance to the target curve (the curve score's `CurveDistance`).
# The optimised centreline moves towards the arc.

# %%
sec = built.sections
import meshio

x_des = jnp.asarray(meshio.read(OUT / "design" / "deformed.vtu").points)
ev.value_and_grad(ev.x0)
c0 = np.asarray(sec.centroids(ev.last.x))
c1 = np.asarray(sec.centroids(x_des))
obj = built.objective  # the curve score (design.WeightedSum); its first term is CurveDistance
curve = obj.terms[obj.names.index("curve")] if "curve" in getattr(obj, "names", ()) else None
fig, ax = plt.subplots(figsize=(5, 5))
ax.plot(c0[:, 0], c0[:, 2], "o-", label="uniform axial fibres (start)")
ax.plot(c1[:, 0], c1[:, 2], "s-", label=f"designed ({summary['iterations']} MMA iterations)")
if curve is not None:
    g = np.asarray(curve.curve)
    ax.plot(g[:, 0], g[:, 2], "k--", label="target arc")
    e0 = float(np.sqrt(np.mean(np.asarray(curve.distances(ev.last.x)) ** 2)))
    e1 = float(np.sqrt(np.mean(np.asarray(curve.distances(x_des)) ** 2)))
    print(f"centreline RMS distance to the target curve: {e0:.3f} mm -> {e1:.3f} mm")
    assert e1 < e0
ax.set_xlabel("x (mm)")
ax.set_ylabel("z (mm)")
ax.set_aspect("equal")
ax.legend(fontsize=8)
fig.tight_layout()
fig.savefig(OUT / "design_walkthrough_centreline.png", dpi=110)

# %% [markdown]
# ## 5. Next stages
#
# The design directory feeds `jaxmorph pattern OUT/design -o OUT/pattern` (the Turing pattern
# that realises the field with two materials) and `jaxmorph verify`; `jaxmorph run c-shape
# --quick -o DIR` does all three from one config and writes a report.

# %%
print("design walkthrough checks passed")
