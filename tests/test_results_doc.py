"""A command's table replaces its block in the results document and nothing else there."""
import pytest

from ptdamp.sim import results_doc


def test_a_block_is_replaced_with_its_provenance_and_the_rest_is_kept(tmp_path):
    doc = tmp_path / "results.md"
    doc.write_text("# R\n\nbefore\n<!-- begin t -->\nold | table\n<!-- end t -->\nafter\n"
                   "<!-- begin u -->\nother\n<!-- end u -->\n")
    results_doc.refresh("t", "| a | b |\n|---|---|\n| 1 | 2 |\n", "python bench/x.py --n 3", doc)
    results_doc.refresh("t", "| a | b |\n|---|---|\n| 3 | 4 |\n", "python bench/x.py --n 3", doc)  # rerun
    text = doc.read_text()
    assert text.startswith("# R\n\nbefore\n<!-- begin t -->\n| a | b |\n|---|---|\n| 3 | 4 |\n\nmade by `python bench/x.py --n 3` at `")
    assert "old | table" not in text and "| 1 | 2 |" not in text
    assert text.endswith("\n<!-- end t -->\nafter\n<!-- begin u -->\nother\n<!-- end u -->\n")
    assert f"on {results_doc.machine()}\n" in text and text.count("made by") == 1


def test_a_document_without_the_block_is_refused_with_the_lines_to_add(tmp_path):
    doc = tmp_path / "results.md"
    doc.write_text("<!-- end t -->\n<!-- begin t -->\n")  # in the wrong order: no block either
    with pytest.raises(results_doc.NoBlock, match="<!-- begin t -->"):
        results_doc.refresh("t", "x", "cmd", doc)
    assert doc.read_text() == "<!-- end t -->\n<!-- begin t -->\n"


def test_a_table_goes_into_every_document_that_has_its_block(tmp_path):
    readme, results = tmp_path / "README.md", tmp_path / "results.md"
    readme.write_text("<!-- begin b -->\n<!-- end b -->\n")
    results.write_text("no block here\n")
    assert results_doc.refresh_all("b", "| x |", "cmd", (readme, results)) == [readme]
    assert "| x |" in readme.read_text() and results.read_text() == "no block here\n"
    with pytest.raises(results_doc.NoBlock, match="no block 'c' in"):
        results_doc.refresh_all("c", "| x |", "cmd", (readme, results))
