"""``dualwarp scenes {build,list,import,show,gallery}``."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

COLLISION_COLOURS = [
    (0.90, 0.30, 0.25),
    (0.25, 0.60, 0.90),
    (0.35, 0.80, 0.35),
    (0.95, 0.75, 0.20),
    (0.65, 0.40, 0.85),
    (0.20, 0.80, 0.80),
]


def register(subparsers) -> None:
    """Add the ``scenes`` command and its subcommands."""
    parser = subparsers.add_parser("scenes", help="build, list, import and show object assets")
    parser.set_defaults(func=lambda args: parser.print_help() or 0)
    sub = parser.add_subparsers(dest="scenes_command", metavar="SUBCOMMAND")

    def add(name: str, help_text: str, func):
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.add_argument(
            "--catalog",
            type=Path,
            default=None,
            help="catalog file (default: the repo's scenes/catalog.json)",
        )
        p.set_defaults(func=func)
        return p

    p = add("build", "regenerate the default procedural assets and the catalog (deterministic)", _build)
    p.add_argument("--count", type=int, default=None,
                   help="instances per category (default: dualwarp.scenes.catalog.DEFAULT_COUNT, 24)")
    p.add_argument(
        "--category", action="append", default=None, help="rebuild only this category (repeatable)"
    )

    p = add("list", "print the 15 categories with their per-task split and shape counts", _list)
    p.add_argument("--assets", action="store_true",
                   help="list every asset instead: its name, category, shape split and, per task, the "
                        "split it is in (train, test_shapes, test_categories or -)")

    p = add(
        "import", "import a mesh file (OBJ/STL/PLY/GLB) or a PartNet-Mobility folder as an asset", _import
    )
    p.add_argument("path", type=Path, help="mesh file, or folder with mobility.urdf")
    p.add_argument("--category", default=None, help="category slug or title (default: imported)")
    p.add_argument(
        "--size", type=float, default=None, help="target largest extent [m] (default: keep units as m)"
    )
    p.add_argument("--name", default=None, help="asset name (default: from the file name)")
    p.add_argument("--split", default="train", choices=["train", "test"], help="shape split (default train)")
    weight = p.add_mutually_exclusive_group()
    weight.add_argument(
        "--mass", type=float, default=None,
        help="mass [kg] (default: the density times the volume of the scaled geometry)",
    )
    weight.add_argument(
        "--density", type=float, default=None, metavar="KG_PER_M3",
        help="density [kg/m^3] the mass is derived with (default: the category's typical density, "
             "that of its procedural instances; their median for a category of your own)",
    )
    p.add_argument(
        "--task-split", action="append", type=task_split, default=[], dest="task_splits",
        metavar="TASK=train|test",
        help="add the category to TASK's train or test categories in the catalog (repeatable); a "
             "category no task lists is never collected, trained or evaluated on",
    )
    p.add_argument("--mu", type=float, default=None, help="friction coefficient (default: the category's)")
    p.add_argument(
        "--up", choices=["z", "y"], default=None, help="the file's up axis (default: y for glTF, else z)"
    )
    p.add_argument("--repair", action="store_true", help="accept non-watertight meshes (closed by CoACD)")

    p = add("show", "write a rerun recording (.rrd) or a PNG of one asset", _show)
    p.add_argument("name", help="asset name (see `dualwarp scenes list --assets`)")
    p.add_argument("--out", type=Path, default=None, help="output file (default: NAME.rrd or NAME.png)")
    p.add_argument("--png", action="store_true", help="write a PNG instead of a rerun recording")

    p = add(
        "check",
        "drop every asset onto the ground in the trial solver and report any that do not rest",
        _check,
    )
    p.add_argument("--device", default=None, help="Warp device, e.g. cpu or cuda:0 (default: Warp's default)")
    p.add_argument("--seconds", type=float, default=2.0, help="simulated time [s] (default 2)")
    p.add_argument("--drop", type=float, default=0.03, help="drop height [m] (default 0.03)")

    p = add("gallery", "render one instance per category into a PNG", _gallery)
    p.add_argument(
        "--out", type=Path, default=Path("docs/gallery.png"), help="output PNG (default docs/gallery.png)"
    )
    p.add_argument("--seed", type=int, default=0, help="which instance of each category (default 0)")


def _build(args) -> int:
    from dualwarp.scenes.catalog import DEFAULT_COUNT, build_default

    start = time.perf_counter()
    catalog = build_default(
        args.catalog,
        count=args.count or DEFAULT_COUNT,
        categories=args.category,
        progress=sys.stderr.isatty(),
    )
    size = sum(e.path.stat().st_size for e in catalog.entries)
    print(
        f"wrote {len(catalog.entries)} assets ({size / 1e6:.1f} MB) and {catalog.path} "
        f"in {time.perf_counter() - start:.1f} s"
    )
    return 0


def format_list(catalog) -> str:
    """The table printed by ``dualwarp scenes list``."""
    from dualwarp.scenes.categories import CATEGORIES
    from dualwarp.tasks import TASKS

    counts = catalog.category_counts()
    header = (
        f"{'category':<13}" + "".join(f"{t:<12}" for t in TASKS) + f"{'shapes':>7} {'train':>6} {'test':>5}"
    )
    lines = [header, "-" * len(header)]
    extra = [c for c in counts if c not in CATEGORIES]
    for slug in [*CATEGORIES, *extra]:
        title = CATEGORIES[slug].title if slug in CATEGORIES else slug
        cells = []
        for task in TASKS:
            split = catalog.categories(task)
            cells.append("train" if slug in split["train"] else "test" if slug in split["test"] else "-")
        c = counts.get(slug, {"train": 0, "test": 0})
        lines.append(
            f"{title:<13}"
            + "".join(f"{x:<12}" for x in cells)
            + f"{c['train'] + c['test']:>7} {c['train']:>6} {c['test']:>5}"
        )
    lines.append("-" * len(header))
    lines.append(f"{len(catalog.entries)} assets in {catalog.path}")
    lines.append("train = train category (its shapes split train/test 3:1), test = unseen test category")
    lines.append("`dualwarp scenes list --assets` lists every asset by name")
    return "\n".join(lines)


def asset_task_split(catalog, entry, task: str) -> str:
    """The evaluation split (``catalog.SPLITS``) that ``task`` draws ``entry`` from, or "-"."""
    split = catalog.categories(task)
    if entry.category in split["train"]:
        return "train" if entry.split == "train" else "test_shapes"
    return "test_categories" if entry.category in split["test"] else "-"


def format_assets(catalog) -> str:
    """The table printed by ``dualwarp scenes list --assets``: one asset a line."""
    from dualwarp.tasks import TASKS

    width = max([len("name"), *(len(e.name) for e in catalog.entries)]) + 2
    cat_width = max([len("category"), *(len(e.category) for e in catalog.entries)]) + 2
    header = f"{'name':<{width}}{'category':<{cat_width}}{'shape':<7}" + "".join(f"{t:<17}" for t in TASKS)
    lines = [header.rstrip(), "-" * len(header.rstrip())]
    for e in catalog.entries:
        cells = "".join(f"{asset_task_split(catalog, e, t):<17}" for t in TASKS)
        lines.append(f"{e.name:<{width}}{e.category:<{cat_width}}{e.split:<7}{cells}".rstrip())
    lines.append("-" * len(header.rstrip()))
    lines.append(f"{len(catalog.entries)} assets in {catalog.path}")
    lines.append("shape: the asset's shape split; per task: the split that draws it: train; test_shapes,")
    lines.append("held-out shapes of a train category; test_categories, an unseen category; -, unused")
    return "\n".join(lines)


def _list(args) -> int:
    from dualwarp.scenes.catalog import Catalog

    catalog = Catalog.load(args.catalog)
    print(format_assets(catalog) if args.assets else format_list(catalog))
    return 0


def task_split(text: str) -> tuple[str, str]:
    """``--task-split TASK=train|test`` as ``(task, split)``."""
    from dualwarp.tasks import task_names

    task, eq, split = text.partition("=")
    task, split = task.strip(), split.strip()
    if not eq or split not in ("train", "test"):
        raise argparse.ArgumentTypeError(f"expected TASK=train or TASK=test, got {text!r}")
    if task not in task_names():
        raise argparse.ArgumentTypeError(f"unknown task {task!r} in {text!r}; expected one of {task_names()}")
    return task, split


def task_splits_of(pairs: list[tuple[str, str]]) -> dict[str, str]:
    """The ``task_splits`` of repeated ``--task-split`` options; ValueError for a task given twice
    with different splits."""
    out: dict[str, str] = {}
    for task, split in pairs:
        if out.setdefault(task, split) != split:
            raise ValueError(f"--task-split gives task {task!r} both {out[task]!r} and {split!r}")
    return out


def import_line(result) -> str:
    """The line ``dualwarp scenes import`` prints for an :class:`~dualwarp.scenes.importers.ImportResult`."""
    e = result.entry
    tasks = (", ".join(f"{t} {s}" for t, s in result.task_splits.items()) if result.task_splits
             else "none (--task-split TASK=train|test adds the category to one)")
    return (
        f"imported {e.name} ({e.category}, {result.part_count} convex parts, extents "
        f"{' x '.join(f'{v:.3f}' for v in e.extents)} m, {e.mass:.3g} kg: volume {result.volume:.4g} m^3 "
        f"at {result.density:.4g} kg/m^3; tasks {tasks}) -> {e.path}; catalog {result.catalog}"
    )


def _import(args) -> int:
    import warnings

    from dualwarp.scenes.importers import MeshImportError, import_asset

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", UserWarning)
            result = import_asset(
                args.path,
                catalog=args.catalog,
                category=args.category,
                name=args.name,
                size=args.size,
                split=args.split,
                mass=args.mass,
                density=args.density,
                mu=args.mu,
                up=args.up,
                repair=args.repair,
                task_splits=task_splits_of(args.task_splits),
            )
    except (MeshImportError, ValueError, FileNotFoundError) as exc:
        print(f"dualwarp scenes import: error: {exc}", file=sys.stderr)
        return 2
    for w in caught:
        print(f"dualwarp scenes import: warning: {w.message}", file=sys.stderr)
    print(import_line(result))
    return 0


def write_rrd(path_usda: Path, out: Path, *, name: str) -> Path:
    """A rerun recording of one asset: its render mesh and its collision parts (one entity each)."""
    import numpy as np
    import rerun as rr

    from dualwarp.scenes.geometry import mesh_buffers
    from dualwarp.scenes.render import asset_color
    from dualwarp.scenes.usd import read_asset_info, read_collision_parts, read_render_mesh

    def mesh3d(mesh, rgba):
        vertices, faces, normals = mesh_buffers(mesh)
        return rr.Mesh3D(vertex_positions=vertices, triangle_indices=faces, vertex_normals=normals,
                         albedo_factor=rgba)

    rec = rr.RecordingStream("dualwarp_scenes")
    out.parent.mkdir(parents=True, exist_ok=True)
    rec.save(str(out))
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    mesh = read_render_mesh(path_usda)
    color = (np.array(asset_color(path_usda)) * 255).astype(np.uint8)
    rec.log(f"{name}/render", mesh3d(mesh, [*color.tolist(), 255]), static=True)
    for i, part in enumerate(read_collision_parts(path_usda, sections=24)):
        c = (np.array(COLLISION_COLOURS[i % len(COLLISION_COLOURS)]) * 255).astype(np.uint8)
        rec.log(f"{name}/collision/part_{i:02d}", mesh3d(part, [*c.tolist(), 160]), static=True)
    info = read_asset_info(path_usda)
    rec.log(
        f"{name}/info", rr.TextDocument("\n".join(f"{k}: {v}" for k, v in sorted(info.items()))), static=True
    )
    rec.flush()
    rec.disconnect()
    return out


def _show(args) -> int:
    from dualwarp.scenes.catalog import Catalog
    from dualwarp.scenes.render import render_assets

    catalog = Catalog.load(args.catalog)
    try:
        entry = catalog.entry(args.name)
    except KeyError as exc:
        print(f"dualwarp scenes show: error: {exc.args[0]} (`dualwarp scenes list --assets` lists the names)",
              file=sys.stderr)
        return 2
    if args.png:
        out = args.out or Path(f"{entry.name}.png")
        render_assets([entry.path], out, titles=[f"{entry.name} ({entry.category})"], tile=5.0)
    else:
        out = write_rrd(entry.path, args.out or Path(f"{entry.name}.rrd"), name=entry.name)
    print(f"wrote {out}")
    return 0


def _check(args) -> int:
    import numpy as np

    from dualwarp.scenes.catalog import Catalog
    from dualwarp.sim.settle import settle_assets

    entries = Catalog.load(args.catalog).entries
    start = time.perf_counter()
    report = settle_assets(
        [e.path for e in entries],
        names=[e.name for e in entries],
        drop=args.drop,
        seconds=args.seconds,
        device=args.device,
    )
    failures = report.failures()
    print(
        f"{len(entries)} assets, {args.seconds:g} s simulated in {time.perf_counter() - start:.1f} s: "
        f"max |v| {report.speed.max():.4f} m/s, max |w| {report.spin.max():.4f} rad/s, deepest point "
        f"{report.lowest.min() * 1e3:.2f} mm, max tilt {np.degrees(report.tilt.max()):.2f} deg"
    )
    for line in failures:
        print("  NOT AT REST:", line)
    return 1 if failures else 0


def gallery_entries(catalog, seed: int = 0) -> list:
    """One procedural entry per category (instance ``seed``, else the first), in the paper's order."""
    from dualwarp.scenes.categories import CATEGORIES

    picked = []
    for slug in CATEGORIES:
        cands = [e for e in catalog.entries if e.category == slug and e.source == "procedural"]
        if not cands:
            continue
        exact = [e for e in cands if e.seed == seed]
        picked.append(exact[0] if exact else cands[0])
    return picked


def _gallery(args) -> int:
    from dualwarp.scenes.catalog import Catalog
    from dualwarp.scenes.categories import CATEGORIES
    from dualwarp.scenes.render import render_assets

    catalog = Catalog.load(args.catalog)
    entries = gallery_entries(catalog, args.seed)
    if not entries:
        print("dualwarp scenes gallery: error: the catalog has no procedural assets", file=sys.stderr)
        return 2
    titles = [CATEGORIES[e.category].title for e in entries]
    out = render_assets([e.path for e in entries], args.out, titles=titles, columns=5, tile=2.6)
    print(f"wrote {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run ``scenes`` directly (``python -m dualwarp.cli.scenes ...``)."""
    parser = argparse.ArgumentParser(prog="dualwarp")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["scenes", *(sys.argv[1:] if argv is None else argv)])
    return int(args.func(args) or 0)


if __name__ == "__main__":
    from dualwarp.warp_interop import quiet_warp

    quiet_warp()  # DUALWARP_VERBOSE=1 keeps Warp's banner and module lines
    sys.exit(main())
