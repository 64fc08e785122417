"""Make the tracked plots and reports smaller, in place: PNGs as 256-colour palette images, evaluate.py reports'
results.json as results.json.gz.

Why: a GPU call carries the whole tracked tree, 64 MiB with what else it carries, and by the fifty-seventh session
the tree (48 MiB) no longer left room for a run folder's 15-MB checkpoint. Matplotlib's plots are flat colours and
anti-aliased edges: a palette of 256 keeps them readable at 40% of the bytes (the 388 tracked PNGs: 14.3 MB to 5.6
MB). A report's JSON is mostly its throw listing (every throw's outcome and physics, for docs/pool_seeds.py and
docs/throws_by_physics.py, which read the .gz as they read the .json): gzip keeps a quarter of it. results.md stays
as it is for reading. PNGs already in palette mode, PNGs the palette would not shrink and reports already gzipped are
left alone, so running it twice changes nothing. Run it before committing new results.

    python docs/shrink_tree.py                 # every tracked PNG and results.json (git ls-files)
    python docs/shrink_tree.py results/s57_contacts_ab_h100/ docs/teacher_curve.png
"""
import argparse
import gzip
import os
import subprocess
import sys

from PIL import Image

REPORT = "results.json"


def shrink_png(path: str) -> tuple[int, int]:
    """Palette-quantise one PNG if that makes it smaller; returns its size before and after."""
    before = os.path.getsize(path)
    with Image.open(path) as image:
        if image.mode == "P":
            return before, before
        rgb = image.convert("RGB")
    # no dithering: plots are flat colours, and dithering noise costs bytes and looks worse
    palette = rgb.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    tmp = path + ".tmp.png"
    palette.save(tmp, optimize=True)
    after = os.path.getsize(tmp)
    if after < before:
        os.replace(tmp, path)
        return before, after
    os.remove(tmp)
    return before, before


def gzip_report(path: str) -> tuple[int, int]:
    """results.json -> results.json.gz beside it (the plain file removed); returns the sizes before and after."""
    before = os.path.getsize(path)
    with open(path, "rb") as f:
        data = f.read()
    tmp = path + ".gz.tmp"
    # mtime 0 and no file name in the header: the same report gives the same bytes, so git sees no change
    with open(tmp, "wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw, compresslevel=9, mtime=0) as f:
        f.write(data)
    os.replace(tmp, path + ".gz")
    os.remove(path)
    return before, os.path.getsize(path + ".gz")


def shrink(path: str) -> tuple[int, int]:
    return gzip_report(path) if os.path.basename(path) == REPORT else shrink_png(path)


def tree_paths(args: list[str]) -> list[str]:
    """The PNGs and reports named, or found in the folders named (default: every tracked one)."""
    wanted = lambda name: name.endswith(".png") or name == REPORT  # noqa: E731
    if not args:
        listed = subprocess.run(["git", "ls-files", "*.png", f"*{REPORT}"], capture_output=True, text=True,
                                check=True).stdout.split()
        return [p for p in listed if wanted(os.path.basename(p)) and os.path.exists(p)]
    paths = []
    for arg in args:
        if os.path.isdir(arg):
            paths += sorted(os.path.join(d, f) for d, _, files in os.walk(arg) for f in files if wanted(f))
        elif os.path.isfile(arg):
            paths.append(arg)
        else:
            sys.exit(f"shrink_tree: no such file or folder: {arg}")
    return paths


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("paths", nargs="*", help="PNGs, results.json files or folders (default: every tracked one)")
    paths = tree_paths(parser.parse_args(argv).paths)
    total_before = total_after = 0
    for path in paths:
        before, after = shrink(path)
        total_before, total_after = total_before + before, total_after + after
    reports = sum(os.path.basename(p) == REPORT for p in paths)
    print(f"{len(paths) - reports} PNGs and {reports} reports: {total_before / 1e6:.2f} MB -> {total_after / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
