"""How much of each training script is the algorithm and how much is plumbing, by one stated rule (issue 56's aims:
plumbing at most half the code lines, the first env step within 100 lines of `__main__`, no line over 120 characters).

  python benchmarks/diagnostics/plumbing_share.py                 # the four scripts
  python benchmarks/diagnostics/plumbing_share.py --show maper_sac.py   # each code line with its class, to check the rule

Code lines are the lines of statements: blanks, comments and docstrings do not count. The rule, statement by
statement (a compound statement's header on its own, its body statement by statement):
- plumbing: the imports and the Ctrl-C guard around them; a whole definition named in PLUMBING_DEFS (flags and their
  checks, envs and their checks, the evaluation, a checkpoint's module registry); any other statement that names one of
  PLUMBING_NAMES or a name starting with one of PLUMBING_PREFIXES (logging, timing, progress, checkpoints and resume,
  seeding, the run's lifecycle, evaluation, the error paths);
- algorithm: every other statement (networks, losses, sampling, priorities, the update, the model and its rollouts, the
  loop that acts, stores and updates).
It is a rule one can read and rerun, not a reader's judgment: a line that names `writer` is plumbing even inside
`update`, and a line that builds a network for a resumed run is plumbing. The issue's own figures (SAC 63%, TD3 67%,
MBPO 54%, Rainbow 58% before the refactor) came from another counting; compare this rule's figures with themselves
(`--at COMMIT` counts the scripts as they were at a commit).
"""

import argparse
import ast
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = ["maper_sac.py", "maper_td3.py", "maper_rainbow.py", "maper_mbpo.py"]
PLUMBING_DEFS = {"Args", "fail", "resolve_defaults", "check_args", "check_env", "make_env", "make_envs", "evaluate",
                 "ENV_DEFAULTS", "SUPPORTED", "ERROR_TAGS", "modules", "state_dict", "load_state_dict", "bytes_per_slot",
                 "save_checkpoint"}
PLUMBING_NAMES = {"writer", "progress", "tqdm", "print", "checkpoint", "parts", "resumed", "save_checkpoint", "run",
                  "Lifecycle", "time", "seconds", "sps_since", "train_seconds", "record_video", "open_writer", "run_name",
                  "checkpointing", "check_args", "check_env", "check_continuous_env", "resolve_defaults", "tyro",
                  "random", "manual_seed", "cudnn", "window", "WindowSums", "stats", "ERROR_TAGS", "fail", "synchronize",
                  "set_postfix", "add_scalar", "last_eval_step", "next_eval", "KeyboardInterrupt", "SystemExit",
                  "capture_video"}
PLUMBING_PREFIXES = ("eval", "print_", "checkpoint", "save_", "log_window", "timing")


def names(node: ast.AST) -> set:
    """Every identifier a node's own lines use: names, attributes, keywords (not those of a nested body)."""
    found = set()
    for child in ast.walk(node):
        if isinstance(child, ast.Name):
            found.add(child.id)
        elif isinstance(child, ast.Attribute):
            found.add(child.attr)
        elif isinstance(child, ast.keyword) and child.arg:
            found.add(child.arg)
    return found


def is_plumbing(identifiers: set) -> bool:
    return any(i in PLUMBING_NAMES or i.startswith(PLUMBING_PREFIXES) for i in identifiers)


def header_names(node: ast.stmt) -> set:
    """The identifiers of a compound statement's own header (its test, its loop target and iterable, its context
    managers), not of its bodies."""
    parts = [getattr(node, field, None) for field in ("test", "target", "iter", "subject")]
    parts += [x for item in getattr(node, "items", []) for x in (item.context_expr, item.optional_vars)]
    return set().union(*(names(p) for p in parts if p is not None))


