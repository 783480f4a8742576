"""Figure S2 panel (d): what decreasing b_u does to the pattern, by diffusion model and geometry.

For each diffusion model (the study's default: lateral reading of Eq. 12 with l = 0.1; Eq. 12 as
printed with l = 1, i.e. isotropic; the printed reading with l = 5 and l = 8, equal anisotropy
of U and V) and each b_u, one steady pattern on
- `tube`: the study's quick tube section (open cylinder, R = 10 mm, 20 mm long, n_circ = 128,
  30° helical fibres), ends = the two end rings;
- `tube40`: the study's full tube section (40 mm long, n_circ = 192);
- `sheet`: an open flat sheet 40 × 40 mm (100 × 100 squares) with fibres along x, ends = the
  edges x = 0 and x = 40 mm.

Columns: U*, F*/F_max (the homogeneous state between the clamps of F), ⟨cos 2δ⟩ (alignment),
stripe period, and the connectivity of the printed pattern (threshold at 50 % stiff area):
component counts, spanning shares of stiff and soft (area share of the phase in components
touching both ends), and at the natural level U = U*: the stiff area fraction and its spanning
share; the area shares where F sits on its upper clamp F_max and on 0. Uses `jaxmorph.turing._pipeline.panel_measures`, the same numbers as `jaxmorph pattern
study`.

Run: `.venv/bin/python benchmarks/study_figure_s2.py [--models default lit1 lit5 lit8]
[--b-u -0.06 -0.08 -0.10 -0.12] [--geometry tube sheet] [--seeds 0] [--t-max 5000]`.
"""

import argparse
import time

import equinox as eqx
import numpy as np

import jaxmorph  # noqa: F401  (float64)
from jaxmorph import mesh as M
from jaxmorph import turing as T
from jaxmorph.turing._pipeline import panel_measures

MODELS = {
    "default": T.STUDY_BASE,  # lateral reading, l_u = l_v = 0.1
    "lit1": T.TuringModel(diffusion=T.Diffusion(l_u=1.0, l_v=1.0, reading="literal")),
    "lit3": T.TuringModel(diffusion=T.Diffusion(l_u=3.0, l_v=3.0, reading="literal")),
    "lit5": T.TuringModel(diffusion=T.Diffusion(l_u=5.0, l_v=5.0, reading="literal")),
    "lit8": T.TuringModel(diffusion=T.Diffusion(l_u=8.0, l_v=8.0, reading="literal")),
    "lit12": T.TuringModel(diffusion=T.Diffusion(l_u=12.0, l_v=12.0, reading="literal")),
}


def geometry(kind):
    if kind in ("tube", "tube40"):
        g = (M.open_cylinder(length=20.0, radius=10.0, n_circ=128) if kind == "tube" else
             M.open_cylinder(length=40.0, radius=10.0, n_circ=192))
        return g, T.helical_fibres(g, np.radians(30.0)), ("bottom", "top")
    g = M.flat_sheet(40.0, 40.0, 100, 100)
    return g, np.tile([1.0, 0.0, 0.0], (g.n_nodes, 1)), ("x0", "x1")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", nargs="+", default=["default", "lit1", "lit5", "lit8"],
                    choices=list(MODELS))
    ap.add_argument("--b-u", nargs="+", type=float, default=[-0.06, -0.08, -0.10, -0.12])
    ap.add_argument("--w-scale", nargs="+", type=float, default=[1.0],
                    help="panels (b), (c): w × these (with the first b_u only)")
    ap.add_argument("--geometry", nargs="+", default=["tube"], choices=["tube", "tube40", "sheet"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--t-max", type=float, default=5000.0)
    args = ap.parse_args()
    print(f"{'geom':5s} {'model':7s} {'seed':>4s} {'w':>6s} {'b_u':>6s} {'U*':>5s} "
          f"{'F*/Fmax':>7s} {'cos2d':>6s} {'per mm':>6s} {'n_st':>4s} {'n_so':>4s} "
          f"{'span_st':>7s} {'span_so':>7s} {'nat_st':>6s} {'natspan':>7s} {'F=Fmax':>6s} "
          f"{'F=0':>5s} {'t':>6s} {'s':>4s}")
    for kind in args.geometry:
        g, fib, (a, b) = geometry(kind)
        ends = (np.asarray(g.node_sets[a]), np.asarray(g.node_sets[b]))
        for name in args.models:
            base = MODELS[name]
            cases = [(1.0, bu) for bu in args.b_u]
            cases += [(s, args.b_u[0]) for s in args.w_scale if s != 1.0]
            for seed in args.seeds:
                for ws, bu in cases:
                    m = eqx.tree_at(lambda m: m.kinetics.b_u, base, bu)
                    m = eqx.tree_at(lambda m: m.diffusion.w, m, ws * base.diffusion.w)
                    t0 = time.perf_counter()
                    try:
                        run = T.run_pattern(g, fib, m, seed=seed, t_max=args.t_max)
                    except ValueError as e:  # no pattern (homogeneous) or outside the clamps
                        print(f"{kind:5s} {name:7s} {seed:4d} {m.diffusion.w:6.3f} {bu:+6.3f} "
                              f"no pattern: {str(e)[:60]}")
                        continue
                    r = panel_measures(run, m, ends)
                    print(f"{kind:5s} {name:7s} {seed:4d} {r['w']:6.3f} {bu:+6.3f} "
                          f"{r['U_star']:5.2f} {r['F_star_over_F_max']:7.2f} "
                          f"{r['order_parameter']:6.3f} {r['period_mm']:6.2f} "
                          f"{r['stiff_components']:4d} {r['soft_components']:4d} "
                          f"{r['stiff_spanning_share']:7.2f} {r['soft_spanning_share']:7.2f} "
                          f"{r['natural_stiff_fraction']:6.2f} "
                          f"{r['natural_stiff_spanning_share']:7.2f} "
                          f"{r['F_at_max_share']:6.2f} {r['F_at_zero_share']:5.2f} "
                          f"{run['result'].t:6.0f} "
                          f"{time.perf_counter() - t0:4.0f}", flush=True)


if __name__ == "__main__":
    main()
