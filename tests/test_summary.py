"""Terminal summaries stay readable whatever the agent count."""

from __future__ import annotations

import json

from mascot_mj.cli import SHOWN_ITEMS, main


def test_optimise_summary_condenses_long_lists(tmp_path, capsys):
    # circle-in-circle has 25 reference points, so 25 split fractions.
    assert SHOWN_ITEMS < 25
    assert main(["optimise", "circle-in-circle", "--iterations", "1", "--quiet", "--out",
                 str(tmp_path / "run")]) == 0
    lines = capsys.readouterr().out.splitlines()
    (fractions,) = [line for line in lines if "split_fractions" in line]
    whole = json.loads((tmp_path / "run" / "report.json").read_text())["plan"]["split_fractions"]
    assert len(whole) == 25
    shown = ", ".join(f"{value:.4g}" for value in whole[:SHOWN_ITEMS])
    assert fractions.split(None, 1)[1] == (
        f"[{shown}, ...] (25 values, min {min(whole):.4g}, max {max(whole):.4g})")
    # relative_gradient and the six report figures, then the formation status
    report_lines = [line for line in lines if line.startswith("  ") and "wrote" not in line]
    assert len(report_lines) == 8 and max(map(len, report_lines)) <= 100, report_lines
