"""Printable output: the two-material design as closed solids for multi-material or
grayscale-DLP printing.

    manifest = export.export_pattern("pattern_dir", "print_dir", thickness=1.0)
    manifest = export.export_pattern("pattern_dir", "print_dir", layers=True,  # + DLP layers
                                     layer_height=0.05, pixel=0.05, grey_soft=128)

A pattern (`pattern.npz` from `jaxmorph pattern`: mid-surface mesh in mm and per-element
`phase`, 1 = stiff) is thickened by ±t/2 along the node normals into one closed body per
material (conformal: both share the offset nodes and meet on common side walls) and written as

- `soft.stl`, `stiff.stl`: binary STL, one watertight body each (mm); `shell.stl`: the whole
  thickened shell (their union);
- `pattern.3mf`: both bodies in one 3MF model, each object tied to a base material (`soft` light
  grey, `stiff` dark grey), `unit="millimeter"`;
- `export.json`: volumes, areas, triangle counts, watertightness per body;
- with `layers=True` (`jaxmorph export --layers`), layer images for grayscale-DLP printers:
  `layers/layer_00000.png`, … one 8-bit grayscale PNG per layer from the build plate up, pixel
  value 0 outside the part, `grey_soft` (default 128) in the soft body and `grey_stiff`
  (default 255, full exposure) in the stiff one — a grayscale DLP printer cures less at lower
  intensity, which gives the softer phase — and `layers/layers.json`, the manifest a slicer or
  printer workflow reads: layer height, pixel size, image size, origin (mm), build axis and
  image axes, grey levels, number of layers, per-layer stiff/soft pixel counts, voxel volumes;
  optionally `layers.zip` (`layers_zip=True`, `--zip`) with the PNGs and the manifest.

Layer images: the bodies are sliced on each layer's mid-plane (default layer height 0.05 mm)
and sampled at the pixel centres (default pixel 0.05 mm, or the printer's frame `resolution =
(nx, ny)` pixels at its pitch, part centred) by the even-odd rule along pixel rows. The build
axis is `x`, `y` or `z` (default `z`, the tube axis of jaxmorph's tubes: printed upright; a
closed tube encloses a cavity, so uncured resin stays inside unless a drain hole is added).
Image frame: columns along `+u`, row 0 at `+v`, `(u, v, w)` = `(x, y, z)`, `(y, z, x)` or
`(z, x, y)` for build axis `z`, `x`, `y` (right-handed, seen from `+w`). Conformal bodies give
soft and stiff pixels that never overlap and tile the shell's slice exactly; a layer's pixel
area is within `p · P` of the exact cross-section (`P` its perimeter) and the voxel volume is
within `Σ_k h p P_k` plus the mid-plane sampling error `h · TV(area)` of the bodies' volume.
The image frame's orientation on a particular printer (mirroring, plate origin) is the
printer's convention: check it with one test layer. (The 3MF's grey display colours are only
colours; in the layer images the grey level is the exposure, brighter = stiffer.)

API: `export_pattern`, `read_pattern`; solids `Solid`, `thicken`, `material_bodies`,
`signed_volume`, `is_watertight`; formats `write_stl`, `read_stl`, `weld`, `write_3mf`,
`read_3mf`; layers `write_layers`, `layer_grid`, `LayerGrid`, `slice_solid`, `layer_images`,
`check_grey`.
"""

from ._formats import read_3mf, read_stl, weld, write_3mf, write_stl
from ._layers import LayerGrid, check_grey, layer_grid, layer_images, slice_solid, write_layers
from ._pipeline import FORMATS, MATERIAL_NAMES, export_pattern, read_pattern
from ._solid import Solid, is_watertight, material_bodies, signed_volume, thicken

__all__ = ["read_3mf", "read_stl", "weld", "write_3mf", "write_stl", "FORMATS",
           "MATERIAL_NAMES", "export_pattern", "read_pattern", "Solid", "is_watertight",
           "material_bodies", "signed_volume", "thicken", "LayerGrid", "check_grey",
           "layer_grid", "layer_images", "slice_solid", "write_layers"]
