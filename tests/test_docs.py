"""The documentation stays true: every relative link and anchor in README.md and docs/*.md resolves; every
`python ...` command in them names a script that exists and only flags (and run.py modes) that its parser takes;
every file they cite is in the repository; and no file of the repository cites one outside it."""

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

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


# -- every command and every file a doc names --------------------------------------------------------------------

def doc_commands(docs=DOCS) -> list:
    """(doc, command) for every `python ...` command of the docs: the lines of their code blocks (a command
    continued over lines joined) and their inline code."""
    found = []
    for doc in docs:
        text = doc.read_text()
        for block in re.findall(r"^```\w*\n(.*?)^```", text, flags=re.S | re.M):
            found += [(doc, line.strip()) for line in block.replace("\\\n", " ").splitlines()
                      if line.strip().startswith("python ")]
        found += [(doc, code) for code in re.findall(r"`(python [^`]+)`", prose(text))]
    return found


HELP_CACHE = {}


def script_flags(script: str) -> set:
    """The flags a script's parser accepts, from its --help (parsed by the script itself; nothing runs)."""
    if script not in HELP_CACHE:
        result = subprocess.run([sys.executable, script, "--help"], cwd=ROOT, capture_output=True, text=True,
                                timeout=180, env=dict(os.environ, COLUMNS="200"))
        assert result.returncode == 0, (script, result.stderr[-2000:])
        HELP_CACHE[script] = set(re.findall(r"--[\w-]+", result.stdout))
    return HELP_CACHE[script]


def command_problems(doc, command: str) -> list:
    """What is wrong with one documented command: a script that does not exist, a flag its parser does not take
    (run.py: also the flags in --extra, against --script's, and its modes)."""
    tokens = shlex.split(command.split(" #")[0])
    script = next((t for t in tokens if t.endswith(".py")), None)
    if script is None:
        return []  # python -m ...
    if not (ROOT / script).is_file():
        return [f"{doc.name}: `{command}`: no script {script}"]
    flags = [t.split("=")[0] for t in tokens if t.startswith("--")]
    problems = [f"{doc.name}: `{command}`: {script} has no {flag}" for flag in flags if flag not in script_flags(script)]
    if script.endswith("benchmarks/run.py") and "--script" in tokens:
        target = tokens[tokens.index("--script") + 1]
        if not (ROOT / target).is_file():
            return problems + [f"{doc.name}: `{command}`: no script {target}"]
        import run  # benchmarks/run.py (pytest.ini)

        extra = [t.partition("=")[2] for t in tokens if t.startswith("--extra=")]
        extra += [tokens[i + 1] for i, t in enumerate(tokens[:-1]) if t == "--extra"]
        inner = [t.split("=")[0] for e in extra for t in shlex.split(e) if t.startswith("--")]
        problems += [f"{doc.name}: `{command}`: {target} has no {flag} (in --extra)" for flag in inner
                     if flag not in script_flags(target)]
        if "--modes" in tokens:
            modes = []
            for t in tokens[tokens.index("--modes") + 1:]:
                if t.startswith("--"):
                    break
                modes.append(t)
            problems += [f"{doc.name}: `{command}`: run.py has no mode {m}" for m in modes if m not in run.MODES]
    return problems


# the flags whose values a tool reads as folders, and what such a folder of the repository must hold for it
FOLDER_FLAGS = {"benchmarks/cells.py": {"--cells": ("records",)}, "benchmarks/aggregate.py": {"--results": ("records",)},
                "benchmarks/reports/mbpo_epoch_time.py": {"--results": ("records", "runs")},
                "benchmarks/reports/mbpo_hopper.py": {"--mbpo": ("records",), "--sac": ("records",)},
                "benchmarks/reports/figure1.py": {"--out": ("records", "runs")}}


