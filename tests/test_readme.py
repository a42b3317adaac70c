"""The README's generated sections hold what their sources make, and every option is documented at its source."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import pytest

from pipeline import config, readme

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.mark.parametrize("name", sorted(readme.SECTIONS))
def test_readme_section_is_what_its_source_makes(name):
    got = readme.section(README.read_text(), name)
    assert got == readme.SECTIONS[name](), f"stale README section {name}: run python -m pipeline.readme README.md"


def test_update_rewrites_only_the_generated_sections(tmp_path):
    path = tmp_path / "README.md"
    body = "".join(f"text {n}\n{readme.begin(n)}\n| stale |\n{readme.end(n)}\n" for n in readme.SECTIONS)
    path.write_text("# title\n" + body + "after\n")
    assert readme.update(path)
    text = path.read_text()
    assert text.startswith("# title\ntext ") and text.endswith("after\n") and "| stale |" not in text
    assert "`/tracks/translation`" in text and "`subset`" in text
    assert not readme.update(path)  # idempotent
    (tmp_path / "bare.md").write_text("no section\n")
    with pytest.raises(ValueError, match="no generated section"):
        readme.update(tmp_path / "bare.md")


@pytest.mark.parametrize("section", sorted(config.SECTIONS))
def test_every_option_is_documented_by_its_own_class(section):
    cls = config.SECTIONS[section]
    docs = config.option_docs(cls)
    names = [f.name for f in fields(cls)]
    assert sorted(docs) == sorted(names), f"[{section}] {cls.__qualname__}: docstring and fields differ"
    assert all(len(docs[n]) > 10 for n in names)
    text = config.describe()
    block = text.split(f"[{section}]", 1)[1]
    for n in names:
        assert f"    {n} = " in block and docs[n].split()[0] in block


def test_help_text_comes_from_the_docstrings_not_a_copy():
    assert not hasattr(config, "DIC_DOCS")
    import dic
    import metrics
    from metrics import config as mconfig
    from tracking import TrackSettings

    assert config.SECTIONS["dic"] is dic.Settings and config.SECTIONS["tracking"] is TrackSettings
    assert config.SECTIONS["metrics"] is metrics.MetricsSettings
    # the metrics defaults are metrics/config.py's constants, not retyped
    m = metrics.MetricsSettings()
    assert (m.pixel_size_mm, m.grain_height_mm, m.contact_tolerance, m.jamming_pressure) == (
        mconfig.PIXEL_SIZE_MM, mconfig.GRAIN_HEIGHT_MM, mconfig.CONTACT_TOLERANCE_PX, mconfig.JAMMING_PRESSURE_PA)
    # a line documenting two names documents both; the next section's title is not a name
    class Two:
        """Doc.

        Parameters
        ----------
        a, b : int
            Both of them.
        c : float
            Only c,
            on two lines.

        Notes
        -----
        Not a parameter.
        """

    assert config.option_docs(Two) == {"a": "Both of them.", "b": "Both of them.", "c": "Only c, on two lines."}
