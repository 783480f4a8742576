"""The print against its design at a matched load.

The two-material print and the orientation design are different structures (Neo-Hookean
stripes with a 1 mm wall against an SVK composite at the design's wall and pressure), so they
are compared where they are meant to agree: at the print's load whose **S8 bend angle equals the
design's** at its own load case (`jaxmorph.tube.bend_angle`, the same rule for every case and
in `jaxmorph refine`). Along the print's path the bend angle is interpolated linearly between
the two converged states that bracket the design's angle; the print's shape there is the same
linear blend of the two states' positions (second-order accurate in the step). The shape
difference is measured at the same material points: each node of the print mesh is located on
the design mesh's reference surface (closest point of the closest triangle), carried to the
design's deformed surface with the same barycentric weights, and its distance to the print's
node is the pointwise error (RMS and max, mm). The print mesh of `jaxmorph pattern` is a
midpoint subdivision of the design mesh, so its nodes lie exactly on design triangles.

The bend rule needs a tip that turns: an S's tip is parallel to its base (≈ 1°), and its first
state already bends "as far". The **shape rule** (`rule="shape"`, `closest_shape`) takes the
blend of two consecutive states closest to the design's shape instead (least RMS of the same
pointwise distance, in closed form on each segment) — "the load at which the print best
matches the design" without a proxy; `verify` follows the print until that distance has grown
past its least value (`verify.ShapeStop`). The bend rule stays the default (the S8 quantity).
"""

from __future__ import annotations

import dataclasses

import numpy as np


def locate(points, X, triangles, chunk=1024):
    """For each of `points` `(P, 3)`: the closest triangle of the surface `X` `(N, 3)`,
    `triangles` `(M, 3)` and the barycentric weights of the closest point found (projection
    onto the triangle's plane, weights clipped to the triangle). **Returns** `(tri (P,),
    weights (P, 3), gap (P,))`, `gap` the distance (mm) from each point to its surface point."""
    points = np.asarray(points, float)
    X = np.asarray(X, float)
    T = np.asarray(triangles)
    a, b, c = X[T[:, 0]], X[T[:, 1]], X[T[:, 2]]
    e1, e2 = b - a, c - a
    g11, g12, g22 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
    det = g11 * g22 - g12 ** 2
    if not np.all(det > 0):
        raise ValueError("locate: the surface has degenerate (zero-area) triangles")
    tri, wts, gaps = [], [], []
    for s in range(0, len(points), chunk):
        d = points[s:s + chunk, None, :] - a[None]  # (p, M, 3)
        r1, r2 = (d * e1).sum(-1), (d * e2).sum(-1)
        l1 = (g22 * r1 - g12 * r2) / det
        l2 = (g11 * r2 - g12 * r1) / det
        w = np.stack([1.0 - l1 - l2, l1, l2], -1).clip(0.0, None)
        w /= w.sum(-1, keepdims=True)
        q = w[..., 0, None] * a + w[..., 1, None] * b + w[..., 2, None] * c
        dist = np.linalg.norm(points[s:s + chunk, None, :] - q, axis=-1)
        k = np.argmin(dist, axis=1)
        i = np.arange(len(k))
        tri.append(k)
        wts.append(w[i, k])
        gaps.append(dist[i, k])
    return np.concatenate(tri), np.concatenate(wts), np.concatenate(gaps)


def carried(x, triangles, tri, weights):
    """Positions `(P, 3)` of located points (`locate`) on the deformed surface `x` `(N, 3)`."""
    corners = np.asarray(x, float)[np.asarray(triangles)[tri]]  # (P, 3, 3)
    return np.einsum("pk,pkj->pj", weights, corners)


def bracket(bends, target):
    """`(k, w)` with `bends[k] + w (bends[k+1] − bends[k]) = target`, `w` in [0, 1], at the
    first crossing of `target` along the path `bends` `(n,)`; `None` when it is never reached
    (`target` above every value) — or `(k, 0)` when `bends[k] == target` exactly."""
    b = np.asarray(bends, float)
    for k in range(len(b)):
        if b[k] == target:
            return k, 0.0
        if k + 1 < len(b) and (b[k] - target) * (b[k + 1] - target) < 0:
            return k, float((target - b[k]) / (b[k + 1] - b[k]))
    return None


