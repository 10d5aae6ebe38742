"""Experiment plots say what they show: the band, each curve's seeds, the decisions."""

from __future__ import annotations

import matplotlib.figure
import numpy as np

from asa_plugin.run.plotting import plot_conditions


def _drawn(monkeypatch, tmp_path, **kwargs):
    saved = []
    real = matplotlib.figure.Figure.savefig

    def keep(fig, *args, **kw):
        saved.append(fig)
        return real(fig, *args, **kw)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", keep)
    plot_conditions(out_png=tmp_path / "f.png", ylabel="return", **kwargs)
    assert (tmp_path / "f.png").stat().st_size > 1000
    (fig,) = saved
    (ax,) = fig.axes
    return ax


def test_legend_names_band_and_seeds_and_decisions_are_marked(monkeypatch, tmp_path):
    curves = {"base": np.zeros((8, 30)), "hippo": np.ones((4, 30))}
    title = "reproduction_maze_bot: base, asa_original, asa, hippo, and a few more conditions"
    ax = _drawn(monkeypatch, tmp_path, curves=curves, title=title, band=(5.0, 95.0),
                decisions={"base": [3, 12, 40]})
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "base (n=8)" in labels and "hippo (n=4)" in labels
    assert "band: 5-95 percentile over seeds" in labels and "a run added a skill" in labels
    heading = ax.get_title()
    assert "\n" in heading and heading.replace("\n", " ").startswith(title)  # wrapped, whole
    assert "they differ between curves" in heading
    markers = [line for line in ax.get_lines() if line.get_marker() == "v" and len(line.get_xdata())]
    assert [list(m.get_xdata()) for m in markers] == [[3, 12]]  # 40 is past the curve's end


def test_one_seed_count_is_stated_once_without_decisions(monkeypatch, tmp_path):
    ax = _drawn(monkeypatch, tmp_path, curves={"a": np.zeros((3, 5)), "b": np.ones((3, 5))})
    assert ax.get_title() == "n = 3 seeds per curve"
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "a run added a skill" not in labels
