"""Tables in the paper's layout and the figures, without files."""

import csv
import io
import json
import math

import numpy as np

from backend.reports import figures, tables

SCORES = {
    "Odometry": {"rms_pos": 55.1234, "max_pos": 261.2, "rms_yaw_deg": 77.2, "max_yaw_deg": 256.6, "n": 881, "coverage": 1.0},
    "metascan_ICP & co": {"rms_pos": 1.6, "max_pos": 6.6, "rms_yaw_deg": 2.4, "max_yaw_deg": 11.8, "n": 881, "coverage": 1.0},
    "GPS": {"rms_pos": float("nan"), "max_pos": float("nan"), "rms_yaw_deg": float("nan"), "max_yaw_deg": float("nan"),
                "n": 0, "coverage": 0.0},
}


def test_table_one_layout_in_every_format():
    t = tables.position_table(SCORES, "MCL")
    md = t.to_markdown()
    assert md.splitlines()[0] == "**TABLE I** Position errors [m] against MCL."
    assert "| method | σ [m] | e_max [m] |" in md
    assert "| Odometry | 55.1 | 261.2 |" in md and "| GPS | - | - |" in md
    rows = list(csv.reader(io.StringIO(t.to_csv())))
    assert rows[0] == ["method", "rms_pos", "max_pos"]
    assert float(rows[1][1]) == 55.1234 and rows[3][1] == ""  # full precision; empty when missing
    tex = t.to_latex()
    assert "metascan\\_ICP \\& co & 1.60 & 6.60 \\\\" in tex and "\\begin{tabular}{lrr}" in tex
    d = json.loads(t.to_json())
    assert d["rows"][2]["rms_pos"] is None and d["columns"] == ["rms_pos", "max_pos"]


def test_table_two_and_validation_tables():
    t = tables.orientation_table(SCORES, extended=True)
    assert t.title == "TABLE II" and [c.key for c in t.columns] == ["rms_yaw_deg", "max_yaw_deg", "n", "coverage"]
    assert "| Odometry | 77.2 | 256.6 | 881 | 1.000 |" in t.to_markdown()
    t3, t4 = tables.validation_tables({"map ICP": SCORES["Odometry"]})
    assert t3.title == "TABLE III" and t4.title == "TABLE IV" and "validation" in t3.caption


def test_error_figure_shades_invalid_ranges():
    fig = figures.error_figure({"a": (np.arange(1, 11), np.linspace(0, 1, 10))}, [(3, 4)])
    ax = fig.axes[0]
    span = [p for p in ax.patches]
    assert len(span) == 1
    x = span[0].get_x() if hasattr(span[0], "get_x") else None
    assert x is None or math.isclose(x, 2.5)
    assert ax.get_xlabel() == "scan index" and len(ax.lines) == 1
    fig2 = figures.trajectory_figure(np.array([[0, 0, 1, 0]]), {"ref": np.zeros((3, 2)), "b": np.ones((3, 2))}, "ref")
    assert len(fig2.axes[0].collections) == 1


def test_every_score_shows_three_significant_digits():
    t3, _ = tables.validation_tables({"MCL": {"rms_pos": 0.0647, "max_pos": 0.30, "rms_yaw_deg": 1.24, "max_yaw_deg": 4.0},
                                      "LUM": {"rms_pos": 1.234, "max_pos": 89.06, "rms_yaw_deg": 0.0213, "max_yaw_deg": 179.6}})
    md = t3.to_markdown()
    # per value, not per column: a 0.02-1.5 m spread keeps its digits beside a 90 m maximum
    assert "| MCL | 0.0647 | 0.300 |" in md and "| LUM | 1.23 | 89.1 |" in md
    assert tables.decimals(179.6) == 1 and tables.decimals(0.0213) == 4 and tables.decimals(0.0) == 1
