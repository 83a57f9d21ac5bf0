"""`ud2e interpolate`: shape interpolation in the latent space (supplementary "Applications").

`ud2e interpolate T0 T1 [--source SOURCE] [--steps 5] -o OUT` decodes h(t) = (1 - t) h0 + t h1 for t in
linspace(0, 1, steps), h0 and h1 the global features of T0 and T1, with SOURCE (default T0) as the mesh that
is deformed; each result is placed at the blended centroid (1 - t) c0 + t c1. Writes OUT/interp_00.ply, ...
(the source's faces and vertex order) and OUT/interpolation.png (T0, the frames coloured like the source, T1).
The meshes share units; one factor (that of `ud2e match`, from T0's size) brings them to the network's, and
the frames are written back in the input units.
"""

from __future__ import annotations

import argparse

from ud2e.cli.common import UsageError
from ud2e.cli.latent_common import NetworkFrame, add_common_arguments, check_out, make_out, network_scale, open_model, read_mesh


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("interpolate", help="in-between shapes from (1 - t) h0 + t h1, decoded on a source mesh")
    p.add_argument("t0", help="shape at t = 0")
    p.add_argument("t1", help="shape at t = 1")
    p.add_argument("--source", default=None, help="mesh that is deformed (default: T0)")
    p.add_argument("--steps", type=int, default=5, help="frames, both ends included (>= 2)")
    add_common_arguments(p)
    return p


def run(args: argparse.Namespace) -> int:
    from ud2e.apps.latent import blend_weights, global_embedding, interpolate, prepare_mesh
    from ud2e.mesh.io import save_mesh
    from ud2e.outputs import output_errors
    from ud2e.viz.render import Panel, position_colors, render_panels

    if args.steps < 2:
        raise UsageError(f"--steps must be >= 2, got {args.steps}")
    out = check_out(args)
    ts = blend_weights(args.steps)
    t0_mesh, t0_fixed = read_mesh(args.t0)
    t1_mesh, t1_fixed = read_mesh(args.t1)
    src_mesh, src_fixed = (t0_mesh, t0_fixed) if args.source is None else read_mesh(args.source)
    scale = network_scale(t0_fixed.verts)  # one factor for all meshes: they share units
    model, config, _ = open_model(args)
    frame = NetworkFrame(args.frame, "interpolate")
    rotations = {name: frame.rotation(mesh.verts * scale, mesh.faces, path)
                 for name, mesh, path in (("t0", t0_fixed, args.t0), ("t1", t1_fixed, args.t1))}
    rotations["source"] = (rotations["t0"] if args.source is None
                           else frame.rotation(src_fixed.verts * scale, src_fixed.faces, args.source))

    def prepare(mesh, name):
        return prepare_mesh(frame.turn(mesh.verts * scale, rotations[name]), mesh.faces, config.geometry, seed=args.seed)

    t0, t1 = prepare(t0_fixed, "t0"), prepare(t1_fixed, "t1")
    source = t0 if args.source is None else prepare(src_fixed, "source")
    h0, h1 = global_embedding(model, t0), global_embedding(model, t1)
    decoded = interpolate(model, source, h0, h1, ts, centers=(t0.center, t1.center), targets=(t0, t1))
    frames = [frame.turn_back(f, rotations["source"]) / scale for f in decoded]  # in the source's orientation

    make_out(out)
    width = max(2, len(str(len(frames) - 1)))
    colors = position_colors(src_mesh.verts)
    panels = [Panel(t0_mesh.verts, t0_mesh.faces, position_colors(t0_mesh.verts), "T0")]
    with output_errors(out):
        for i, (t, verts) in enumerate(zip(ts, frames)):
            save_mesh(out / f"interp_{i:0{width}d}.ply", verts, src_mesh.faces)
            panels.append(Panel(verts, src_mesh.faces, colors, f"t = {t:.2f}"))
        panels.append(Panel(t1_mesh.verts, t1_mesh.faces, position_colors(t1_mesh.verts), "T1"))
        render_panels(panels, out / "interpolation.png", panel_size=2.2)
    print(f"wrote {len(frames)} meshes interp_*.ply and {out / 'interpolation.png'}")
    return 0
