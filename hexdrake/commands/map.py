"""Saved maps from the command line: `hexdrake map show FILE` prints what a map file holds (and with
--png draws it), `hexdrake map convert FILE OUT` writes it as a picture (.png), as a map file
(.hxmap / .npz, the format of the Meshcat "Save map" button and ElevationMap.save) or, with
--dense, as the plain DenseLayers arrays (elevation, variance, cell_class, cost, origin,
resolution). FILE is a map file (explore --out's map.npz, the Meshcat button's map_t*.hxmap) or
such dense arrays.
"""

import argparse
import sys
import zipfile
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="map_command", metavar="ACTION", required=True)
    show = sub.add_parser("show", help="print what a map file holds", description=__doc__)
    show.add_argument("file", help="a map file (.hxmap / .npz) or dense arrays (.npz)")
    show.add_argument("--png", default=None, help="also draw it to this PNG file")
    conv = sub.add_parser("convert", help="write a map as .png, a map file or dense arrays")
    conv.add_argument("file", help="a map file (.hxmap / .npz) or dense arrays (.npz)")
    conv.add_argument("out", help="output: .png (picture), .hxmap or .npz (map file)")
    conv.add_argument(
        "--dense", action="store_true", help="write the DenseLayers arrays (.npz) instead"
    )


class MapInput:
    """A map read from a file: the ElevationMap when it is a map file, the dense layers always."""

    def __init__(self, path: Path):
        from hexdrake.mapping.elevation_map import ElevationMap
        from hexdrake.mapping.mapfile import DENSE_MEMBERS, MAGIC, load_dense_layers

        self.path = path
        if not path.is_file():
            raise FileNotFoundError(f"no such map file: {path}")
        try:
            with zipfile.ZipFile(path) as zf:
                names = {n.removesuffix(".npy") for n in zf.namelist()}
        except zipfile.BadZipFile:
            raise ValueError(f"{path}: not a map file (not an .npz archive)") from None
        if "magic" in names:  # the tiled map file (ElevationMap.save, the Meshcat button)
            self.map = ElevationMap.load(path)
            self.kind = f"{MAGIC} v{ElevationMap.FILE_VERSION} ({self.map.tile_count} tiles)"
            self.layers = self.map.dense_all()
            self.waypoints = self.map.waypoints
            self.time = self.map.time
        elif set(DENSE_MEMBERS) <= names:
            self.map = None
            self.kind = "dense layers (DenseLayers arrays)"
            self.layers = load_dense_layers(path)
            self.waypoints = None
            self.time = None
        else:
            raise ValueError(
                f"{path}: neither a map file (no 'magic' member) nor dense layers "
                f"(needs {', '.join(DENSE_MEMBERS)}); it holds {', '.join(sorted(names))}"
            )


def describe(m: MapInput) -> str:
    import numpy as np

    from hexdrake.mapping.layers import CellClass

    L = m.layers
    x0, y0 = L.origin
    ni, nj = L.shape
    r = L.resolution
    counts = np.bincount(np.asarray(L.cell_class).ravel(), minlength=len(CellClass))
    known = int(counts[1:].sum())
    rows = [
        ("file", str(m.path)),
        ("format", m.kind),
        ("resolution", f"{r:g} m"),
        (
            "extent",
            f"x [{x0:.3f}, {x0 + ni * r:.3f}] m, y [{y0:.3f}, {y0 + nj * r:.3f}] m "
            f"({ni} x {nj} cells)",
        ),  # fmt: skip
        ("known", f"{known} cells, {known * r * r:.2f} m2"),
    ]
    for c in list(CellClass)[1:]:
        share = counts[c] / known if known else 0.0
        rows.append((f"  {c.name.lower()}", f"{counts[c]} ({share:.1%})"))
    if m.waypoints is not None:
        rows.append(("waypoints", str(len(m.waypoints))))
    if m.time is not None:
        rows.append(("time", f"{m.time:.1f} s"))
    if m.map is not None:
        rows.append(("memory", f"{m.map.memory_bytes() / 1e3:.1f} kB"))
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{w}}  {v}" for k, v in rows)


def _write_png(m: MapInput, out: Path) -> Path:
    from hexdrake.evaluation.plots import map_figure, save_figure

    fig = map_figure(m.layers, waypoints=m.waypoints, title=f"{m.path.name}: {m.kind}")
    return save_figure(fig, out)


def _write_dense(m: MapInput, out: Path) -> Path:
    import numpy as np

    from hexdrake.atomic import atomic_path

    L = m.layers
    with atomic_path(out) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(
            f, elevation=L.elevation, variance=L.variance, cell_class=L.cell_class,
            cost=L.cost, origin=L.origin, resolution=np.float64(L.resolution),
        )  # fmt: skip
    return out


def main(args: argparse.Namespace) -> int:
    from hexdrake.mapping.mapfile import MapFileError

    try:
        m = MapInput(Path(args.file))
        if args.map_command == "show":
            print(describe(m))
            if args.png:
                png = Path(args.png)
                if not png.parent.is_dir():
                    raise ValueError(f"--png {png}: the folder {png.parent} does not exist")
                print(f"wrote {_write_png(m, png)}")
            return 0
        out = Path(args.out)
        if out.exists() and out.resolve() == Path(args.file).resolve():
            raise ValueError(f"{out} is the input map: give another output file")
        if out.is_dir():
            raise ValueError(f"{out} is a folder: give an output file")
        if not out.parent.is_dir():
            raise ValueError(f"output folder does not exist: {out.parent}")
        if args.dense:
            if out.suffix != ".npz":
                raise ValueError(f"--dense writes an .npz file, got {out.name}")
            written = _write_dense(m, out)
        elif out.suffix == ".png":
            written = _write_png(m, out)
        elif out.suffix in (".hxmap", ".npz"):
            if m.map is None:
                raise ValueError(
                    f"{m.path} holds dense layers, not a map: it converts to .png or, with "
                    "--dense, to dense arrays, not to a map file"
                )
            m.map.save(out)
            written = out
        else:
            raise ValueError(f"unknown output type {out.suffix!r}: use .png, .hxmap or .npz")
    except (FileNotFoundError, ValueError, MapFileError) as e:
        print(f"hexdrake map: {e}", file=sys.stderr)
        return 2
    print(f"wrote {written}")
    return 0