def values(tokens: list, flag: str) -> list:
    """The values a command gives `flag` (those after it up to the next flag)."""
    if flag not in tokens:
        return []
    found = []
    for t in tokens[tokens.index(flag) + 1:]:
        if t.startswith("--"):
            break
        found.append(t)
    return found


def path_problems(doc, command: str) -> list:
    """What a shell would make of a documented command's paths: a glob expanded as bash expands it (from the
    repository's root), and each value of a folder flag (FOLDER_FLAGS) that is in the repository must be a folder
    holding what the tool reads (one of records/ or runs/; committed results hold records/ only). A folder not in the
    repository is a sweep's output, named to be made: not checked. Also: an --out whose folder is missing where the
    tool does not make it, and aggregate.py given several folders without --out."""
    import glob

    tokens = shlex.split(command.split(" #")[0])
    script = next((t for t in tokens if t.endswith(".py")), None)
    problems = []
    for flag, needs in FOLDER_FLAGS.get(script, {}).items():
        for value in values(tokens, flag):
            paths = sorted(glob.glob(value, root_dir=ROOT)) if glob.has_magic(value) else [value]
            if not paths:
                problems.append(f"{doc.name}: `{command}`: {value} matches nothing")
            for path in paths:
                if (ROOT / path).exists() and not any((ROOT / path / need).is_dir() for need in needs):
                    problems.append(f"{doc.name}: `{command}`: {flag} {path} is not a folder with "
                                    f"{' or '.join(n + '/' for n in needs)}")
    if script == "benchmarks/aggregate.py" and len(values(tokens, "--results")) > 1 and "--out" not in tokens:
        problems.append(f"{doc.name}: `{command}`: several --results folders need --out")
    out = values(tokens, "--out")
    inputs_here = all((ROOT / v).exists() for flag in FOLDER_FLAGS.get(script, {}) for v in values(tokens, flag)
                      if not glob.has_magic(v))  # else the command reads a sweep still to be run, and writes beside it
    if script in ("benchmarks/cells.py", "benchmarks/reports/mbpo_hopper.py") and out and inputs_here \
            and not (ROOT / out[0]).parent.is_dir():
        problems.append(f"{doc.name}: `{command}`: --out {out[0]}: no folder {Path(out[0]).parent}")
    return problems


def test_every_documented_command_names_a_script_and_flags_that_exist():
    commands = doc_commands()
    assert len(commands) >= 20  # README, usage, benchmarks, results, reproducing
    problems = [p for doc, command in commands for p in command_problems(doc, command) + path_problems(doc, command)]
    assert not problems, "\n".join(problems)


TRACKED = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True).stdout.split()
# what a run or a sweep writes (never committed), and a doc's placeholders
GENERATED = re.compile(r"(^|/)(runs|logs|videos|locks|set-aside|slurm|wandb)/|[{}*<>]|\bDIR\b|\.venv")
OTHER_REPOS = ("MAPER/", "jannerm/mbpo/")  # files of other projects' repositories the docs cite with the repository
# named (the paper's code, h-yamani/RD-PER-baselines, MBPO's code)
CITED = re.compile(r"`([\w./-]+\.(?:py|md|sh|json|csv|png|txt))`")


def missing_files(docs=DOCS) -> list:
    """The files the docs cite in inline code (`path/to/file.ext`) or link to, that the repository lacks. A path is
    taken from the repository's root or from the doc's folder; a bare file name may be anywhere in the repo."""
    names = {Path(p).name for p in TRACKED}
    missing = []
    for doc in docs:
        text = doc.read_text()
        cited = CITED.findall(text) + [t.partition("#")[0] for t in links(doc)]
        for path in cited:
            if not path or GENERATED.search(path) or path.startswith(("http", "/", *OTHER_REPOS)):
                continue
            if "/" not in path and path in names:
                continue
            if not ((ROOT / path).exists() or (doc.parent / path).exists()):
                missing.append(f"{doc.name}: {path}")
    return missing


