"""Surfaces of revolution from a profile of rings, stitched into triangles.

A profile is a sequence of rings `(r, z)` around the z axis. Ring k carries `n_k` nodes evenly
spaced in θ (one node where r = 0: a pole). Consecutive rings are stitched by merging their nodes
in angle order, which handles rings with different node counts (caps, domes) and equal counts
(cylinders) alike. Between two rings of the same node angles that merge cuts every quad along
the same diagonal, which makes the wall's triangulation handed (chiral); `diagonals =
"alternate"` cuts them along alternating diagonals instead (no handedness). Traversing the profile counter-clockwise around the enclosed region of the
(r, z) half-plane gives outward normals.
"""

import numpy as np

TWO_PI = 2.0 * np.pi


def _ring_angles(n, theta0, theta1, full):
    if full:
        return theta0 + TWO_PI * np.arange(n) / n
    return np.linspace(theta0, theta1, n)


def _quads(ia, ib, band, full):
    """Triangles between two rings of equal node angles: one quad per node gap, split along
    alternating diagonals (checkerboard in `(gap + band)` parity). A single diagonal direction
    everywhere would make the tube's triangulation chiral, and a chiral mesh couples inflation
    and bending with a spurious twist (tens of degrees on a coarse tube)."""
    n = len(ia)
    q = np.arange(n if full else n - 1)
    a0, a1, b0, b1 = ia[q], ia[(q + 1) % n], ib[q], ib[(q + 1) % n]
    flip = ((q + band) % 2 == 1)[:, None]
    t1 = np.where(flip, np.stack([a0, a1, b1], 1), np.stack([a0, a1, b0], 1))
    t2 = np.where(flip, np.stack([a0, b1, b0], 1), np.stack([a1, b1, b0], 1))
    return np.concatenate([t1, t2])


def _stitch(ia, ta, ib, tb, full):
    """Triangles between ring a (nodes `ia` at angles `ta`) and the next ring b."""
    if len(ia) == 1 and len(ib) == 1:
        raise ValueError("two consecutive poles in a profile")
    if len(ia) == 1:  # fan from a pole
        jb = np.arange(len(ib) if full else len(ib) - 1)
        return np.stack([np.full_like(jb, ia[0]), ib[(jb + 1) % len(ib)], ib[jb]], 1)
    if len(ib) == 1:
        ja = np.arange(len(ia) if full else len(ia) - 1)
        return np.stack([ia[ja], ia[(ja + 1) % len(ia)], np.full_like(ja, ib[0])], 1)
    na, nb = len(ia), len(ib)
    # Advancing events: moving to node k of a ring happens at that node's angle; on a full
    # ring the last event returns to node 0 at angle + 2π.
    ka = np.arange(1, na + 1) if full else np.arange(1, na)
    kb = np.arange(1, nb + 1) if full else np.arange(1, nb)
    keys_a = np.where(ka == na, ta[0] + TWO_PI, ta[ka % na])
    keys_b = np.where(kb == nb, tb[0] + TWO_PI, tb[kb % nb])
    keys = np.round(np.concatenate([keys_a, keys_b]), 12)
    kind = np.concatenate([np.zeros(len(ka), int), np.ones(len(kb), int)])
    order = np.lexsort((kind, keys))
    kind = kind[order]
    i = np.concatenate([[0], np.cumsum(kind == 0)])[:-1]  # current node on a before each event
    j = np.concatenate([[0], np.cumsum(kind == 1)])[:-1]
    adv_a = kind == 0
    tri = np.where(
        adv_a[:, None],
        np.stack([ia[i % na], ia[(i + 1) % na], ib[j % nb]], 1),
        np.stack([ia[i % na], ib[(j + 1) % nb], ib[j % nb]], 1),
    )
    return tri


DIAGONALS = ("uniform", "alternate")


def revolve(r, z, counts, theta_range=None, closed_profile=False, diagonals="uniform"):
    """Triangulate the surface of revolution of a ring profile about the z axis.

    **Arguments:**
    - `r`, `z`: `(K,)` ring radii and heights (mm); `r = 0` marks a pole.
    - `counts`: `(K,)` nodes per ring (ignored at poles).
    - `theta_range`: `None` for a full revolution, or `(θ0, θ1)` in radians for a sector.
    - `closed_profile`: stitch the last ring back to the first (a torus).
    - `diagonals`: `"uniform"` (every quad between rings of equal node angles cut the same way)
      or `"alternate"` (checkerboard cuts; see the module notes).

    **Returns:** `(points (N, 3), triangles (M, 3), rings: list of (node indices, angles),
    tri_ring: (M,) index of the first ring of each triangle's band)`.
    """
    if diagonals not in DIAGONALS:
        raise ValueError(f"diagonals must be one of {DIAGONALS}, got {diagonals!r}")
    full = theta_range is None
    t0, t1 = (0.0, TWO_PI) if full else theta_range
    pts, rings, start = [], [], 0
    for rk, zk, nk in zip(r, z, counts):
        if rk <= 0.0:
            th = np.array([0.0])
            p = np.array([[0.0, 0.0, zk]])
        else:
            th = _ring_angles(int(nk), t0, t1, full)
            p = np.stack([rk * np.cos(th), rk * np.sin(th), np.full_like(th, zk)], 1)
        idx = np.arange(start, start + len(p))
        start += len(p)
        pts.append(p)
        rings.append((idx, th))
    bands = list(range(len(rings) - 1)) + ([len(rings) - 1] if closed_profile else [])
    tris, band_of = [], []
    for k in bands:
        (ia, ta), (ib, tb) = rings[k], rings[(k + 1) % len(rings)]
        if (diagonals == "alternate" and len(ia) == len(ib) > 1
                and np.allclose(ta, tb, rtol=0, atol=1e-12)):
            t = _quads(ia, ib, k, full)
        else:
            t = _stitch(ia, ta, ib, tb, full)
        tris.append(t)
        band_of.append(np.full(len(t), k))
    return np.concatenate(pts), np.concatenate(tris), rings, np.concatenate(band_of)
