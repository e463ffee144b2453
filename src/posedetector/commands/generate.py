"""``posedetector generate``: print-ready marker PNGs and SVG/PDF sheets at an exact size."""

from __future__ import annotations

import argparse

from posedetector import tags
from posedetector.errors import InputError
from posedetector.markers.dictionaries import all_dictionaries, check_id, info, parse_ids


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "generate",
        help="write marker PNGs and print-ready SVG/PDF sheets",
        description=(
            "Write one PNG per marker id and SVG/PDF sheets of all ids. The black square's outer edge is "
            "--size-px in the PNGs and exactly --marker-mm on paper when printed at 100 % (actual size); "
            "each marker has a 1-cell white quiet zone, a label and a 50 mm scale bar to check the print."
        ),
    )
    p.add_argument(
        "--dict", dest="dictionary", metavar="NAME", help="dictionary, e.g. DICT_6X6_250 (see --list)"
    )
    ids = p.add_mutually_exclusive_group()
    ids.add_argument("--id", dest="marker_id", metavar="N", help="one marker id")
    ids.add_argument("--ids", metavar="SPEC", help="several ids, e.g. 0-9,12")
    p.add_argument(
        "--size-px", type=int, default=400, help="PNG: side of the black square in px (default 400)"
    )
    p.add_argument(
        "--marker-mm", type=float, default=50.0, help="sheets: side of the black square in mm (default 50)"
    )
    p.add_argument("--out", default="tags", metavar="DIR", help="output folder (default ./tags)")
    p.add_argument(
        "--format", dest="formats", default=",".join(tags.FORMATS), metavar="LIST",
        help=f"comma-separated subset of {','.join(tags.FORMATS)} (default all)",
    )  # fmt: skip
    p.add_argument("--paper", default="a4", type=str.lower, help="sheet paper: a4 or letter (default a4)")
    p.add_argument("--list", action="store_true", help="print the dictionaries (name, bits, ids) and exit")
    p.set_defaults(func=run)


def _print_table() -> None:
    rows = [(d.name, str(d.bits), str(d.num_ids), d.id_range) for d in all_dictionaries()]
    header = ("name", "bits", "ids", "id range")
    widths = [max(len(r[c]) for r in [header, *rows]) for c in range(4)]
    for r in [header, *rows]:
        print(f"{r[0]:<{widths[0]}}  {r[1]:>{widths[1]}}  {r[2]:>{widths[2]}}  {r[3]}")


def run(args: argparse.Namespace) -> int:
    if args.list:
        _print_table()
        return 0
    if not args.dictionary:
        raise InputError("--dict NAME is required (see `posedetector generate --list`)")
    name = info(args.dictionary).name
    if args.marker_id is not None:
        try:
            marker_ids = [check_id(name, int(args.marker_id))]
        except ValueError:
            raise InputError(f"--id must be a whole number, got {args.marker_id!r}") from None
    elif args.ids is not None:
        marker_ids = parse_ids(args.ids, name)
    else:
        raise InputError(f"give --id N or --ids SPEC (valid ids for {name}: {info(name).id_range})")
    if args.size_px <= 0:
        raise InputError(f"--size-px must be positive, got {args.size_px}")
    if not args.marker_mm > 0:
        raise InputError(f"--marker-mm must be positive, got {args.marker_mm:g}")
    for path in tags.generate(
        name, marker_ids, args.size_px, args.marker_mm, args.out, tags.parse_formats(args.formats), args.paper
    ):
        print(path)
    return 0
