"""Batch orientation sweeps of a pressurised composite tube, vmapped and sharded over devices.

One `TubeSweep` (mesh, shell model, parameter template, measuring stations) is evaluated for a
batch of uniform helical fibre angles by `jax.vmap` of the differentiable equilibrium
(`jaxmorph.sensitivity.equilibrium_with_info`, DenseLU: pure XLA, so it vmaps and shards). The
batch axis is laid out over a 1-D `jax.sharding.Mesh` of the devices (`NamedSharding`,
`PartitionSpec("batch")`), the problem data replicated: every device solves its slice of angles
independently, and across hosts (`jax.distributed`) the same program spans all processes'
devices.
"""

import dataclasses
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import linalg, materials, mesh as meshlib, shell, tube
from .._sharding import device_mesh, gather, padded, place  # noqa: F401 (device_mesh re-exported)
from ..linalg import DenseLU
from ..sensitivity import NewtonOptions, equilibrium_with_info
from ._theory import _check_winding, thin_wall_tube

MEASURES = ("axial_strain", "hoop_strain", "twist_rate_deg_per_mm", "bend_deg")


def helical_orientation(points, normals, angle_deg, winding="single"):
    """Nodal orientation tensors `(N, 3, 3)` of a helical winding about the +z axis.

    `n± = cos α e_z ± sin α e_θ` (`e_θ` counter-clockwise about +z), projected onto each node's
    tangent plane (unit `normals (N, 3)`) and normalised — exact on the tube wall; on flat end
    caps (normal ∥ z) the projection leaves the hoop part (`e_θ` itself where the projection
    vanishes). `a = n₊⊗n₊` (`winding="single"`) or `½ (n₊⊗n₊ + n₋⊗n₋)` (`"balanced"`); a number
    `w ∈ [0, ½]` gives `(1 − w) n₊⊗n₊ + w n₋⊗n₋` (traceable: one compiled sweep serves both
    windings). `angle_deg`: scalar or `(N,)` per node (degrees); traceable and differentiable.
    """
    if isinstance(winding, str):
        _check_winding(winding)
        winding = 0.0 if winding == "single" else 0.5
    al = jnp.broadcast_to(jnp.radians(jnp.asarray(angle_deg, jnp.float64)),
                          (points.shape[0],))[:, None]
    X = jnp.asarray(points)
    th = jnp.arctan2(X[:, 1], X[:, 0])
    et = jnp.stack([-jnp.sin(th), jnp.cos(th), jnp.zeros_like(th)], 1)
    ez = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), et.shape)

    def tangent(n):
        n = n - jnp.sum(n * normals, 1, keepdims=True) * normals
        nn = jnp.linalg.norm(n, axis=1, keepdims=True)
        ok = nn > 1e-8
        return jnp.where(ok, n / jnp.where(ok, nn, 1.0), et)

    npl = tangent(jnp.cos(al) * ez + jnp.sin(al) * et)
    nmi = tangent(jnp.cos(al) * ez - jnp.sin(al) * et)
    return ((1.0 - winding) * jnp.einsum("ni,nj->nij", npl, npl)
            + winding * jnp.einsum("ni,nj->nij", nmi, nmi))


