"""The fenced examples of README.md and docs/*.md: found, classified and run as a reader would.

A page's runnable blocks are its fenced ``bash``/``sh``/``console``/``python`` blocks. An HTML
comment on the line(s) just above a block says how the docs test treats it:

    <!-- example: slow: about 15 min, 39 simulations -->   listed, run only with DEMCAL_DOCS_SLOW=1
    <!-- example: skip: needs a Dask scheduler at tcp://... -->   listed, never run (reason required)

Every other runnable block is *fast*: it runs in every test run and should take seconds.

How a block runs (each on its own, in a fresh copy of the repository, so a block that writes
``pb.csv`` or ``docs/img/*.png`` changes nothing here and no block leans on another):

* ``bash``/``sh``: the whole block as one script under ``set -euo pipefail``, cwd = the copy;
* ``console``: each ``$ command`` (continued by a trailing backslash) runs on its own; the lines
  after it, up to the next ``$``, are its expected output: each must appear, in order, in what the
  command prints (whitespace runs compared as one space; ``...`` lines elide). A command whose
  expected output has a line starting ``error:`` must fail (exit code != 0);
* ``python``: the block as a script, ``.venv/bin/python example.py``, cwd = the copy.

``demcal``, ``python`` and ``.venv/bin/...`` resolve to the virtual environment running the tests
(the copy's ``.venv`` links to it). Matplotlib draws off-screen, rich prints 80 columns wide.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RUN_LANGUAGES = {"bash": "bash", "sh": "bash", "shell": "bash", "console": "console", "python": "python",
                 "py": "python"}
MARKS = ("slow", "skip")
SLOW_ENV = "DEMCAL_DOCS_SLOW"        # =1: also run the blocks marked slow
PENDING_ENV = "DEMCAL_DOCS_PENDING"  # =1: also run the blocks of the pages listed as pending
FAST_TIMEOUT_S = 240                 # a fast block takes seconds; this only stops a hung one
SLOW_TIMEOUT_S = 3600
SLOW_COMMAND = f"{SLOW_ENV}=1 .venv/bin/python -m pytest tests/docs -m slow"
PENDING_COMMAND = f"{PENDING_ENV}=1 .venv/bin/python -m pytest tests/docs"

_FENCE = re.compile(r"^(?P<indent>[ \t]*)(?P<fence>`{3,}|~{3,})(?P<info>[^`]*)$")
_MARK = re.compile(r"^\s*<!--\s*example:\s*(?P<kind>[\w-]+)\s*(?::\s*(?P<reason>.*?))?\s*-->\s*$")
_ANY_MARK = re.compile(r"<!--\s*example\b")
_MAKES_VENV = re.compile(r"-m\s+venv\b[^\n]*\s(\./)?\.venv\b")


@dataclass(frozen=True)
class Block:
    """One fenced block of a page. ``language`` is the info string's first word ('' if none)."""

    page: str          # relative to the repository root, e.g. docs/doe.md
    line: int          # 1-based line of the opening fence
    language: str
    code: str
    mark: str = ""     # '', 'slow' or 'skip'
    reason: str = ""

    @property
    def kind(self) -> str | None:
        """bash, console or python when the docs test runs this block, else None."""
        return RUN_LANGUAGES.get(self.language)

    @property
    def creates_venv(self) -> bool:
        """The block makes its own `.venv` (as the README's install line does): it then runs in a copy
        without the link to the test environment, so it builds a venv of its own there."""
        return bool(_MAKES_VENV.search(self.code))

    @property
    def where(self) -> str:
        return f"{self.page}:{self.line}"

    @property
    def first_line(self) -> str:
        for line in self.code.splitlines():
            if line.strip() and not line.lstrip().startswith("#"):
                return line.strip()[:90]
        return self.code.strip()[:90]


class PageError(ValueError):
    """A page whose example markers or fences the docs test cannot read."""


def doc_pages(root: Path = ROOT) -> list[Path]:
    """README.md and every docs/*.md, in a fixed order."""
    pages = [root / "README.md"] if (root / "README.md").exists() else []
    return pages + sorted((root / "docs").glob("*.md"))


