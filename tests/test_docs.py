"""The documentation stays true: every relative link and anchor in README.md and docs/*.md resolves, and
every `python ...` command of the README's set-up section uses only flags that its script's --help lists."""

import os
import re
import shlex
import subprocess
import sys

import pytest

from conftest import ROOT

DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(([^)\s]+)\)")


def prose(text: str) -> str:
    """The text outside fenced code blocks (a `# comment` in a bash block is not a heading)."""
    return re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)


def anchors(path) -> set:
    """The anchors GitHub gives the headings of a markdown file: lower case, formatting and punctuation
    dropped, spaces to hyphens, a repeated heading numbered -1, -2, ..."""
    seen, found = {}, set()
    for line in prose(path.read_text()).splitlines():
        m = re.match(r"#{1,6} (.*)", line)
        if not m:
            continue
        text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", m.group(1))  # a link in a heading keeps its text
        slug = re.sub(r"[^\w\- ]", "", text.strip().lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        found.add(slug if n == 0 else f"{slug}-{n}")
    return found


def links(path) -> list:
    return [target for target in LINK.findall(prose(path.read_text()))
            if not target.startswith(("http://", "https://", "mailto:"))]


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_relative_link_and_anchor_resolves(doc):
    broken = []
    for target in links(doc):
        file, _, anchor = target.partition("#")
        path = (doc.parent / file).resolve() if file else doc
        if not path.exists():
            broken.append(f"{target}: no file {path}")
        elif anchor and path.suffix == ".md" and anchor not in anchors(path):
            broken.append(f"{target}: no heading #{anchor} in {path.name}")
    assert not broken, "\n".join(broken)


def setup_commands() -> list:
    """The `python ...` commands of the README's set-up section, in code blocks and inline code."""
    text = (ROOT / "README.md").read_text()
    section = re.search(r"^## Set up.*?(?=^## )", text, flags=re.S | re.M).group(0)
    section = section.replace("\\\n", " ")  # a command continued over lines
    lines = [line.strip() for block in re.findall(r"^```\w*\n(.*?)^```", section, flags=re.S | re.M)
             for line in block.splitlines()]
    lines += re.findall(r"`(python [^`]+)`", section)
    return [shlex.split(line.split(" #")[0]) for line in lines if line.startswith("python ") and ".py" in line]


def test_the_readme_setup_commands_use_only_flags_their_scripts_have():
    commands = setup_commands()
    assert len(commands) >= 3  # the run, the test and the other scripts' runs are there
    helps = {}
    unknown = []
    for command in commands:
        script = next((t for t in command if t.endswith(".py")), None)
        if script is None:
            continue
        if script not in helps:
            result = subprocess.run([sys.executable, script, "--help"], cwd=ROOT, capture_output=True, text=True,
                                    timeout=120, env=dict(os.environ, COLUMNS="200"))
            assert result.returncode == 0, (script, result.stderr[-2000:])
            helps[script] = set(re.findall(r"--[\w-]+", result.stdout))
        unknown += [f"{script}: {flag}" for flag in (t.split("=")[0] for t in command if t.startswith("--"))
                    if flag not in helps[script]]
    assert not unknown, unknown


def test_a_stale_flag_or_a_broken_anchor_is_caught(tmp_path):
    """The two checks above can fail: a made-up anchor is not among a file's headings, and a made-up flag is
    not in a script's --help."""
    doc = tmp_path / "x.md"
    doc.write_text("# A heading, `code` and all\n\n```bash\n# not a heading\n```\n## A heading, `code` and all\n")
    assert anchors(doc) == {"a-heading-code-and-all", "a-heading-code-and-all-1"}
    result = subprocess.run([sys.executable, "maper_sac.py", "--help"], cwd=ROOT, capture_output=True, text=True,
                            timeout=120)
    flags = set(re.findall(r"--[\w-]+", result.stdout))
    assert "--env-id" in flags and "--checkpoint-frequency" in flags and "--env-name" not in flags
