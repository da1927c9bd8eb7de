"""The ``debride`` command line: look at the simulated world, and benchmark it.

debride scene  --seed S [--layout random|packed|edge] [--fragments N] [--json]
debride render --seed S --out DIR [--layout ...] [--fragments N] [--bracket left|right]
debride bench world [...]
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from autonomy.config import SimConfig


def _scene_config(args: argparse.Namespace) -> SimConfig:
    base = SimConfig()
    return replace(base, scene=replace(base.scene, fragments=args.fragments, layout=args.layout))


def _add_scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=0, help="scene seed (default 0)")
    p.add_argument("--layout", choices=("random", "packed", "edge"), default="random")
    p.add_argument("--fragments", type=int, default=6, help="number of fragments (default 6, as in the paper)")


def cmd_scene(args: argparse.Namespace) -> int:
    from autonomy.scene import generate_scene

    scene = generate_scene(_scene_config(args).scene, args.seed)
    if args.json:
        print(
            json.dumps(
                {
                    "seed": scene.seed,
                    "receptacle": {"centre_m": scene.receptacle.centre, "size_m": scene.receptacle.size},
                    "fragments": [
                        {
                            "id": f.id,
                            "x_m": f.x,
                            "y_m": f.y,
                            "yaw_rad": f.yaw,
                            "height_m": f.height,
                            "outline_m": f.outline.tolist(),
                        }
                        for f in scene.fragments
                    ],
                }
            )
        )
    else:
        print(scene.describe())
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    import cv2

    from autonomy.sim.world import SimWorld

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    world = SimWorld(_scene_config(args), seed=args.seed)
    if args.bracket:
        world.mount_bracket(args.bracket)
    frame = world.camera.capture()
    for name, img in (("left", frame.left), ("right", frame.right)):
        path = out / f"{name}.png"
        if not cv2.imwrite(str(path), img):
            print(f"error: could not write {path}", file=sys.stderr)
            return 1
        print(f"wrote {path} ({img.shape[1]}x{img.shape[0]})")
    print(world.scene.describe())
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "world":
        from bench.world import main as bench_world

        return bench_world(args.rest)
    raise AssertionError(args.what)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="debride", description="Supervised autonomous debridement on a simulated Raven II."
    )
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("scene", help="print a seeded scene")
    _add_scene_args(s)
    s.add_argument("--json", action="store_true", help="print the scene as JSON")
    s.set_defaults(func=cmd_scene)
    r = sub.add_parser("render", help="write the left and right camera images of a seeded scene")
    _add_scene_args(r)
    r.add_argument("--out", required=True, help="folder for left.png and right.png")
    r.add_argument("--bracket", choices=("left", "right"), help="mount the checkerboard bracket on an arm")
    r.set_defaults(func=cmd_render)
    b = sub.add_parser("bench", help="run a benchmark", add_help=True)
    b.add_argument("what", choices=("world",), help="which benchmark")
    b.add_argument("rest", nargs=argparse.REMAINDER, help="options of the benchmark (see debride bench world --help)")
    b.set_defaults(func=cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "fragments", 0) is not None and getattr(args, "fragments", 0) < 0:
        parser.error("--fragments must be >= 0")
    try:
        return int(args.func(args))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
