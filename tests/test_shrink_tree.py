"""docs/shrink_tree.py: the tracked plots and reports made smaller so that a GPU call still carries the tree and a
checkpoint.

A user relies on three things: the plot still reads the same (its pixels barely move), a gzipped report is read by
the scripts exactly as the plain one, and running it again, or over a file it cannot shrink, changes nothing.
"""
import json
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from PIL import Image  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs"))
import pool_seeds  # noqa: E402
import shrink_tree  # noqa: E402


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
    before, after = shrink_tree.shrink(path)
    assert after < 0.7 * before, (before, after)
    assert os.path.getsize(path) == after
    shrunk = np.asarray(Image.open(path).convert("RGB"), dtype=np.int16)
    assert shrunk.shape == original.shape
    diff = np.abs(shrunk - original)
    assert diff.mean() < 1.0 and np.percentile(diff, 99.9) < 24, (diff.mean(), diff.max())
    # a second run leaves the palette file alone, byte for byte
    data = open(path, "rb").read()
    assert shrink_tree.shrink(path) == (after, after)
    assert open(path, "rb").read() == data


def test_a_photo_the_palette_would_not_shrink_is_kept(tmp_path):
    # noise in every channel: a 256-colour palette of it is lossy and not smaller than a tiny original
    rng = np.random.default_rng(0)
    path = str(tmp_path / "tiny.png")
    Image.fromarray(rng.integers(0, 256, (4, 4, 3), dtype=np.uint8)).save(path)
    data = open(path, "rb").read()
    before, after = shrink_tree.shrink(path)
    assert before == after == len(data) and open(path, "rb").read() == data
    assert not os.path.exists(path + ".tmp.png")


def test_folders_are_walked_and_a_missing_path_is_named(tmp_path, capsys):
    (tmp_path / "set0").mkdir()
    a_plot(str(tmp_path / "set0" / "a.png"))
    a_plot(str(tmp_path / "b.png"))
    (tmp_path / "notes.md").write_text("not a png")
    shrink_tree.main([str(tmp_path)])
    assert "2 PNGs and 0 reports" in capsys.readouterr().out
    assert Image.open(tmp_path / "set0" / "a.png").mode == "P" and Image.open(tmp_path / "b.png").mode == "P"
    try:
        shrink_tree.main([str(tmp_path / "missing.png")])
    except SystemExit as stop:
        assert "no such file or folder" in str(stop) and "missing.png" in str(stop)
    else:
        raise AssertionError("a missing path must stop with its name")


def test_a_gzipped_report_pools_as_the_plain_one_did(tmp_path, capsys):
    """A tracked report folder: results.json becomes results.json.gz (results.md untouched), and docs/pool_seeds.py
    reads the folder, and the file, to the same report; a second run leaves it alone."""
    report = {"meta": {"seed": 3, "num_envs": 12, "episodes_per_object": 1, "device": "cpu", "split": "train"},
              "success_rate": 0.5, "episodes": 4, "successes": 2,
              "throws": {"index": list(range(600)), "outcome": ["success", "slipped"] * 300,
                         "friction": [round(0.5 + 0.7 * i / 600, 4) for i in range(600)]}}
    folder = tmp_path / "ctrl_seed3"
    folder.mkdir()
    (folder / "results.json").write_text(json.dumps(report, indent=1))
    (folder / "results.md").write_text("**Success: 50.0%**")
    plain = pool_seeds.read_report(str(folder))
    shrink_tree.main([str(tmp_path)])
    assert "0 PNGs and 1 reports" in capsys.readouterr().out
    assert not (folder / "results.json").exists() and (folder / "results.md").read_text() == "**Success: 50.0%**"
    packed = folder / "results.json.gz"
    assert packed.stat().st_size < 0.5 * len(json.dumps(report, indent=1))
    assert pool_seeds.read_report(str(folder)) == plain == pool_seeds.read_report(str(packed))
    data = packed.read_bytes()
    shrink_tree.main([str(tmp_path)])  # nothing named results.json is left: nothing to do
    assert packed.read_bytes() == data and "0 PNGs and 0 reports" in capsys.readouterr().out
    # a .gz that is not a report is refused as a plain one is
    (tmp_path / "notes.json.gz").write_bytes(b"not gzip")
    with pytest.raises(SystemExit, match="is not an evaluate.py report"):
        pool_seeds.read_report(str(tmp_path / "notes.json.gz"))
