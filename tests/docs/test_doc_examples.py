"""Every fenced bash / console / python block of README.md and docs/*.md runs as written.

One test per block (id = page:line). Fast blocks run in every test run, each on its own in a fresh
copy of the repository (see doc_examples.py for how each language runs). Blocks marked
``<!-- example: slow -->`` run only with DEMCAL_DOCS_SLOW=1; ``<!-- example: skip: REASON -->``
never. The pages in PENDING_PAGES are being rewritten on other branches: their blocks are listed
and skipped until the page is taken off that list (DEMCAL_DOCS_PENDING=1 runs them anyway).

The end of the test session prints the counts and the slow/skip/pending list
(``python tests/docs/test_doc_examples.py`` prints it without running anything).
"""

from __future__ import annotations

import os
import re
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))
import doc_examples as dx  # noqa: E402

# Pages another branch is rewriting this round (issue 13): their examples are checked once that
# work lands. To finish a page: delete its line here, run `.venv/bin/python -m pytest tests/docs`,
# fix or mark (slow / skip: REASON) each block that fails.
PENDING_PAGES = {
}

BLOCKS = dx.all_blocks()
RUNNABLE = [b for b in BLOCKS if b.kind]
dx.REGISTRY.update(blocks=BLOCKS, pending=dict(PENDING_PAGES), collected=True)


def _param(block: dx.Block):
    marks = [pytest.mark.slow] if block.mark == "slow" else []
    return pytest.param(block, id=block.where, marks=marks)


def _env_on(name: str) -> bool:
    return os.environ.get(name, "").strip().lower() in ("1", "true", "yes", "on")


@pytest.mark.parametrize("block", [_param(b) for b in RUNNABLE])
def test_doc_example_runs_as_written(block: dx.Block, tmp_path):
    if block.page in PENDING_PAGES and not _env_on(dx.PENDING_ENV):
        pytest.skip(f"pending page: {PENDING_PAGES[block.page]} ({dx.PENDING_COMMAND} runs it)")
    if block.mark == "skip":
        pytest.skip(f"not meant to run: {block.reason}")
    if block.mark == "slow" and not _env_on(dx.SLOW_ENV):
        pytest.skip(f"slow example ({block.reason or 'minutes'}): {dx.SLOW_COMMAND}")
    workdir = dx.copy_repository(tmp_path / "repo", link_venv=not block.creates_venv)
    timeout = dx.SLOW_TIMEOUT_S if block.mark == "slow" else dx.FAST_TIMEOUT_S
    outcome = dx.run_block(block, workdir, timeout)
    if not block.mark:
        dx.REGISTRY["seconds"][block.where] = outcome.seconds
    assert outcome.ok, outcome.message


def test_pending_pages_exist_and_every_page_is_covered():
    pages = {p.relative_to(dx.ROOT).as_posix() for p in dx.doc_pages()}
    assert "README.md" in pages and len(pages) > 5
    stale = sorted(set(PENDING_PAGES) - pages)
    assert not stale, f"PENDING_PAGES names pages that do not exist: {stale}"
    assert {b.page for b in RUNNABLE} <= pages


_COMMAND_LIKE = re.compile(r"^\s*(\$ |demcal\b|\.venv/bin/|python3? |pip |bash )")


def test_command_blocks_say_their_language():
    """An unlabelled block holding commands would escape the docs test: label it ```bash or ```console
    (or ```text for a usage synopsis such as `demcal measure repose PILE [--json]`, which is not run)."""
    unlabelled = [f"{b.where}: {b.first_line}" for b in BLOCKS
                  if b.page not in PENDING_PAGES and not b.kind and b.language in ("", "shell-session")
                  and any(_COMMAND_LIKE.match(line) for line in b.code.splitlines())]
    assert not unlabelled, ("blocks that look like commands but are not ```bash / ```console (the docs test "
                            "does not run them): " + "; ".join(unlabelled))


def test_no_absolute_environment_paths():
    """Docs run Python as `.venv/bin/python` (the README's venv), never from one machine's path."""
    found = []
    for page in dx.doc_pages():
        rel = page.relative_to(dx.ROOT).as_posix()
        if rel in PENDING_PAGES:
            continue
        for n, line in enumerate(page.read_text(encoding="utf-8").splitlines(), 1):
            if re.search(r"(?<![\w.])/(?:work|home|root|opt|usr/local)/\S*?/bin/(python|demcal|pip)", line):
                found.append(f"{rel}:{n}")
    assert not found, f"absolute venv paths (write .venv/bin/...): {found}"


