"""The ``harvest`` command: parse arguments, call the library, print. Nothing else lives here.

Exit codes: 0 success; 1 an unexpected internal error; 2 bad usage or input that yielded nothing
(an error line names the file and the problem).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from harvest import __version__

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_BAD_INPUT = 2


def _taxonomy(args):
    from harvest.classes import load_taxonomy

    return load_taxonomy(args.classes)


def cmd_demo(args) -> int:
    from harvest.demo import run_demo

    taxonomy = _taxonomy(args)
    result = run_demo(args.out, taxonomy, threshold=args.merge_threshold, seed=args.seed)
    m = result.merged
    print(
        f"scene: {result.scene.n_objects} objects, {len(result.scene.boxes)} raw predictions at conf >= 0.1"
    )
    print(
        f"merge (IoS >= {args.merge_threshold}): {len(result.scene.boxes)} raw -> {len(m)} merged boxes, "
        f"{int(m.flagged.sum())} flagged for review (a protected class met another class)"
    )
    for cls, score, size in zip(m.class_ids.tolist(), m.scores.tolist(), m.sizes.tolist(), strict=True):
        print(f"  {taxonomy.name(cls):<16} {score:.2f}  from {size} raw box{'es' if size != 1 else ''}")
    print(f"picture: {result.path.resolve()}  (raw boxes red, merged green)")
    print("next: open the picture; `harvest merge --help` merges your own YOLO prediction files; `make test`.")
    return EXIT_OK


def cmd_merge(args) -> int:
    from harvest.merge_files import merge_prediction_files

    taxonomy = _taxonomy(args)
    protected = () if args.no_protect else taxonomy.protected_ids
    report = merge_prediction_files(
        [Path(p) for p in args.files],
        Path(args.out),
        threshold=args.merge_threshold,
        metric=args.metric,
        protected=protected,
        progress=not args.quiet,
    )
    for problem in report.problems:
        print(f"error: {problem}", file=sys.stderr)
    print(
        f"merged {report.files} file(s): {report.raw} raw -> {report.merged} merged boxes"
        f" ({report.skipped} skipped), written to {Path(args.out).resolve()}"
    )
    if args.strict and report.skipped:
        return EXIT_BAD_INPUT
    return EXIT_OK if report.files else EXIT_BAD_INPUT


def cmd_classes(args) -> int:
    taxonomy = _taxonomy(args)
    if args.json:
        print(json.dumps([
            {"id": c.id, "name": c.name, "protected": c.protected, "colour": c.colour, "aliases": list(c.aliases)}
            for c in taxonomy.classes
        ], indent=2))
        return EXIT_OK
    for c in taxonomy.classes:
        flag = " (protected)" if c.protected else ""
        print(f"{c.id}  {c.name}{flag}  aliases: {', '.join(c.aliases) or '-'}")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="harvest",
        description=(
            "Close the data loop for UAV detection of objects on water: merge the duplicate boxes a "
            "low-confidence detector fires, review them, export YOLO datasets, retrain."
        ),
        epilog="Run `harvest COMMAND --help` for the options of a command.",
    )
    parser.add_argument("--version", action="version", version=f"harvest {__version__}")
    parser.add_argument("--classes", metavar="YAML", help="taxonomy file (default: labels/classes.yaml)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    demo = sub.add_parser(
        "demo",
        help="merge the predictions of a generated water scene and draw them (raw red, merged green)",
        description="Generate a water scene with boats, a ship, buoys, swimmers and garbage, simulate what a "
        "detector at conf 0.1 fires on it, run the merge filter and write a PNG of the result.",
    )
    demo.add_argument("--out", default="datasets/demo/merge_demo.png", help="PNG to write (default: %(default)s)")
    demo.add_argument("--seed", type=int, default=7, help="scene seed (default: %(default)s)")
    _merge_options(demo)
    demo.set_defaults(func=cmd_demo)

    merge = sub.add_parser(
        "merge",
        help="merge YOLO prediction .txt files (class cx cy w h conf) into one box per object",
        description="Read Ultralytics prediction files (predict save_txt=True save_conf=True), merge the boxes "
        "of each file with the post-processing filter and write the merged files under --out with the same "
        "names. Files that cannot be read are reported and skipped; the others are still merged.",
    )
    merge.add_argument("files", nargs="+", metavar="FILE", help="prediction .txt files (or folders of them)")
    merge.add_argument("--out", required=True, metavar="DIR", help="folder for the merged files")
    merge.add_argument("--no-protect", action="store_true", help="let boxes of protected classes be swallowed too")
    merge.add_argument("--strict", action="store_true", help="exit 2 if any file was skipped")
    merge.add_argument("--quiet", action="store_true", help="no progress bar")
    _merge_options(merge)
    merge.set_defaults(func=cmd_merge)

    classes = sub.add_parser("classes", help="list the taxonomy: ids, names, aliases, protected classes")
    classes.add_argument("--json", action="store_true", help="machine-readable output")
    classes.set_defaults(func=cmd_classes)
    return parser


def _merge_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--merge-threshold", type=_unit_interval, default=0.8,
        help="overlap at which two boxes are one object, in (0, 1] (default: %(default)s)",
    )
    if p.prog.endswith("merge"):
        p.add_argument(
            "--metric", choices=["ios", "both", "iou"], default="ios",
            help="overlap: intersection over the smaller box (ios), over the larger (both), or IoU (default: %(default)s)",
        )


def _unit_interval(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in (0, 1], got {value}")
    return value


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    from harvest.classes import TaxonomyError

    try:
        return args.func(args)
    except TaxonomyError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `harvest ... | head`: the reader left, which is not an error
        sys.stderr.close()
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