class TubeSweep(eqx.Module):
    """A closed composite tube (base cap clamped, tip free) under internal pressure, ready to be
    evaluated at many fibre angles. Build with `TubeSweep.build(...)`.

    **Fields:** `model` (`ShellModel`), `params` (`ShellParams` template; `a` is replaced per
    angle), `normals (N, 3)`, `ring1`, `ring2` (wall node indices of the measuring rings near
    L/4 and 3L/4), `tip_ring` (the wall's tip ring, ordered counter-clockwise about +z), `z1`, `z2` (their reference heights, mm); static
    `radius`, `length`, `thickness` (mm), `pressure` (MPa); `minus_weight` (0 single helix, ½ balanced: an array, so
    both windings share one compiled sweep); `constants` (`TransverselyIsotropic`, MPa).
    """

    model: shell.ShellModel
    params: shell.ShellParams
    normals: jax.Array
    ring1: jax.Array
    ring2: jax.Array
    tip_ring: jax.Array
    constants: materials.TransverselyIsotropic
    z1: float = eqx.field(static=True)
    z2: float = eqx.field(static=True)
    radius: float = eqx.field(static=True)
    length: float = eqx.field(static=True)
    thickness: float = eqx.field(static=True)
    pressure: float = eqx.field(static=True)
    minus_weight: jax.Array

    @classmethod
    def build(cls, radius=10.0, length=40.0, thickness=0.2, pressure=1e-4, n_circ=16,
              n_axial=None, winding="balanced", constants=None):
        """**Arguments:** `radius`, `length`, `thickness` (mm); `pressure` (MPa; default 1e-4 =
        0.1 kPa, small strain, where membrane theory applies); `n_circ` nodes around,
        `n_axial` element rows (default square-ish); `winding` `"balanced"` (±α) or `"single"`;
        `constants` (default `materials.rule_of_mixtures()`)."""
        _check_winding(winding)
        for name, v in (("radius", radius), ("length", length), ("thickness", thickness),
                        ("pressure", pressure)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"TubeSweep.build: {name} must be finite and > 0, got {v!r}")
        if thickness >= radius:
            raise ValueError(f"TubeSweep.build: thickness ({thickness}) must be < radius ({radius})")
        from ..mesh import estimated_nodes

        nodes = estimated_nodes({"kind": "tube", "length": length, "radius": radius,
                                "n_circ": n_circ, "n_axial": n_axial})
        est = linalg.shell_memory(nodes, 2.0 * nodes)  # before the mesh is generated
        linalg.check_memory(est["bytes"], f"TubeSweep.build: a tube of length {length}, radius "
                            f"{radius}, n_circ {n_circ}, n_axial {n_axial} has about "
                            f"{nodes:.3g} nodes ({est['dofs']:.3g} DOFs)",
                            "use fewer nodes (n_circ, n_axial)")
        c = materials.rule_of_mixtures() if constants is None else constants
        m = meshlib.closed_tube(length=length, radius=radius, n_circ=n_circ, n_axial=n_axial)
        model = shell.ShellModel.build(m, tube.boundary_conditions(m))
        params = model.init_params(shell.StVenantKirchhoff(c), thickness, pressure=pressure)
        X = np.asarray(m.points)
        wall = np.abs(np.linalg.norm(X[:, :2], axis=1) - radius) < 1e-9 * radius
        zs = np.unique(np.round(X[wall, 2], 9))
        if len(zs) < 4:
            raise ValueError(f"TubeSweep.build: need ≥ 3 element rows along the wall, got "
                             f"{len(zs) - 1} (raise n_axial)")
        z1, z2 = zs[np.argmin(abs(zs - length / 4))], zs[np.argmin(abs(zs - 3 * length / 4))]
        r1 = np.flatnonzero(wall & (abs(X[:, 2] - z1) < 1e-9))
        r2 = np.flatnonzero(wall & (abs(X[:, 2] - z2) < 1e-9))
        tip = tube.tip_ring(m)
        return cls(model=model, params=params, normals=jnp.asarray(params.V),
                   ring1=jnp.asarray(r1, jnp.int32), ring2=jnp.asarray(r2, jnp.int32),
                   tip_ring=jnp.asarray(tip, jnp.int32),
                   z1=float(z1), z2=float(z2), radius=float(radius), length=float(length),
                   thickness=float(thickness), pressure=float(pressure),
                   minus_weight=jnp.asarray(0.0 if winding == "single" else 0.5),
                   constants=c)

    @property
    def winding(self) -> str:
        """`"single"` or `"balanced"` (outside `jit`)."""
        return "single" if float(self.minus_weight) == 0.0 else "balanced"

    @property
    def n_elements(self) -> int:
        return self.model.mesh.n_elements

    def orientation(self, angle_deg):
        """`(N, 3, 3)` orientation tensors at one angle (degrees)."""
        return helical_orientation(self.params.X, self.normals, angle_deg, self.minus_weight)

    def theory(self, angles_deg):
        """Thin-wall theory (`thin_wall_tube`) at this tube's size, load and winding."""
        return thin_wall_tube(jnp.asarray(angles_deg, jnp.float64), self.constants,
                              self.pressure, self.radius, self.thickness, self.winding)