def parse_page(path: Path, root: Path = ROOT) -> list[Block]:
    """The fenced blocks of one markdown page, with the example mark written just above each."""
    page = path.relative_to(root).as_posix()
    lines = path.read_text(encoding="utf-8").splitlines()
    blocks: list[Block] = []
    pending_mark: tuple[str, str, int] | None = None
    i = 0
    while i < len(lines):
        line = lines[i]
        mark = _MARK.match(line)
        if mark:
            kind, reason = mark.group("kind"), (mark.group("reason") or "").strip()
            if kind not in MARKS:
                raise PageError(f"{page}:{i + 1}: unknown example mark {kind!r}; use one of {', '.join(MARKS)}")
            if kind == "skip" and not reason:
                raise PageError(f"{page}:{i + 1}: 'example: skip' needs a reason, e.g. "
                                "<!-- example: skip: needs a Dask scheduler -->")
            pending_mark = (kind, reason, i + 1)
            i += 1
            continue
        if _ANY_MARK.search(line):
            raise PageError(f"{page}:{i + 1}: cannot read the example mark {line.strip()!r}; write "
                            "<!-- example: slow --> or <!-- example: skip: REASON -->")
        fence = _FENCE.match(line)
        if not fence:
            if line.strip() and pending_mark:
                raise PageError(f"{page}:{pending_mark[2]}: the example mark is not directly above a fenced block")
            i += 1
            continue
        indent, ticks = fence.group("indent"), fence.group("fence")
        language = (fence.group("info").strip().split() or [""])[0].lower()
        start = i
        body: list[str] = []
        i += 1
        closing = re.compile(rf"^[ \t]*{re.escape(ticks[0])}{{{len(ticks)},}}\s*$")
        while i < len(lines) and not closing.match(lines[i]):
            body.append(lines[i][len(indent):] if lines[i].startswith(indent) else lines[i].lstrip())
            i += 1
        if i == len(lines):
            raise PageError(f"{page}:{start + 1}: the fenced block is never closed")
        i += 1  # past the closing fence
        mark_kind, reason = (pending_mark[0], pending_mark[1]) if pending_mark else ("", "")
        if pending_mark and language not in RUN_LANGUAGES:
            raise PageError(f"{page}:{pending_mark[2]}: an example mark above a {language or 'plain'} block, "
                            "which is never run; mark only bash, console or python blocks")
        pending_mark = None
        blocks.append(Block(page, start + 1, language, "\n".join(body) + "\n", mark_kind, reason))
    if pending_mark:
        raise PageError(f"{page}:{pending_mark[2]}: the example mark is not followed by a fenced block")
    return blocks


def all_blocks(root: Path = ROOT) -> list[Block]:
    return [b for page in doc_pages(root) for b in parse_page(page, root)]


# ---------------------------------------------------------------- console blocks


@dataclass(frozen=True)
class ConsoleStep:
    command: str
    expected: tuple[str, ...]

    @property
    def must_fail(self) -> bool:
        return any(line.lstrip().startswith("error:") for line in self.expected)


_HEREDOC = re.compile(r"<<-?\s*(['\"]?)(?P<word>\w+)\1")


def console_steps(code: str) -> list[ConsoleStep]:
    """``$ command`` lines (a trailing backslash continues them, a here-document ``<<'EOF'`` takes
    the lines up to its ``EOF``) and the output shown under each."""
    steps: list[ConsoleStep] = []
    command: list[str] | None = None
    expected: list[str] = []
    continuing = False
    heredoc: str | None = None
    for line in code.splitlines():
        if heredoc is not None and command is not None:
            command.append(line)
            if line.strip() == heredoc:
                heredoc = None
            continue
        if continuing and command is not None:
            command.append(line)
            continuing = line.rstrip().endswith("\\")
            here = _HEREDOC.search(line)
            heredoc = here.group("word") if here and not continuing else None
            continue
        if line.startswith("$ ") or line.rstrip() == "$":
            if command is not None:
                steps.append(ConsoleStep("\n".join(command), tuple(expected)))
            command, expected = [line[2:]], []
            continuing = line.rstrip().endswith("\\")
            here = _HEREDOC.search(line)
            heredoc = here.group("word") if here and not continuing else None
        elif command is None:
            if line.strip():
                raise PageError(f"a console block must start with a '$ command' line, not {line.strip()!r}")
        else:
            expected.append(line)
    if heredoc is not None:
        raise PageError(f"a here-document in a console block is never closed by its {heredoc!r} line")
    if command is not None:
        steps.append(ConsoleStep("\n".join(command), tuple(expected)))
    if not steps:
        raise PageError("a console block without any '$ command' line")
    return steps


