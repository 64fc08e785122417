"""docs/shrink_pngs.py: the tracked plots made smaller so that a GPU call still carries the tree and a checkpoint.

A user relies on two things: the plot still reads the same (its pixels barely move), and running it again, or over
a file it cannot shrink, changes nothing.
"""
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs"))
import shrink_pngs  # noqa: E402


def a_plot(path):
    """A figure like evaluate.py's: bars, a line, a legend, anti-aliased text."""
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.bar(range(12), np.linspace(40, 95, 12), color="tab:blue", label="caught")
    ax.plot(range(12), np.linspace(90, 30, 12), color="tab:red", label="ricochet")
    ax.set_title("success by object")
    ax.legend()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def test_a_plot_gets_smaller_and_reads_the_same(tmp_path):
    path = str(tmp_path / "plot.png")
    a_plot(path)
    original = np.asarray(Image.open(path).convert("RGB"), dtype=np.int16)
    before, after = shrink_pngs.shrink(path)
    assert after < 0.7 * before, (before, after)
    assert os.path.getsize(path) == after
    shrunk = np.asarray(Image.open(path).convert("RGB"), dtype=np.int16)
    assert shrunk.shape == original.shape
    diff = np.abs(shrunk - original)
    assert diff.mean() < 1.0 and np.percentile(diff, 99.9) < 24, (diff.mean(), diff.max())
    # a second run leaves the palette file alone, byte for byte
    data = open(path, "rb").read()
    assert shrink_pngs.shrink(path) == (after, after)
    assert open(path, "rb").read() == data


def test_a_photo_the_palette_would_not_shrink_is_kept(tmp_path):
    # noise in every channel: a 256-colour palette of it is lossy and not smaller than a tiny original
    rng = np.random.default_rng(0)
    path = str(tmp_path / "tiny.png")
    Image.fromarray(rng.integers(0, 256, (4, 4, 3), dtype=np.uint8)).save(path)
    data = open(path, "rb").read()
    before, after = shrink_pngs.shrink(path)
    assert before == after == len(data) and open(path, "rb").read() == data
    assert not os.path.exists(path + ".tmp.png")


def test_folders_are_walked_and_a_missing_path_is_named(tmp_path, capsys):
    (tmp_path / "set0").mkdir()
    a_plot(str(tmp_path / "set0" / "a.png"))
    a_plot(str(tmp_path / "b.png"))
    (tmp_path / "notes.md").write_text("not a png")
    shrink_pngs.main([str(tmp_path)])
    assert "2 PNGs" in capsys.readouterr().out
    assert Image.open(tmp_path / "set0" / "a.png").mode == "P" and Image.open(tmp_path / "b.png").mode == "P"
    try:
        shrink_pngs.main([str(tmp_path / "missing.png")])
    except SystemExit as stop:
        assert "no such file or folder" in str(stop) and "missing.png" in str(stop)
    else:
        raise AssertionError("a missing path must stop with its name")
