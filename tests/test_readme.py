"""The README's Python API examples run as written, from an empty folder."""
import re

import pytest

from conftest import REPO

BLOCKS = re.findall(r"```python\n(.*?)```", (REPO / "README.md").read_text(), flags=re.S)


def test_the_readme_has_api_examples():
    assert len(BLOCKS) >= 2
    assert any("kbctrl.run_mission" in b for b in BLOCKS)


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_example_runs(index, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    exec(compile(BLOCKS[index], f"README.md python block {index + 1}", "exec"), {"__name__": "__readme__"})
    out = capsys.readouterr().out
    assert out.strip(), "the example prints what it computed"
    if "waypoints in" in BLOCKS[index]:
        assert re.search(r"^2/2 waypoints in", out, re.M), out          # the two-leg course is finished
        assert re.search(r"open-loop poles \[1/s\]: \[.*0\.263", out), out
    if "run_scenario" in BLOCKS[index]:
        assert out.strip().splitlines()[-1].startswith("True"), out