def _squash(text: str) -> str:
    return " ".join(text.split())


def missing_output(expected: tuple[str, ...], printed: str) -> str | None:
    """The first expected line not found (in order) in the printed output, or None."""
    got = [_squash(line) for line in printed.splitlines()]
    at = 0
    for want in expected:
        w = _squash(want)
        if not w or w == "...":
            continue
        while at < len(got) and got[at] != w:
            at += 1
        if at == len(got):
            return want
        at += 1
    return None


# ---------------------------------------------------------------- running


def venv_bin() -> Path:
    """The bin folder of the environment running the tests (holds python and the demcal script)."""
    return Path(sys.executable).parent


def copy_repository(dest: Path, root: Path = ROOT, link_venv: bool = True) -> Path:
    """The working tree's tracked and not-ignored files (as they are now, edits included) under dest;
    dest/.venv links to the test environment so `.venv/bin/demcal` works as the docs write it (not
    for a block that makes its own .venv: `python3 -m venv .venv` through the link would rebuild
    the environment running the tests)."""
    try:
        listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                                cwd=root, capture_output=True, check=True, timeout=60).stdout
        files = [f for f in listed.decode().split("\0") if f]
    except (OSError, subprocess.SubprocessError):
        files = None  # not a git checkout: copy the tree without the usual build products
    dest.mkdir(parents=True, exist_ok=True)
    if files is None:
        shutil.copytree(root, dest, dirs_exist_ok=True, symlinks=True,
                        ignore=shutil.ignore_patterns(".git", ".venv", "__pycache__", "*.egg-info", ".pytest_cache",
                                                      "studies", "out", "build", "dist"))
    else:
        for rel in files:
            src = root / rel
            if not src.is_file():
                continue  # deleted in the working tree but not yet in the index
            target = dest / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target)
    if link_venv:
        (dest / ".venv").symlink_to(venv_bin().parent, target_is_directory=True)
    return dest


def example_env(workdir: Path) -> dict:
    env = dict(os.environ)
    env["PATH"] = f"{venv_bin()}{os.pathsep}{env.get('PATH', '')}"
    env["VIRTUAL_ENV"] = str(venv_bin().parent)
    env.update({"MPLBACKEND": "Agg", "COLUMNS": "80", "LINES": "50", "NO_COLOR": "1", "TERM": "dumb",
                "PYTHONDONTWRITEBYTECODE": "1", "HOME": env.get("HOME", str(workdir))})
    env.pop("PYTHONPATH", None)
    # an example that runs the test suite itself (the README's test line) must not run the slow or
    # pending docs examples again from inside
    env.pop(SLOW_ENV, None)
    env.pop(PENDING_ENV, None)
    return env


@dataclass
class Outcome:
    ok: bool
    seconds: float
    message: str = ""


def _tail(text: str, n: int = 4000) -> str:
    return text if len(text) <= n else "...\n" + text[-n:]


