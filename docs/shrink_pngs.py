"""Rewrite PNG plots as 256-colour palette images, in place, where that makes them smaller.

Why: a GPU call carries the whole tracked tree, 64 MiB with what else it carries, and by the fifty-seventh session
the tree (52 MiB on disk) no longer left room for a run folder's 15-MB checkpoint. Matplotlib's plots are flat colours
and anti-aliased edges: a palette of 256 keeps them readable and takes 40% of the bytes (the 388 tracked PNGs: 14.3
MB to 5.6 MB). Files already in palette mode, and any the palette would not shrink, are left as they are, so running
it twice changes nothing.

    python docs/shrink_pngs.py                 # every tracked PNG (git ls-files)
    python docs/shrink_pngs.py results/s57_*/ docs/teacher_curve.png
"""
import argparse
import os
import subprocess
import sys

from PIL import Image


def shrink(path: str) -> tuple[int, int]:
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


def png_paths(args: list[str]) -> list[str]:
    if not args:
        listed = subprocess.run(["git", "ls-files", "*.png"], capture_output=True, text=True, check=True).stdout
        return listed.split()
    paths = []
    for arg in args:
        if os.path.isdir(arg):
            paths += sorted(os.path.join(d, f) for d, _, files in os.walk(arg) for f in files if f.endswith(".png"))
        elif os.path.isfile(arg):
            paths.append(arg)
        else:
            sys.exit(f"shrink_pngs: no such file or folder: {arg}")
    return paths


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("paths", nargs="*", help="PNG files or folders (default: every PNG git tracks)")
    paths = png_paths(parser.parse_args(argv).paths)
    total_before = total_after = 0
    for path in paths:
        before, after = shrink(path)
        total_before, total_after = total_before + before, total_after + after
    print(f"{len(paths)} PNGs: {total_before / 1e6:.2f} MB -> {total_after / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