def tube_measures(problem: TubeSweep, state):
    """Extension, hoop strain, twist and bending of a deformed tube (jittable, vmappable).

    - `axial_strain`: (mean z of ring 2 − mean z of ring 1) / (z2 − z1) − 1 (wall between L/4 and
      3L/4, away from the clamped and the free end).
    - `hoop_strain`: mean radius of both rings / R − 1.
    - `twist_rate_deg_per_mm`: mean rotation about +z of ring 2 minus ring 1, over z2 − z1.
    - `bend_deg`: seed S8's bend angle, the rotation of the tip section (`jaxmorph.tube.
      bend_angle`, the one definition every stage uses; the tip pole's director would also
      see the local bulging of the flat cap).
    """
    X, x = problem.params.X, state.x

    def ring(idx):
        xr, Xr = x[idx], X[idx]
        dphi = jnp.arctan2(xr[:, 1], xr[:, 0]) - jnp.arctan2(Xr[:, 1], Xr[:, 0])
        dphi = jnp.mod(dphi + jnp.pi, 2 * jnp.pi) - jnp.pi
        return jnp.mean(xr[:, 2]), jnp.mean(jnp.linalg.norm(xr[:, :2], axis=1)), jnp.mean(dphi)

    zz1, r1, p1 = ring(problem.ring1)
    zz2, r2, p2 = ring(problem.ring2)
    dz = problem.z2 - problem.z1
    return {
        "axial_strain": (zz2 - zz1) / dz - 1.0,
        "hoop_strain": 0.5 * (r1 + r2) / problem.radius - 1.0,
        "twist_rate_deg_per_mm": jnp.degrees(p2 - p1) / dz,
        "bend_deg": tube.bend_angle(x, X, problem.tip_ring),
    }


def _one(angle, problem, options):
    params = eqx.tree_at(lambda p: p.a, problem.params, problem.orientation(angle))
    # DenseLU explicitly: pure XLA, so the batch vmaps and shards (host backends do not shard).
    state, info = equilibrium_with_info(params, problem.model, DenseLU(problem.model.pattern),
                                        options)
    out = tube_measures(problem, state)
    out.update(converged=info.converged, iterations=info.iterations)
    return out


@eqx.filter_jit
def _batched(angles, problem, options):
    return jax.vmap(_one, in_axes=(0, None, None))(angles, problem, options)


@dataclasses.dataclass
class SweepResult:
    """Per-angle FE results and thin-wall theory (NumPy arrays, shape `(B,)`).

    **Fields:** `angles_deg`; `fe` and `theory`: dicts over `MEASURES` (`axial_strain`,
    `hoop_strain`, `twist_rate_deg_per_mm`, `bend_deg`); `converged` (bool), `iterations`
    (Newton iterations); `n_devices`, `n_processes`; `wall_s` (seconds, compile included);
    `problem` (dict of the tube's size, load, winding, mesh size).
    """

    angles_deg: np.ndarray
    fe: dict
    theory: dict
    converged: np.ndarray
    iterations: np.ndarray
    n_devices: int
    n_processes: int
    wall_s: float
    problem: dict

    def table(self) -> str:
        """A fixed-width text table: FE vs theory per angle."""
        head = (f"{'alpha':>6} {'eps_z FE':>11} {'eps_z th':>11} {'eps_t FE':>11} {'eps_t th':>11}"
                f" {'twist FE':>11} {'twist th':>11} {'bend FE':>9} {'iters':>5}")
        rows = [head, " " * 6 + " (axial strain)           (hoop strain)            "
                "(deg/mm)                 (deg)"]
        for k, a in enumerate(self.angles_deg):
            f, t = self.fe, self.theory
            rows.append(f"{a:>6.1f} {f['axial_strain'][k]:>11.4e} {t['axial_strain'][k]:>11.4e} "
                        f"{f['hoop_strain'][k]:>11.4e} {t['hoop_strain'][k]:>11.4e} "
                        f"{f['twist_rate_deg_per_mm'][k]:>11.4e} "
                        f"{t['twist_rate_deg_per_mm'][k]:>11.4e} {f['bend_deg'][k]:>9.2e} "
                        f"{int(self.iterations[k]):>5d}")
        return "\n".join(rows)

    def to_dict(self) -> dict:
        """JSON-able dict (lists of floats)."""
        lst = lambda d: {k: np.asarray(v, float).tolist() for k, v in d.items()}
        return {"angles_deg": np.asarray(self.angles_deg, float).tolist(), "fe": lst(self.fe),
                "theory": lst(self.theory), "converged": np.asarray(self.converged).tolist(),
                "iterations": np.asarray(self.iterations).tolist(), "n_devices": self.n_devices,
                "n_processes": self.n_processes, "wall_s": self.wall_s, "problem": self.problem}


