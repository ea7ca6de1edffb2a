"""The documentation stays true: links resolve, the README stays a README, nothing points at
files a user does not have, and generated sections are rewritten in place."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from eval.common import cli, write_section

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted((ROOT / "docs").glob("*.md"))
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def tracked_files() -> list[Path]:
    out = subprocess.run(
        ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.split()
    return [ROOT / f for f in out]


def test_the_docs_pages_exist():
    names = {p.name for p in DOCS}
    for page in (
        "environment.md", "model.md", "controllers.md", "results.md", "performance.md",
        "learning.md", "deployment.md", "experiments.md", "changelog.md", "outcomes.md",
    ):
        assert page in names, page


@pytest.mark.parametrize("page", [ROOT / "README.md", *DOCS], ids=lambda p: p.name)
def test_every_relative_link_resolves(page):
    text = page.read_text()
    for target in LINK.findall(text):
        if re.match(r"^[a-z]+://|^mailto:", target):
            continue
        path = target.split("#", 1)[0]
        if not path:
            continue
        assert (page.parent / path).exists(), f"{page.name}: broken link {target}"


def test_the_readme_is_short():
    size = len((ROOT / "README.md").read_bytes())
    assert size <= 12 * 1024, f"README.md is {size} bytes; move detail into docs/"


def test_nothing_refers_to_files_users_do_not_have():
    needle = "../" + "shared"  # spelled apart so that this file does not match itself
    offenders = []
    for f in tracked_files():
        if f.suffix in (".png", ".npz", ".txt") or not f.is_file():
            continue
        if needle in f.read_text(errors="ignore"):
            offenders.append(str(f.relative_to(ROOT)))
    assert not offenders


def test_scripts_import_the_installed_package():
    for f in [*ROOT.glob("eval/*.py"), *ROOT.glob("train/*.py")]:
        assert "sys.path.insert" not in f.read_text(), f


def test_generated_sections_are_replaced_in_place_with_their_command(tmp_path, capsys):
    page = tmp_path / "results.md"
    page.write_text("# Results\n\nProse before.\n")

    def main(argv):
        print(f"| a | b |\n| --- | --- |\n| {argv[0]} | 2 |")
        return 7

    assert cli(main, "eval.fake", ["11", "--markdown", str(page)]) == 7
    assert cli(main, "eval.fake", ["12", "--markdown", str(page)]) == 7
    cli(main, "eval.fake", ["13", "--markdown", str(page), "--section", "other"])
    text = page.read_text()
    assert text.startswith("# Results\n\nProse before.\n")
    assert text.count("<!-- begin fake -->") == 1 and "| 12 | 2 |" in text and "| 11 |" not in text
    assert "`python -m eval.fake 12`" in text and "<!-- begin other -->" in text
    write_section(page, "fake", "| x |", "python -m eval.fake")
    assert "| 12 | 2 |" not in page.read_text() and "| 13 | 2 |" in page.read_text()
    with pytest.raises(SystemExit, match="--markdown needs a value"):
        cli(main, "eval.fake", ["--markdown"])


def test_a_scripts_help_names_the_markdown_options_the_wrapper_takes(capsys):
    """``--markdown``/``--section`` are taken off before the script's parser sees them, so
    its own ``--help`` cannot list them: the wrapper adds them after it."""
    from eval.scenes import main

    with pytest.raises(SystemExit) as done:
        cli(main, "eval.scenes", ["--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert "--invisible-robot" in out and "--markdown FILE" in out and "--section NAME" in out
    assert out.index("--invisible-robot") < out.index("--markdown FILE")


def test_every_test_the_docs_name_exists():
    """The fault table and the model page cite tests by name: each one must exist."""
    cited = set()
    for page in DOCS:
        text = page.read_text()
        cited |= set(re.findall(r"(test_\w+\.py)::(test_\w+)", text))
        for name in re.findall(r"`(test_[a-z0-9_]+)`", text):
            cited.add(("", name))
    assert cited
    sources = {f.name: f.read_text() for f in (ROOT / "tests").glob("test_*.py")}
    everything = "\n".join(sources.values())
    for file, name in sorted(cited):
        where = sources.get(file, "") if file else everything
        assert f"def {name}(" in where, f"{file}::{name} is cited in docs/ but does not exist"


def test_the_readme_quickstart_runs(capsys):
    text = (ROOT / "README.md").read_text()
    block = re.search(r"## Quickstart\s+```python\n(.*?)```", text, re.S)
    assert block, "README.md has no Quickstart python block"
    exec(compile(block.group(1), "README.md quickstart", "exec"), {})
    assert "True" in capsys.readouterr().out  # the episode is a success
