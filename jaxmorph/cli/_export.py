"""`jaxmorph export PATTERN -o OUT`: printable two-material bodies (STL per material, 3MF) and,
with `--layers`, grayscale-DLP layer images."""

import argparse


def register(sub):
    p = sub.add_parser(
        "export", help="printable output of a pattern: per-material STL bodies, a 3MF and "
        "(--layers) grayscale-DLP layer images",
        description="Thicken the pattern's mid-surface by ±t/2 along the node normals (mitred at\n"
        "creases) into one closed body per material and write, in OUT:\n"
        "  soft.stl, stiff.stl  binary STL, one watertight body each (phase 0 / phase 1), mm\n"
        "  shell.stl            the whole thickened shell (their union)\n"
        "  pattern.3mf          both bodies, each tied to a base material (soft light grey,\n"
        "                       stiff dark grey), unit millimeter: for multi-material slicers\n"
        "  export.json          volumes, areas, triangle counts, watertightness\n"
        "The bodies are conformal (shared offset nodes, common walls at the interfaces).\n"
        "With --layers, also (for grayscale DLP):\n"
        "  layers/layer_00000.png, ...  one 8-bit grayscale image per layer from the build\n"
        "                       plate up: 0 outside, --grey-soft / --grey-stiff inside the\n"
        "                       soft / stiff body, sampled at the pixel centres on the layer's\n"
        "                       mid-plane; row 0 is the image's top (+v), seen from +axis\n"
        "  layers/layers.json   layer height, pixel size, image size, origin (mm), build axis,\n"
        "                       image axes, grey levels, per-layer stiff/soft pixel counts\n"
        "  layers.zip           (--zip) the PNGs and layers.json in one archive\n"
        "Build axis frames (columns, rows up, build): z: (x, y, z); x: (y, z, x); y: (z, x, y).\n"
        "The default z is the tube axis of jaxmorph's tubes: they print upright, the base cap\n"
        "on the plate and the tip cap a roof over the cavity (a closed tube traps resin).\n"
        "PATTERN is a pattern directory from `jaxmorph pattern` (or its pattern.npz).",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("pattern", metavar="PATTERN", help="pattern directory or pattern.npz")
    p.add_argument("-o", "--output", required=True, help="output directory")
    p.add_argument("--thickness", type=float, default=1.0, help="wall thickness, mm (default 1)")
    p.add_argument("--format", dest="formats", nargs="+", choices=("stl", "3mf"),
                   default=["stl", "3mf"], help="formats to write (default: stl 3mf)")
    p.add_argument("--scale", type=float, default=1.0,
                   help="factor on the coordinates (default 1: the design's mm)")
    g = p.add_argument_group("layer images (grayscale DLP)")
    g.add_argument("--layers", action="store_true",
                   help="also write layer images (layers/*.png) and layers/layers.json")
    g.add_argument("--layer-height", type=float, default=0.05, metavar="MM",
                   help="layer height along the build axis, mm (default 0.05)")
    g.add_argument("--pixel", type=float, default=0.05, metavar="MM",
                   help="pixel size (the printer's pixel pitch with --resolution), mm "
                   "(default 0.05)")
    g.add_argument("--resolution", type=int, nargs=2, default=None, metavar=("NX", "NY"),
                   help="the printer's frame in pixels (width, height); the part is centred "
                   "in it (default: its footprint plus one pixel each side)")
    g.add_argument("--axis", choices=("x", "y", "z"), default="z",
                   help="build direction (default z: tubes upright)")
    g.add_argument("--grey-soft", type=int, default=128, metavar="G",
                   help="pixel value of the soft material, 1..255 (default 128)")
    g.add_argument("--grey-stiff", type=int, default=255, metavar="G",
                   help="pixel value of the stiff material, 1..255, not --grey-soft "
                   "(default 255: full exposure)")
    g.add_argument("--zip", dest="layers_zip", action="store_true",
                   help="also write layers.zip (the PNGs and layers.json); implies --layers")
    p.set_defaults(func=run)


def run(args):
    from ..export import export_pattern

    m = export_pattern(args.pattern, args.output, thickness=args.thickness,
                       formats=args.formats, scale=args.scale, layers=args.layers,
                       layer_height=args.layer_height, pixel=args.pixel, axis=args.axis,
                       resolution=args.resolution, grey_soft=args.grey_soft,
                       grey_stiff=args.grey_stiff, layers_zip=args.layers_zip)
    for name, b in m["bodies"].items():
        print(f"{name:>5}: {b['triangles']:>7d} triangles, volume {b['volume_mm3']:.4g} mm^3, "
              f"watertight {b['watertight']}")
    if "layers" in m:
        L = m["layers"]
        err = ", ".join(f"{k} {v:+.2%}" for k, v in L["voxel_volume_rel_error"].items()
                        if v is not None)
        print(f"layers: {L['n_layers']} x {L['image_size_px'][0]} x {L['image_size_px'][1]} px "
              f"(layer {L['layer_height_mm']:g} mm, pixel {L['pixel_size_mm'][0]:g} mm, axis "
              f"{L['build_axis']}); voxel volume vs body: {err}; overlap {L['overlap_px']} px")
    print(f"stiff volume fraction {m['stiff_volume_fraction']:.3f}; files in {args.output}: "
          f"{', '.join(m['files'])}")
    return 0 if all(b["watertight"] for b in m["bodies"].values() if b["triangles"]) else 1
