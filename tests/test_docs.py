"""The README's reference material is generated from the code it documents."""

from __future__ import annotations

from pathlib import Path

from mascot_mj.resources import shipped_scenarios
from mascot_mj.scenario.schema import schema_markdown

README = (Path(__file__).resolve().parent.parent / "README.md").read_text(encoding="utf-8")


def test_readme_field_table_is_the_schema():
    # Regenerate with: mascot-mj schema --markdown
    assert schema_markdown() in README


def test_readme_names_every_shipped_scenario():
    missing = [name for name in shipped_scenarios() if f"`{name}`" not in README]
    assert not missing