def closest_shape(xs, design_x):
    """`(k, w, rms)`: the blend `(1 − w) xs[k] + w xs[k+1]` of two consecutive states of the
    path `xs` `(n, P, 3)` closest (least RMS over the nodes) to `design_x` `(P, 3)`; `w` in
    [0, 1] from the closed form of the quadratic in `w` on each of the two segments beside the
    closest state (`k + w` is the position along the path; `w = 0` at the last state)."""
    xs = np.asarray(xs, float)
    dx = np.asarray(design_x, float)
    n, P = xs.shape[0], xs.shape[1]
    rms = np.sqrt(((xs - dx) ** 2).sum(-1).mean(-1))
    j = int(np.argmin(rms))
    best = (j, 0.0, float(rms[j]))
    for k in (j - 1, j):
        if k < 0 or k + 1 >= n:
            continue
        a, d = xs[k] - dx, xs[k + 1] - xs[k]
        dd = float((d * d).sum())
        w = 0.0 if dd == 0 else float(np.clip(-(a * d).sum() / dd, 0.0, 1.0))
        r = float(np.sqrt(((a + w * d) ** 2).sum() / P))
        if r < best[2]:
            best = (k, w, r)
    return best


RULES = {"bend": "bend angle (S8)", "shape": "closest shape (least RMS)"}


@dataclasses.dataclass
class Match:
    """The print at its matched load, by `rule` (`"bend"`: the design's bend angle; `"shape"`:
    the state closest to the design's shape). `reached` (False: the print's path never bends
    as far — the other fields then describe its state of largest bend; past a limit point the
    bend can fall again — or, by shape, comes closest at its last state); `load_kPa` and
    `volume_ratio` there (interpolated); `bend_deg` (the print's, = `design_bend_deg` when
    reached); `rms_mm`, `max_mm` the pointwise distance between the two surfaces; `x` `(P, 3)`
    the print's matched shape; `distance` `(P,)` per print node; `design_x` `(P, 3)` the
    design's surface at the print's nodes; `past_pressure_maximum` True when the matched state
    lies beyond a pressure maximum of the print's path (a higher pressure came before it:
    pressure control cannot reach it, only volume control); `path_stiffness_ratio` the slope
    dp/dV of the print's pressure–volume path at the matched state over its initial slope (1 on
    a linear path, → 0 towards a pressure maximum; NaN when the volumes do not tell);
    `past_volume_fold` True when a larger cavity volume came before it (the path folded back in
    volume, followed by arc length: neither pressure nor volume control reaches the state);
    `state_index` the converged path state nearest the match, and (from `verify.matched_load`)
    `state` that `shell.ShellState` with its pressure `state_pressure_kPa`: a start on the
    matched branch of the path for a later solve at the matched load."""

    reached: bool
    load_kPa: float
    volume_ratio: float
    bend_deg: float
    design_bend_deg: float
    rms_mm: float
    max_mm: float
    x: np.ndarray
    distance: np.ndarray
    design_x: np.ndarray
    past_pressure_maximum: bool = False
    path_stiffness_ratio: float = float("nan")
    rule: str = "bend"
    past_volume_fold: bool = False
    state_index: int = 0
    state: object = None
    state_pressure_kPa: float = float("nan")

    def summary(self, length_mm: float) -> dict:
        """The scalar fields (JSON-able), with `rms_over_length` for a tube of `length_mm`."""
        return {"rule": RULES[self.rule], "reached": self.reached, "load_kPa": self.load_kPa,
                "volume_ratio": self.volume_ratio, "bend_deg": self.bend_deg,
                "design_bend_deg": self.design_bend_deg, "rms_mm": self.rms_mm,
                "max_mm": self.max_mm, "rms_over_length": self.rms_mm / length_mm,
                "past_pressure_maximum": self.past_pressure_maximum,
                "path_stiffness_ratio": self.path_stiffness_ratio,
                "past_volume_fold": self.past_volume_fold}


def design_on_print(X, design_X, design_x, design_triangles):
    """The design's deformed surface at the print's material points: each print reference node
    of `X` `(P, 3)` located on the design's reference surface `design_X`, carried to
    `design_x` `(N, 3)` (`design_triangles` `(M, 3)`). **Returns** `(P, 3)`; `ValueError`
    when the print mesh does not lie on the design's surface (not the same tube)."""
    tri, w, gap = locate(X, design_X, design_triangles)
    L = float(np.ptp(np.asarray(design_X), axis=0).max())
    if gap.max() > 1e-2 * L:  # the meshes must describe the same tube
        raise ValueError(f"match_design: the print mesh does not lie on the design's reference "
                         f"surface (a node is {gap.max():.3g} mm off it): not the same tube")
    return carried(design_x, design_triangles, tri, w)


