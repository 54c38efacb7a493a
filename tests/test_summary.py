"""Terminal summaries stay readable whatever the agent count."""

from __future__ import annotations

import json

from mascot_mj.cli import SUMMARY_LIST_LIMIT, main


def test_optimise_summary_condenses_long_lists(tmp_path, capsys):
    # circle-in-circle has 25 reference points, so 25 split fractions.
    assert SUMMARY_LIST_LIMIT < 25
    assert main(["optimise", "circle-in-circle", "--iterations", "1", "--quiet", "--out",
                 str(tmp_path / "run")]) == 0
    lines = capsys.readouterr().out.splitlines()
    (fractions,) = [line for line in lines if "split_fractions" in line]
    whole = json.loads((tmp_path / "run" / "report.json").read_text())["plan"]["split_fractions"]
    assert len(whole) == 25
    assert fractions.split(None, 1)[1] == (
        f"25 values, min {min(whole):.4g}, mean {sum(whole) / 25:.4g}, max {max(whole):.4g} "
        "(all in report.json)")
    report_lines = [line for line in lines if line.startswith("  ") and "wrote" not in line]
    assert len(report_lines) == 6 and max(map(len, report_lines)) <= 100, report_lines
