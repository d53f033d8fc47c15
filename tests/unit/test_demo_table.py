"""`refpath demo`'s closing table: against the released reference it shows the reference's
predicted sigma and the verdict of each score; against the truth it has no such columns."""

from rich.console import Console

from backend.cli import demo


def _table(monkeypatch, scored: dict, against: str) -> str:
    console = Console(record=True, width=220)
    monkeypatch.setattr(demo, "err_console", console)
    demo._print_scores("campus-mini", scored, against)
    return console.export_text()


def _score(rms, ref=None, res=None, res_yaw=None):
    sc = {"rms_pos": rms, "max_pos": 2 * rms, "rms_yaw_deg": 0.5, "max_yaw_deg": 1.0, "n": 95}
    if ref is not None or res is not None:
        sc.update(reference_sigma_m=ref, reference_sigma_yaw_deg=None if ref is None else 0.075,
                  resolvable=res, resolvable_yaw=res_yaw, resolve_factor=10.0)
    return {"scores": sc}


def test_the_closing_table_has_the_verdict(monkeypatch):
    text = _table(monkeypatch, {"score odometry": _score(1.2, 0.066, True, True),
                                "score metascan-lum": _score(0.03, 0.066, False, False),
                                "score gps": _score(0.5, None, None, None)},
                  "against the released MCL reference (valid scans)")
    assert "ref sigma [m]" in text and "verdict" in text
    lines = {ln.split("│")[1].strip(): ln for ln in text.splitlines() if ln.count("│") > 3}
    assert "resolvable / resolvable" in lines["odometry"] and "0.066" in lines["odometry"]
    assert "not resolvable / not resolvable" in lines["metascan-lum"]
    assert "n/a / n/a" in lines["gps"]  # a reference without a predicted error: no verdict, not a guess
    assert "10x the reference's predicted sigma" in text


def test_against_the_truth_there_is_no_verdict_column(monkeypatch):
    text = _table(monkeypatch, {"score odometry": _score(1.2)}, "against the simulated truth (all scans)")
    assert "verdict" not in text and "ref sigma" not in text and "1.200" in text


def test_a_score_over_no_valid_scan_shows_na(monkeypatch):
    """All scans of a short demo marked invalid: the score's figures are null, the table says n/a."""
    empty = {"scores": {"rms_pos": None, "max_pos": None, "rms_yaw_deg": None, "max_yaw_deg": None, "n": 0,
                        "reference_sigma_m": None, "resolvable": None, "resolvable_yaw": None}}
    text = _table(monkeypatch, {"score gps": empty, "score odometry": _score(1.2, 0.066, True, True)},
                  "against the released MCL reference (valid scans)")
    line = next(ln for ln in text.splitlines() if "gps" in ln and "│" in ln)
    assert line.count("n/a") >= 4 and " 0 " in line


def test_truth_scores_with_null_reference_fields_have_no_verdict(monkeypatch):
    """A score against the truth carries the verdict fields as null (no reference): no columns, no footnote."""
    null_ref = {"scores": {**_score(1.2)["scores"], "reference_sigma_m": None, "reference_sigma_yaw_deg": None,
                           "resolvable": None, "resolvable_yaw": None, "resolve_factor": None}}
    text = _table(monkeypatch, {"score odometry": null_ref}, "against the simulated truth (all scans)")
    assert "verdict" not in text and "ref sigma" not in text and "1.200" in text


def test_a_log_gets_the_whole_table(monkeypatch):
    """Written to a file (no terminal: 80 columns), the labels and verdicts are not cut."""
    console = Console(record=True, width=80, force_terminal=False)
    monkeypatch.setattr(demo, "err_console", console)
    demo._print_scores("campus-mini", {"score metascan-lum": _score(0.03, 0.066, False, False)},
                       "against the released MCL reference (valid scans)")
    text = console.export_text()
    assert "metascan-lum" in text and "not resolvable / not resolvable" in text and "sigma_theta [deg]" in text