def match_design(X, xs, bends, pressures_kpa, volumes, design_X, design_x, design_triangles,
                 design_bend_deg, rule="bend", design_on=None) -> Match:
    """Compare the print's path with the design's shape at the matched load (module notes).

    **Arguments:** `X` `(P, 3)` print reference nodes; `xs` `(n, P, 3)` its converged states
    along the path; `bends`, `pressures_kpa`, `volumes` `(n,)` their S8 bend angles (deg),
    pressures (kPa) and cavity volume ratios; `design_X`, `design_x` `(N, 3)` the design mesh's
    reference and deformed nodes, `design_triangles` `(M, 3)`; `design_bend_deg` the design's
    bend at its load case; `rule` `"bend"` (the print's first state of the design's S8 bend;
    `reached` False when it never bends that far) or `"shape"` (the blend of consecutive states
    closest to the design's shape, `closest_shape`: for designs whose tip does not turn, an S;
    `reached` False when the closest is the path's last state — the path may not have gone
    far enough); `design_on` `(P, 3)` the design at the print's nodes when already located
    (`design_on_print`; computed here when None).
    """
    xs = np.asarray(xs, float)
    if xs.ndim != 3 or len(xs) != len(bends) or len(xs) == 0:
        raise ValueError(f"match_design: {len(bends)} bend angles for states of shape {xs.shape}")
    if rule not in RULES:
        raise ValueError(f"match_design: rule must be one of {', '.join(map(repr, RULES))}, "
                         f"got {rule!r}")
    dx = (design_on_print(X, design_X, design_x, design_triangles) if design_on is None
          else np.asarray(design_on, float))
    lerp = lambda v, k, t: (1 - t) * v[k] + t * v[min(k + 1, len(v) - 1)]  # noqa: E731
    if rule == "shape":
        k, t, _ = closest_shape(xs, dx)
        hit = None if (k == len(xs) - 1 and len(xs) > 1) else (k, t)
    else:
        hit = bracket(bends, float(design_bend_deg))
    if hit is None and rule == "bend":  # never bent that far: the state of largest bend
        k, t = int(np.argmax(np.asarray(bends, float))), 0.0
    elif hit is not None:
        k, t = hit
    x = lerp(xs, k, t)
    d = np.linalg.norm(x - dx, axis=1)
    p = np.asarray(pressures_kpa, float)
    load = float(lerp(p, k, t))
    vol = np.asarray(volumes, float)
    ratio = float(lerp(vol, k, t))
    return Match(reached=hit is not None, load_kPa=load, volume_ratio=ratio,
                 bend_deg=float(lerp(np.asarray(bends), k, t)),
                 design_bend_deg=float(design_bend_deg), rms_mm=float(np.sqrt(np.mean(d ** 2))),
                 max_mm=float(d.max()), x=x, distance=d, design_x=dx,
                 past_pressure_maximum=bool(p[:k + 1].max() > load * (1 + 1e-9)),
                 path_stiffness_ratio=_slope_ratio(p, vol, k), rule=rule,
                 past_volume_fold=bool(vol[:k + 1].max() > ratio * (1 + 1e-9)),
                 state_index=k if t <= 0.5 else min(k + 1, len(xs) - 1))


def _slope_ratio(p, v, k):
    """dp/dV on the path segment at state `k` (k → k+1, or k−1 → k at the end) over the
    initial slope (from the unloaded state V/V0 = 1, p = 0, to the first state; the first
    segment when the first state is not inflated)."""
    def slope(i, j):
        dv = v[j] - v[i]
        return (p[j] - p[i]) / dv if dv != 0 else np.nan

    s0 = p[0] / (v[0] - 1.0) if v[0] > 1.0 else (slope(0, 1) if len(p) > 1 else np.nan)
    if len(p) < 2:
        sk = s0
    else:
        sk = slope(k, k + 1) if k + 1 < len(p) else slope(k - 1, k)
    return float(sk / s0) if np.isfinite(s0) and s0 != 0 and np.isfinite(sk) else float("nan")
