"""`ud2e transfer`: human pose transfer in the latent space (section 4.6).

Given body A in two poses (A0, A1) and body B in A0's pose (B0), decodes h1' = h1 - h0 + h0' with B0 as the
source and writes OUT/B1.ply (B0's full-resolution vertices deformed, with B0's faces and vertex order) and
OUT/transfer.png (A0, A1, B0, B1; B1 coloured like B0, so corresponding points share a colour). The three
meshes share units; one factor (that of `ud2e match`, from A0's size) brings them to the network's, and B1
is written back in the input units.
"""

from __future__ import annotations

import argparse

from ud2e.cli.latent_common import (NetworkFrame, add_common_arguments, check_out, make_out, network_scale, open_model,
                                   read_mesh)


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("transfer", help="pose transfer: B1 = B0 moved as A0 -> A1, via h1 - h0 + h0'")
    p.add_argument("a0", help="body A in the shared pose")
    p.add_argument("a1", help="body A in the pose to transfer")
    p.add_argument("b0", help="body B in the shared pose (the mesh that is deformed)")
    add_common_arguments(p)
    return p


def run(args: argparse.Namespace) -> int:
    from ud2e.apps.latent import prepare_mesh, transfer_pose
    from ud2e.mesh.io import save_mesh
    from ud2e.outputs import output_errors
    from ud2e.viz.render import Panel, position_colors, render_panels

    out = check_out(args)
    meshes = [read_mesh(path) for path in (args.a0, args.a1, args.b0)]
    scale = network_scale(meshes[0][1].verts)  # one factor for all three: they share units
    model, config, _ = open_model(args)
    frame = NetworkFrame(args.frame, "transfer")
    rotations = [frame.rotation(fixed.verts * scale, fixed.faces, path)
                 for (_, fixed), path in zip(meshes, (args.a0, args.a1, args.b0))]
    a0, a1, b0 = (
        prepare_mesh(frame.turn(fixed.verts * scale, rot), fixed.faces, config.geometry, seed=args.seed)
        for (_, fixed), rot in zip(meshes, rotations)
    )
    b1 = frame.turn_back(transfer_pose(model, a0, a1, b0), rotations[2]) / scale  # in B0's own orientation

    make_out(out)
    b0_mesh = meshes[2][0]
    with output_errors(out):
        save_mesh(out / "B1.ply", b1, b0_mesh.faces)
    panels = [
        Panel(mesh.verts, mesh.faces, position_colors(mesh.verts), title)
        for (mesh, _), title in zip(meshes, ("A0", "A1", "B0"))
    ]
    panels.append(Panel(b1, b0_mesh.faces, position_colors(b0_mesh.verts), "B1 = h1 - h0 + h0'"))
    with output_errors(out):
        render_panels(panels, out / "transfer.png", panel_size=2.5)
    print(f"wrote {out / 'B1.ply'} ({len(b1)} vertices) and {out / 'transfer.png'}")
    return 0