def sweep(problem: TubeSweep, angles_deg, options: NewtonOptions = NewtonOptions(n_steps=1),
          devices=None, shard=True) -> SweepResult:
    """Equilibrium and measures of `problem` at every angle of `angles_deg` `(B,)` (degrees).

    **Arguments:**
    - `problem`: a `TubeSweep`.
    - `angles_deg`: `(B,)` fibre angles from the axis (0 = axial, 90 = hoop), any values.
    - `options`: `NewtonOptions` (default one load step: the sweep load is small).
    - `devices`: the devices to shard the batch over (default `jax.devices()`, i.e. all devices
      of all processes after `jax.distributed.initialize`).
    - `shard`: False runs the plain `vmap` on the default device (the reference the sharded
      result is checked against).

    The batch is padded to a multiple of the device count (repeating the last angle), laid out
    with `NamedSharding(mesh, PartitionSpec("batch"))`, the problem replicated; the padding is
    dropped from the result. Every process must call this with the same angles.
    """
    import time

    a = np.asarray(angles_deg, dtype=np.float64).reshape(-1)
    if a.size == 0 or not np.all(np.isfinite(a)):
        raise ValueError("sweep: angles_deg must be a non-empty array of finite angles (degrees)")
    t0 = time.perf_counter()
    if shard:
        dm = device_mesh(devices)
        nd = dm.devices.size
        ap = np.concatenate([a, np.full(padded(a.size, dm) - a.size, a[-1])])
        arrays, static = eqx.partition(problem, eqx.is_array)
        out = _batched(place(ap, dm, batched=True),
                       eqx.combine(place(arrays, dm, batched=False), static), options)
        out = {k: gather(v)[: a.size] for k, v in out.items()}
    else:
        nd = 1
        out = {k: np.asarray(v) for k, v in _batched(jnp.asarray(a), problem, options).items()}
    wall = time.perf_counter() - t0
    th = {k: np.asarray(v) for k, v in problem.theory(a).items()}
    m = problem.model.mesh
    info = {"radius_mm": problem.radius, "length_mm": problem.length,
            "thickness_mm": problem.thickness, "pressure_MPa": problem.pressure,
            "winding": problem.winding, "n_nodes": m.n_nodes, "n_elements": m.n_elements}
    return SweepResult(angles_deg=a, fe={k: out[k] for k in MEASURES}, theory=th,
                       converged=out["converged"].astype(bool), iterations=out["iterations"],
                       n_devices=int(nd), n_processes=jax.process_count(), wall_s=wall,
                       problem=info)


def initialize_distributed(coordinator_address=None, num_processes=None, process_id=None):
    """Start `jax.distributed` for a multi-host sweep, only when asked: by the arguments or the
    environment (`JAXMORPH_COORDINATOR`, `JAXMORPH_NUM_PROCESSES`, `JAXMORPH_PROCESS_ID`; or
    `JAXMORPH_DISTRIBUTED=1` to let JAX auto-detect a cluster, e.g. SLURM). Returns True when
    initialised. Call before any computation."""
    env = os.environ
    addr = coordinator_address or env.get("JAXMORPH_COORDINATOR")
    nproc = num_processes if num_processes is not None else env.get("JAXMORPH_NUM_PROCESSES")
    pid = process_id if process_id is not None else env.get("JAXMORPH_PROCESS_ID")
    if addr is None and nproc is None and pid is None:
        if env.get("JAXMORPH_DISTRIBUTED", "") not in ("", "0"):
            jax.distributed.initialize()
            return True
        return False
    if addr is None or nproc is None or pid is None:
        raise ValueError("distributed sweep: give all of coordinator address (host:port), "
                         "number of processes and process id (flags or JAXMORPH_* variables)")
    nproc, pid = int(nproc), int(pid)
    if nproc < 1 or not (0 <= pid < nproc):
        raise ValueError(f"distributed sweep: need num_processes ≥ 1 and 0 ≤ process_id < "
                         f"num_processes, got {nproc}, {pid}")
    jax.distributed.initialize(coordinator_address=addr, num_processes=nproc, process_id=pid)
    return True