def test_every_file_a_doc_cites_is_in_the_repo():
    missing = missing_files()
    assert not missing, "\n".join(missing)


def test_no_file_of_the_repo_cites_a_file_outside_it():
    outside = re.compile(r"\.\./shared|SPEC\.md|ANCHORS\.md")
    found = [f"{path}:{n}" for path in TRACKED if path.endswith((".py", ".md", ".sh", ".txt"))
             and not path.startswith("benchmarks/results/") and path != "tests/test_docs.py"
             for n, line in enumerate((ROOT / path).read_text().splitlines(), 1) if outside.search(line)]
    assert not found, found


def test_a_stale_command_or_a_missing_file_in_a_doc_is_caught(tmp_path):
    doc = tmp_path / "x.md"
    doc.write_text("Run `python maper_sac.py --env-name Hopper`, then\n\n```bash\npython benchmarks/run.py --script "
                   "maper_sac.py --modes per maper-typo --out o \\\n  --extra=\"--batch-size 8 --no-such-flag\"\n```\n"
                   "and read `benchmarks/results/nothing_here/results.md` or [this](gone.md).\n")
    problems = [p for d, c in doc_commands([doc]) for p in command_problems(d, c)]
    assert any("maper_sac.py has no --env-name" in p for p in problems), problems
    assert any("maper_sac.py has no --no-such-flag (in --extra)" in p for p in problems), problems
    assert any("run.py has no mode maper-typo" in p for p in problems), problems
    assert len(problems) == 3, problems  # --env-id style flags that exist are not reported
    assert missing_files([doc]) == ["x.md: benchmarks/results/nothing_here/results.md", "x.md: gone.md"]


def test_a_documented_glob_that_matches_files_or_a_folder_without_what_the_tool_reads_is_caught(tmp_path):
    """The four commands that failed as written (a glob matching report files, several folders without --out, a
    folder whose TensorBoard logs are not committed) are reported; the commands as the docs now give them are not."""
    doc = tmp_path / "x.md"
    doc.write_text("`python benchmarks/cells.py --cells benchmarks/results/cc150k/* --out benchmarks/results/cc150k/c.md`\n"
                   "`python benchmarks/aggregate.py --results benchmarks/results/cc150k/* --cells --score final`\n"
                   "`python benchmarks/aggregate.py --results fig4c_shared fig4c_separate`\n"
                   "`python benchmarks/reports/mbpo_epoch_time.py --results benchmarks/results/cc150k`\n"
                   "`python benchmarks/cells.py --cells benchmarks/results/cc150k/td3_hopper --out benchmarks/nowhere/c.md`\n"
                   "`python benchmarks/cells.py --cells benchmarks/results/cc150k/*/ --out benchmarks/results/cc150k/c.md`\n")
    problems = [p for d, c in doc_commands([doc]) for p in path_problems(d, c)]
    assert "x.md: `python benchmarks/cells.py --cells benchmarks/results/cc150k/* --out benchmarks/results/cc150k/c.md`: " \
           "--cells benchmarks/results/cc150k/aggregate_final.md is not a folder with records/" in problems
    assert any(p.startswith("x.md: `python benchmarks/aggregate.py --results benchmarks/results/cc150k/* --cells") and
               p.endswith("--results benchmarks/results/cc150k/curves.png is not a folder with records/") for p in problems)
    assert "x.md: `python benchmarks/aggregate.py --results fig4c_shared fig4c_separate`: several --results folders " \
           "need --out" in problems
    assert "x.md: `python benchmarks/reports/mbpo_epoch_time.py --results benchmarks/results/cc150k`: --results " \
           "benchmarks/results/cc150k is not a folder with records/ or runs/" in problems
    assert any(p.endswith("--out benchmarks/nowhere/c.md: no folder benchmarks/nowhere") for p in problems)
    assert not [p for p in problems if "cc150k/*/" in p]  # the folders alone: nothing wrong