def _run(args, workdir: Path, timeout: float) -> tuple[int | None, str]:
    try:
        done = subprocess.run(args, cwd=workdir, env=example_env(workdir), capture_output=True, text=True,
                              timeout=timeout, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired as exc:
        out = (exc.stdout or b"") if isinstance(exc.stdout, bytes) else (exc.stdout or "")
        out = out.decode(errors="replace") if isinstance(out, bytes) else out
        return None, out
    return done.returncode, done.stdout + (("\n" + done.stderr) if done.stderr else "")


def run_block(block: Block, workdir: Path, timeout: float) -> Outcome:
    """Run one block as the docs say; ok=False with the reason and the output when it fails."""
    t0 = time.perf_counter()
    kind = block.kind
    if kind == "python":
        script = workdir / "example.py"
        script.write_text(block.code, encoding="utf-8")
        rc, out = _run([str(workdir / ".venv" / "bin" / "python"), script.name], workdir, timeout)
        return _judge(block, rc, out, time.perf_counter() - t0, timeout)
    if kind == "bash":
        script = workdir / "example.sh"
        script.write_text("set -euo pipefail\n" + block.code, encoding="utf-8")
        rc, out = _run(["bash", script.name], workdir, timeout)
        return _judge(block, rc, out, time.perf_counter() - t0, timeout)
    if kind == "console":
        try:
            steps = console_steps(block.code)
        except PageError as exc:
            return Outcome(False, 0.0, f"{block.where}: {exc}")
        for step in steps:
            left = timeout - (time.perf_counter() - t0)
            rc, out = _run(["bash", "-o", "pipefail", "-c", step.command], workdir, max(left, 1.0))
            seconds = time.perf_counter() - t0
            if rc is None:
                return Outcome(False, seconds, f"{block.where}: `$ {step.command}` ran past {timeout:.0f} s "
                                               f"(mark the block <!-- example: slow -->)\n{_tail(out)}")
            if step.must_fail and rc == 0:
                return Outcome(False, seconds, f"{block.where}: `$ {step.command}` shows an error but succeeded\n"
                                               f"{_tail(out)}")
            if not step.must_fail and rc != 0:
                return Outcome(False, seconds, f"{block.where}: `$ {step.command}` exited {rc}\n{_tail(out)}")
            gone = missing_output(step.expected, out)
            if gone is not None:
                return Outcome(False, seconds, f"{block.where}: `$ {step.command}` did not print the documented "
                                               f"line\n    {gone.strip()}\nit printed:\n{_tail(out)}")
        return Outcome(True, time.perf_counter() - t0)
    raise ValueError(f"{block.where}: a {block.language!r} block is not run")


def _judge(block: Block, rc: int | None, out: str, seconds: float, timeout: float) -> Outcome:
    if rc is None:
        return Outcome(False, seconds, f"{block.where}: ran past {timeout:.0f} s (mark the block "
                                       f"<!-- example: slow -->)\n{_tail(out)}")
    if rc != 0:
        return Outcome(False, seconds, f"{block.where}: the {block.language} example exited {rc}\n"
                                       f"--- block ---\n{block.code}--- output ---\n{_tail(out)}")
    return Outcome(True, seconds)


# ---------------------------------------------------------------- what the last test run saw

REGISTRY: dict = {"blocks": [], "pending": {}, "seconds": {}, "collected": False}


def summary_lines() -> list[str]:
    """Counts and the list of examples not run by default, with the commands that run them."""
    if not REGISTRY["collected"]:
        return []
    blocks: list[Block] = [b for b in REGISTRY["blocks"] if b.kind]
    pending: dict = REGISTRY["pending"]
    on_pending = [b for b in blocks if b.page in pending]
    live = [b for b in blocks if b.page not in pending]
    fast = [b for b in live if not b.mark]
    slow = [b for b in live if b.mark == "slow"]
    skip = [b for b in live if b.mark == "skip"]
    lines = [f"docs examples: {len(fast)} fast (run), {len(slow)} slow (run with: {SLOW_COMMAND}), "
             f"{len(skip)} skip, {len(on_pending)} on {len(pending)} pending pages (run with: {PENDING_COMMAND})"]
    for b in slow:
        lines.append(f"  slow  {b.where}  {b.reason or b.first_line}")
    for b in skip:
        lines.append(f"  skip  {b.where}  {b.reason}")
    for page, reason in pending.items():
        n = sum(1 for b in on_pending if b.page == page)
        lines.append(f"  pending  {page} ({n} blocks): {reason}")
    secs = REGISTRY["seconds"]
    if secs:
        slowest = sorted(secs.items(), key=lambda kv: -kv[1])[:3]
        lines.append("  slowest fast blocks: " + ", ".join(f"{w} {s:.1f} s" for w, s in slowest))
    return lines
