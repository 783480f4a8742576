"""How far can the S-shape's tube bend each half? (issue 14 item 2: "where a target cannot be
reached at the case's load, show the physics (best reachable bend vs pressure)").

A hand-made S layout, the two-sided C layout flipped at mid-length: on the first half the fibres
run along the axis on the +x side (which then cannot lengthen) and around the circumference on
the −x side (which lengthens), θ = 45° (1 − cos φ) from the axis at the angle φ around it; the
second half mirrored (θ = 45° (1 + cos φ)). Each half then bends as a C would, in opposite
directions: close to the largest section turn a layout gives per half. The S-shape case's tube
(80 × 5 mm, 0.4 mm wall, seed composite) is inflated at each pressure (`DesignEvaluator.state`,
the design stage's solver and Newton settings) and the two halves' S8 angles are measured as
`jaxmorph design`'s summary does (`bend_first_half_deg`: mid-length section against the base,
`bend_second_half_deg`: tip against the mid-length section; target 30° each).

    python benchmarks/reachable_s.py [--n-circ 12] [--pressures 60,80,100]

Prints a Markdown table (pressure, the two half-bends, the tip's bend against the base, the
centreline objective's RMS against the S target, CPU / wall seconds per row).
"""

import argparse
import time

import jax.numpy as jnp
import numpy as np

from jaxmorph import design, tube


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n-circ", type=int, default=12)
    ap.add_argument("--pressures", default="60,80,100",
                    help="comma-separated pressures, kPa (default 60,80,100)")
    ap.add_argument("--n-steps", type=int, default=8, help="Newton load steps (default 8)")
    a = ap.parse_args()
    print(f"S layout (two-sided, flipped at mid-length), 80 x 5 mm tube, n_circ {a.n_circ}\n")
    print("| pressure (kPa) | first half | second half | tip vs base | centreline RMS vs S target "
          "| Newton | CPU / wall (s) |")
    print("|---|---|---|---|---|---|---|")
    for p in [float(v) for v in a.pressures.split(",")]:
        prob = design.builtin_problem("s-shape", overrides={
            "geometry": {"n_circ": a.n_circ}, "load": {"pressure_kpa": p},
            "newton": {"n_steps": a.n_steps}})
        t0, c0 = time.perf_counter(), time.process_time()
        ev = design.DesignEvaluator(prob)
        m = ev.built.mesh
        X = np.asarray(m.points)
        phi = np.arctan2(X[:, 1], X[:, 0])
        L = float(prob.geometry["length"])
        first = X[:, 2] < L / 2
        theta = np.where(first, np.pi / 4 * (1 - np.cos(phi)), np.pi / 4 * (1 + np.cos(phi)))
        x = jnp.ravel(ev.parameterisation.from_angle(jnp.asarray(theta), ev.built.frames))
        try:
            st = ev.state(x)
            f, _ = ev.value_and_grad(x)
        except Exception as e:  # noqa: BLE001 - a row that does not converge says so
            print(f"| {p:g} | – | – | – | – | fails: {str(e).splitlines()[0][:60]} | "
                  f"{time.process_time() - c0:.0f} / {time.perf_counter() - t0:.0f} |", flush=True)
            continue
        Xj = jnp.asarray(X)
        wall = tube.sections(m)
        mid = tube.section_ring(m.points, wall, float(wall.s[-1]) / 2)
        tip = tube.tip_ring(m)
        b1 = float(tube.bend_angle(st.x, Xj, mid))
        b2 = float(tube.bend_angle(st.x, Xj, tip, base_ring=mid))
        bt = float(tube.bend_angle(st.x, Xj, tip))
        obj = ev.built.objective
        obj = obj.objective if isinstance(obj, design.Scaled) else obj
        curve = [t for t in obj.terms if isinstance(t, design.CurveDistance)][0]
        d = np.asarray(curve.distances(st.x))
        print(f"| {p:g} | {b1:.1f}° | {b2:.1f}° | {bt:.1f}° | {np.sqrt(np.mean(d ** 2)):.2f} mm "
              f"(J {float(f):.3g}) | converged | {time.process_time() - c0:.0f} / "
              f"{time.perf_counter() - t0:.0f} |", flush=True)


if __name__ == "__main__":
    main()