def classify(tree: ast.Module, lines: list) -> dict:
    """{line number: 'algorithm' or 'plumbing'} for every code line."""
    out = {}

    def mark(first: int, last: int, kind: str):
        for n in range(first, last + 1):
            text = lines[n - 1].strip()
            if text and not text.startswith("#") and n not in out:
                out[n] = kind

    def is_docstring(node):
        return isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str)

    def visit(body: list, inherited: str = None):
        for node in body:
            if is_docstring(node):
                continue
            bodies = [b for b in ("body", "orelse", "finalbody", "handlers", "cases") if getattr(node, b, None)]
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                mark(node.lineno, node.end_lineno, "plumbing")
            elif isinstance(node, (ast.FunctionDef, ast.ClassDef)):
                kind = inherited or ("plumbing" if node.name in PLUMBING_DEFS else None)
                first = node.decorator_list[0].lineno if node.decorator_list else node.lineno
                mark(first, node.body[0].lineno - 1, kind or "algorithm")
                for child in node.body:  # a docstring's lines are not code
                    if is_docstring(child):
                        for n in range(child.lineno, child.end_lineno + 1):
                            out.setdefault(n, None)
                visit(node.body, kind)
            elif isinstance(node, (ast.Assign, ast.AnnAssign)) and inherited is None and node.col_offset == 0 and \
                    any(isinstance(t, ast.Name) and t.id in PLUMBING_DEFS for t in
                        (node.targets if isinstance(node, ast.Assign) else [node.target])):
                mark(node.lineno, node.end_lineno, "plumbing")
            elif isinstance(node, ast.ExceptHandler):
                mark(node.lineno, node.body[0].lineno - 1, "plumbing")
                visit(node.body, "plumbing")
            elif bodies:
                first_body = min(getattr(node, b)[0].lineno for b in bodies if b != "handlers")
                kind = inherited or ("plumbing" if isinstance(node, ast.Try) or is_plumbing(header_names(node)) else "algorithm")
                mark(node.lineno, first_body - 1, kind)
                for b in bodies:
                    visit(getattr(node, b), inherited or ("plumbing" if kind == "plumbing" and
                                                          isinstance(node, (ast.With, ast.Try)) and b != "body"
                                                          else None))
            else:
                mark(node.lineno, node.end_lineno, inherited or ("plumbing" if is_plumbing(names(node)) else "algorithm"))

    guard = tree.body[0] if tree.body and isinstance(tree.body[0], ast.If) and "__main__" in ast.unparse(tree.body[0].test) \
        else None
    if guard is not None:  # the Ctrl-C guard around the imports
        mark(guard.lineno, guard.end_lineno, "plumbing")
    visit([n for n in tree.body if n is not guard])
    return {n: k for n, k in out.items() if k}


def measure(text: str) -> dict:
    lines = text.splitlines()
    tree = ast.parse(text)
    kinds = classify(tree, lines)
    plumbing = [n for n, k in kinds.items() if k == "plumbing"]
    main = max(n.lineno for n in tree.body if isinstance(n, ast.If) and "__main__" in ast.unparse(n.test))
    first_step = next(n for n in range(main, len(lines) + 1) if ".step(" in lines[n - 1]
                      and not lines[n - 1].strip().startswith("#"))
    chars = lambda ns: sum(len(lines[n - 1].strip()) for n in ns)  # noqa: E731
    return dict(code=len(kinds), plumbing=len(plumbing) / len(kinds),
                plumbing_chars=chars(plumbing) / chars(kinds), first_step=first_step - main,
                over_120=sum(len(line) > 120 for line in lines), over_100=sum(len(line) > 100 for line in lines),
                kinds=kinds, lines=lines)


def source(script: str, commit: str = None) -> str:
    if commit is None:
        return (ROOT / script).read_text()
    return subprocess.run(["git", "show", f"{commit}:{script}"], cwd=ROOT, capture_output=True, text=True,
                          check=True).stdout


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--at", nargs="*", default=[], help="commits to count beside the working tree")
    parser.add_argument("--show", help="print one script's code lines, each with its class")
    args = parser.parse_args()
    if args.show:
        m = measure(source(args.show))
        for n, kind in sorted(m["kinds"].items()):
            print(f"{n:5d} {'P' if kind == 'plumbing' else 'A'} {m['lines'][n - 1]}")
        return
    print("| script | at | code lines | plumbing, lines | plumbing, characters | __main__ to the first env step "
          "| lines over 120 | over 100 |")
    print("|---|---|---|---|---|---|---|---|")
    for script in SCRIPTS:
        for commit in [*args.at, None]:
            m = measure(source(script, commit))
            print(f"| {script} | {commit or 'here'} | {m['code']} | {m['plumbing']:.0%} | {m['plumbing_chars']:.0%} "
                  f"| {m['first_step']} | {m['over_120']} | {m['over_100']} |")


if __name__ == "__main__":
    main()