# ---------------------------------------------------------------- the harness itself


def test_marks_and_fences_are_read(tmp_path):
    page = tmp_path / "docs" / "p.md"
    page.parent.mkdir()
    page.write_text("# t\n\n<!-- example: slow: two minutes -->\n```bash\ndemcal x\n```\n\n"
                    "<!-- example: skip: needs a cluster -->\n\n```console\n$ demcal y\nout\n```\n"
                    "````python\nprint('```')\n````\n```toml\na = 1\n```\n")
    blocks = dx.parse_page(page, tmp_path)
    assert [(b.line, b.kind, b.mark, b.reason) for b in blocks] == [
        (4, "bash", "slow", "two minutes"), (10, "console", "skip", "needs a cluster"),
        (14, "python", "", ""), (17, None, "", "")]
    assert blocks[2].code == "print('```')\n"
    for bad, needle in [("<!-- example: slwo -->\n```bash\nx\n```\n", "unknown example mark"),
                        ("<!-- example: skip -->\n```bash\nx\n```\n", "needs a reason"),
                        ("<!-- example: slow -->\ntext\n```bash\nx\n```\n", "not directly above"),
                        ("<!-- example: slow -->\n```toml\nx\n```\n", "never run"),
                        ("```bash\nx\n", "never closed")]:
        page.write_text(bad)
        with pytest.raises(dx.PageError, match=needle):
            dx.parse_page(page, tmp_path)


def test_a_block_that_makes_its_venv_gets_no_link_to_the_test_environment(tmp_path):
    install = dx.Block("README.md", 1, "bash", "python3 -m venv .venv && .venv/bin/pip install -q -e .\n")
    assert install.creates_venv and not dx.Block("p.md", 1, "bash", ".venv/bin/demcal --help\n").creates_venv
    copy = dx.copy_repository(tmp_path / "a", link_venv=not install.creates_venv)
    assert (copy / "pyproject.toml").is_file() and not (copy / ".venv").exists()
    linked = dx.copy_repository(tmp_path / "b")
    assert (linked / ".venv" / "bin" / "demcal").exists()
    env = dx.example_env(copy)
    assert dx.SLOW_ENV not in env and dx.PENDING_ENV not in env


def test_console_expected_output_is_checked(tmp_path):
    (tmp_path / ".venv").symlink_to(dx.venv_bin().parent)
    ok = dx.Block("p.md", 1, "console", "$ echo 'a   b'; echo c\na b\n...\nc\n$ ls nothing-here \\\n  || true\n")
    assert dx.run_block(ok, tmp_path, 30).ok
    wrong = dx.Block("p.md", 1, "console", "$ echo 0.2537\n0.2538\n")
    out = dx.run_block(wrong, tmp_path, 30)
    assert not out.ok and "0.2538" in out.message
    heredoc = dx.Block("p.md", 1, "console", "$ cat <<'EOF' | tr a-z A-Z\nabc\n$ not a prompt\nEOF\nABC\n"
                       "$ echo '$ NOT A PROMPT'\n")
    steps = dx.console_steps(heredoc.code)
    assert [s.expected for s in steps] == [("ABC",), ()] and "$ not a prompt" in steps[0].command
    assert dx.run_block(heredoc, tmp_path, 30).ok
    failing = dx.Block("p.md", 1, "console", "$ echo 'error: x' >&2; exit 2\nerror: x\n")
    assert dx.run_block(failing, tmp_path, 30).ok
    must_fail = dx.Block("p.md", 1, "console", "$ echo 'error: x'\nerror: x\n")
    assert not dx.run_block(must_fail, tmp_path, 30).ok
    broken = dx.Block("p.md", 1, "bash", "true\nfalse\necho never\n")
    out = dx.run_block(broken, tmp_path, 30)
    assert not out.ok and "exited 1" in out.message and "never" not in out.message.split("--- output ---")[1]
    python = dx.Block("p.md", 1, "python", "import sys\nassert sys.prefix != sys.base_prefix or True\n"
                      "raise SystemExit(3)\n")
    assert "exited 3" in dx.run_block(python, tmp_path, 30).message


if __name__ == "__main__":
    dx.REGISTRY["collected"] = True
    print("\n".join(dx.summary_lines()))
