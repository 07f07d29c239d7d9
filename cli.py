"""The ``mocap`` command line.

Each sub-command parses its options, loads the configuration once, calls one ``core``
entry point and reports.  A :class:`~mocap.core.errors.MocapError` (bad input the user can
fix) is printed as a single line and the command exits with status 2; nothing else is
swallowed.  The same ``main(argv)`` serves the console script, ``python -m mocap`` and
Blender's ``-c`` command registration.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .core.errors import MocapError

__all__ = ["main", "build_parser"]


def _add_config_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="TOML", help="configuration file (default: the packaged mocap.toml)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one configuration value (repeatable)")


def _config(args):
    from .core.run.config import load_config

    return load_config(args.config, args.overrides)


def blender_finish(out_dir, outputs=("blend", "glb", "fbx", "bvh")):
    """The ``finish`` hook of :func:`core.run.run.run_take` that bakes the staged poses and
    model into Blender (take.blend / .glb / .fbx / .bvh) with the ``bpy`` module; without
    ``bpy`` it says so and the run's other outputs still land.  Footage with lens
    distortion is undistorted into ``out_dir/footage/`` for the (pinhole) Blender cameras;
    it is written there directly, not staged, because the .blend refers to it by path."""

    def finish(staging: Path, take) -> str:
        try:
            import bpy  # noqa: F401
        except ImportError:
            return "Blender outputs skipped: the bpy module is not importable (pip install bpy==5.0.1)"
        from .addon.headless import bake_take, render_previews, undistort_footage

        footage = undistort_footage(take, Path(out_dir) / "footage")
        res = bake_take(staging, staging / "poses.json", take_dir=take.path,
                        model_path=staging / "model.json", outputs=outputs, footage_dir=footage)
        pics = render_previews(staging / "report", n_cameras=2, n_frames=3)
        return (f"baked {res['frames']} frames with {res['cameras']} cameras into {', '.join(outputs)}; "
                f"{len(pics)} Workbench views over the footage in report/"
                + (f"; undistorted footage for the cameras in {footage}" if footage else ""))
    return finish


# ---------------------------------------------------------------------- commands
def cmd_info(args) -> int:
    from .core.io.take import open_take

    cfg = _config(args)
    take = open_take(args.take, truncate=cfg.take.truncate)
    print(take)
    print(f"  frames: {take.frame_count} at {take.fps:g} frames/s")
    for cam in take.rig:
        c = cam.center
        print(f"  {cam.name:>10}: {cam.width}x{cam.height} px, f = {cam.K[0, 0]:.1f} px, "
              f"centre ({c[0]:+.3f}, {c[1]:+.3f}, {c[2]:+.3f}) m")
    if take.plates:
        print(f"  background plates: {', '.join(sorted(take.plates))}")
    else:
        print("  background plates: none (the silhouette stage estimates one from the take)")
    for w in take.warnings:
        print(f"  warning: {w}")
    return 0


def cmd_convert_calibration(args) -> int:
    from .core.io.calibration import read_calibration, write_toml

    rig = read_calibration(args.input)
    out = write_toml(rig, args.output)
    print(f"wrote {len(rig)} cameras ({', '.join(rig.names)}) to {out}")
    return 0


def cmd_calibrate(args) -> int:
    from .core.calibrate.board import Board, read_board, save_board, write_board
    from .core.calibrate.calibrate_rig import calibrate

    if args.make_board:
        if not Path(args.make_board).exists():
            write_board(Board(), args.make_board)
            print(f"{args.make_board} did not exist: wrote the default board there")
        board = read_board(args.make_board)
        if not args.out:
            raise MocapError("--make-board needs --out board.png (a PDF is written beside it)")
        res = save_board(board, args.out, dpi=args.dpi)
        print(f"wrote {res['png']} ({res['pixels'][0]}x{res['pixels'][1]} px at {args.dpi} dpi)"
              + (f" and {res['pdf']}" if res["pdf"] else "")
              + f": {board.describe()}; printed squares are {res['square_mm_printed']:.2f} mm. Print at "
                f"100 % (actual size), glue flat, measure a square and correct square_m if it differs")
        return 0
    if not args.footage or not args.board or not args.out:
        raise MocapError("mocap calibrate FOOTAGE --board board.toml --out calibration.toml "
                         "(or --make-board board.toml --out board.png)")
    out = Path(args.out)
    report = Path(args.report) if args.report else out.with_name(out.stem + "_report")
    res = calibrate(args.footage, read_board(args.board), out, report_dir=report,
                    floor_frame=args.floor_frame, origin_corner=args.origin_corner,
                    world_from_camera=args.world_from_camera, step=args.step,
                    refine_intrinsics=not args.fixed_intrinsics, k3=args.k3, tangential=args.tangential,
                    min_coverage=args.min_coverage, principal_sd=args.principal_prior,
                    log=None if args.quiet else print)
    print(res.summary())
    print(f"wrote {res.path} and the report {res.report_dir}/ (summary.json, rig.png, detections/)")
    return 0


def cmd_synth(args) -> int:
    from .core.model import synthetic

    spec = synthetic.TakeSpec(
        n_cameras=args.cameras, frames=args.frames, fps=args.fps, stature_m=args.stature,
        build=args.build, body=args.body, motion=args.motion, seed=args.seed, colour=not args.grey,
        plates=not args.no_plates)
    out = synthetic.make_take(args.out, spec, progress=not args.quiet)
    print(f"synthetic take written to {out}")
    return 0


def cmd_acquire(args) -> int:
    from .core.run.run import acquire_to, tqdm_progress

    cfg = _config(args)
    acq, _ = acquire_to(args.take, args.out, cfg,
                        progress=None if args.quiet else tqdm_progress(f"mocap acquire {Path(args.take).name}"))
    print(acq.summary())
    info = json.loads((Path(args.out) / "acquisition.json").read_text())
    if (info.get("bone_lengths") or {}).get("message"):
        print(info["bone_lengths"]["message"])
    if info.get("refinement"):
        if (info["refinement"].get("background") or {}).get("line"):
            print(info["refinement"]["background"]["line"])
        print(info["refinement"]["line"])
    names = sorted(p.name + ("/" if p.is_dir() else "") for p in Path(args.out).iterdir())
    print(f"written to {Path(args.out).resolve()}: {', '.join(names)}")
    return 0


def cmd_track(args) -> int:
    from .core.run.takes import track_take

    cfg = _config(args)
    res = track_take(args.take, args.model, args.out, cfg, progress=not args.quiet)
    print(res.summary() if hasattr(res, "summary") else res)
    print(f"written to {Path(args.out).resolve()}: joints.csv, joints.trc, poses.json, report/")
    return 0


def cmd_run(args) -> int:
    from .core.run.run import run_take, tqdm_progress

    cfg = _config(args)
    res = run_take(args.take, args.out, cfg, model_path=args.model, background_from=args.background_from,
                   finish=None if args.no_blender else blender_finish(args.out), resume=args.resume,
                   chunk_frames=args.chunk_frames,
                   progress=None if args.quiet else tqdm_progress(f"mocap run {Path(args.take).name}"))
    print(res.text())
    return 0


def cmd_batch(args) -> int:
    from .core.run.batch import run_batch, take_task
    from .core.io.joints import atomic_write_text

    cfg = _config(args)
    rep = run_batch(args.takes, args.out, task=None if args.frames_only else take_task, config=cfg,
                    scheduler=args.scheduler, n_workers=args.workers, retries=args.retries,
                    resume=args.resume, fan_out=args.fan_out, progress=not args.quiet)
    print(rep.summary())
    atomic_write_text(Path(args.out) / "batch_report.json", json.dumps(rep.to_dict(), indent=1))
    for o in rep.failed:
        print(f"mocap: error: {o.take}: {o.message}", file=sys.stderr)
    return rep.exit_code


def cmd_demo(args) -> int:
    from .core.run.demo import run_demo

    cfg = _config(args)
    summary = run_demo(args.take, args.out, cfg, progress=not args.quiet, background_from=args.background_from)
    print(summary)
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mocap", description="Markerless motion capture from calibrated multi-camera video.")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("info", help="describe a take: cameras, frames, plates, warnings")
    p.add_argument("take", help="take folder")
    _add_config_options(p)
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("convert-calibration", help="convert a calibration (.qca.txt, .toml, OpenCV .yml/.xml) to calibration.toml")
    p.add_argument("input")
    p.add_argument("output")
    p.set_defaults(func=cmd_convert_calibration)

    p = sub.add_parser("calibrate", help="calibrate the rig from synchronised footage of a ChArUco board (calibration.toml)",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="filming the board (the README's capture protocol):\n"
                              "  1. lay it flat on the floor where several cameras see it, then slide it a\n"
                              "     metre or two to two other places on the floor, a moment at each\n"
                              "     (--floor-frame N1 N2 N3; the world origin is the first's corner);\n"
                              "  2. walk to each camera in turn and hold the board facing it, close enough\n"
                              "     that it spans about half of the image height, and sweep it over the\n"
                              "     whole image (centre, edges, corners), tilted 20-45 degrees each way;\n"
                              "  3. wave it slowly through the middle of the volume, turning round, so that\n"
                              "     neighbouring cameras see it at the same time.\n"
                              "  Keep the board moving and film long enough: with 648x484 cameras 300 frames\n"
                              "  hold each camera centre to about +-8 mm, 1200 frames to +-4 mm (the report\n"
                              "  gives each camera's own figure).")
    p.add_argument("footage", nargs="?", metavar="FOOTAGE",
                   help="folder with videos/<camera>.mp4 or images/<camera>/000000.png of the board")
    p.add_argument("--board", metavar="BOARD_TOML", help="the board file (type, squares_x, squares_y, square_m, marker_m, dictionary)")
    p.add_argument("--out", metavar="PATH", help="calibration.toml to write (with --make-board: the board PNG)")
    p.add_argument("--report", metavar="DIR", help="report folder (default: <out>_report beside --out)")
    p.add_argument("--floor-frame", type=int, nargs="+", metavar="N",
                   help="world frame from frame N, where the board lies on the floor (Z up, metres); "
                        "several frames with the board at different places on the floor: Z is the normal "
                        "of the plane through all of them (steadier), the origin the first one's corner")
    p.add_argument("--origin-corner", type=int, default=0, metavar="ID",
                   help="inner corner id at the world origin with --floor-frame (default 0)")
    p.add_argument("--world-from-camera", metavar="NAME", help="world frame = this camera's (default: the first camera)")
    p.add_argument("--step", type=int, default=1, metavar="N", help="use every N-th frame")
    p.add_argument("--k3", action="store_true", help="also estimate the k3 radial distortion term")
    p.add_argument("--tangential", action="store_true", help="also estimate tangential distortion p1 p2 (held at 0 by default)")
    p.add_argument("--fixed-intrinsics", action="store_true", help="keep each camera's own lens calibration in the bundle adjustment")
    p.add_argument("--min-coverage", type=float, default=0.25, metavar="F",
                   help="warn about a camera whose board corners cover less than this fraction of its image "
                        "(its distortion is poorly determined; default 0.25)")
    p.add_argument("--principal-prior", type=float, metavar="F",
                   help="hold each principal point near its image centre, with a standard deviation of F "
                        "times the image diagonal (e.g. 0.01; for footage that covers the images poorly)")
    p.add_argument("--make-board", metavar="BOARD_TOML", help="write a printable board (PNG and PDF) for this board file to --out")
    p.add_argument("--dpi", type=int, default=300, help="resolution of --make-board (default 300)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("synth", help="render a synthetic take with ground truth")
    p.add_argument("out", help="output take folder")
    p.add_argument("--frames", type=int, default=90)
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--cameras", type=int, default=8)
    p.add_argument("--stature", type=float, default=1.75, help="subject stature in metres")
    p.add_argument("--build", type=float, default=1.0, help="girth factor (0.85 thin .. 1.25 heavy)")
    p.add_argument("--body", choices=("superquadric", "capsules"), default="superquadric",
                   help="'capsules': a body outside the model family (rounded-box limbs, loose shirt)")
    from .core.model.synthetic import MOTIONS

    p.add_argument("--motion", choices=MOTIONS, default="exercise",
                   help="rom: limbs apart, turning on the spot (a range-of-motion start, good key frames)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--grey", action="store_true", help="grey images (as in the paper) instead of colour")
    p.add_argument("--no-plates", action="store_true", help="write no background plates")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_synth)

    from .addon.headless import add_bake_arguments, run_bake  # imports no bpy until it runs

    p = sub.add_parser("bake", help="bake a poses.json into Blender: take.blend, .glb, .fbx, .bvh "
                       "(--target RIG.blend --map MAP: also retargeted onto your character)")
    add_bake_arguments(p)
    p.set_defaults(func=run_bake)

    p = sub.add_parser("acquire", help="acquire the subject's body model from key frames of a take (model.json)")
    p.add_argument("take")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--quiet", action="store_true")
    _add_config_options(p)
    p.set_defaults(func=cmd_acquire)

    p = sub.add_parser("track", help="track a take with a body model: joints.csv, joints.trc, poses.json, report/")
    p.add_argument("take")
    p.add_argument("--model", required=True, metavar="MODEL_JSON")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--quiet", action="store_true")
    _add_config_options(p)
    p.set_defaults(func=cmd_track)

    p = sub.add_parser("run", help="a take from footage to model, tracked poses, joints and Blender files")
    p.add_argument("take")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--model", metavar="MODEL_JSON", help="use this body model instead of acquiring one")
    p.add_argument("--background-from", action="append", default=[], metavar="TAKE",
                   help="another take of the same rig to estimate the background from (when there are no plates)")
    p.add_argument("--no-blender", action="store_true", help="skip take.blend/.glb/.fbx/.bvh")
    p.add_argument("--resume", action="store_true",
                   help="continue a killed run from DIR/.checkpoint (the same take and settings only)")
    p.add_argument("--chunk-frames", type=int, default=30, metavar="N",
                   help="frames per checkpointed chunk (tracking restarts from the chunk before)")
    p.add_argument("--quiet", action="store_true")
    _add_config_options(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("batch", help="many takes on a Dask cluster (local by default): DIR/<take>/ each")
    p.add_argument("takes", nargs="+", metavar="TAKE")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler (tcp://host:8786); default: a local cluster")
    p.add_argument("--workers", type=int, default=None, help="local cluster worker processes (default: one per core)")
    p.add_argument("--retries", type=int, default=2, help="retries of a take whose worker died or that hit an unexpected error")
    p.add_argument("--resume", action="store_true", help="continue interrupted takes from their checkpoints")
    p.add_argument("--fan-out", action="store_true", help="split each take's per-frame stages over the workers (with --frames-only)")
    p.add_argument("--frames-only", action="store_true",
                   help="only silhouettes, hull and bottom-up per frame (DIR/<take>/frames.json), no model or tracking")
    p.add_argument("--quiet", action="store_true")
    _add_config_options(p)
    p.set_defaults(func=cmd_batch)

    p = sub.add_parser("demo", help="run the pipeline as far as it exists on a take")
    p.add_argument("take")
    p.add_argument("--out", required=True)
    p.add_argument("--background-from", action="append", default=[], metavar="TAKE",
                   help="another take of the same rig to estimate the background from (when there are no plates)")
    p.add_argument("--quiet", action="store_true")
    _add_config_options(p)
    p.set_defaults(func=cmd_demo)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except MocapError as exc:
        print(f"mocap: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mocap: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
