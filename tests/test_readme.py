"""The README is executable: every Python block and every shell command in it runs here.

The harness reads whatever README.md holds. Each fenced ``python``, ``bash``/``sh``/``shell`` block runs
in a fresh empty folder (a subprocess: ``python -c`` or ``bash``, with ``safe-nav`` and ``python`` this
checkout's). A ``text`` block that follows a code block directly (nothing but blank lines between) is
that block's expected stdout and must match it line for line. A ``text`` block whose lines start with
``$ `` is a transcript: each ``$ command`` runs, and what it prints (stdout and stderr) must be the lines
below it. Other ``text`` blocks are prose.

HTML comments right before a block mark it (several may stand on consecutive lines)::

    <!-- readme-test: fixture -->              run in a folder holding runs/SafeLandNav-v0/default and
                                              runs/SafeLandNav-v0/n1000: a small run folder built once
                                              per session (conftest.small_run; its policy_ep600.zip is
                                              a 5-episode checkpoint)
    <!-- readme-test: replace "OLD" "NEW" -->  run the block with OLD replaced by NEW (a documented fast
                                              substitute for a long command); OLD must be in the block
    <!-- readme-test: skip: REASON -->         not runnable, and why (a reason is required)
    <!-- readme-test: output varies: REASON --> (before a text block) its output is not compared

A marker that is malformed, unknown, or not followed by a block fails, so the markings cannot go stale.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
CODE_LANGS = {"python": "python", "bash": "shell", "sh": "shell", "shell": "shell", "console": "shell"}
FENCE = re.compile(r"^```\s*([\w+-]*)\s*$")
MARKER = re.compile(r"^\s*<!--\s*readme-test:\s*(.*?)\s*-->\s*$")
REPLACE = re.compile(r'^replace\s+("(?:[^"\\]|\\.)*")\s+("(?:[^"\\]|\\.)*")$')
TIMEOUT = 900
FIXTURE_FILES = ("env_config.json", "data.npz", "model.pt", "model_report.json", "error_bound.json",
                 "policy_report.json")


@dataclass
class Block:
    lang: str
    code: str
    line: int  # 1-based line of the opening fence
    markers: list[str] = field(default_factory=list)
    output: Block | None = None  # the text block right after a code block

    @property
    def kind(self) -> str:
        return CODE_LANGS.get(self.lang, self.lang or "text")

    def marker(self, name: str) -> str | None:
        for m in self.markers:
            if m == name or m.startswith(name + ":"):
                return m[len(name) + 1:].strip() if m != name else ""
        return None

    @property
    def replacements(self) -> list[tuple[str, str]]:
        out = []
        for m in self.markers:
            match = REPLACE.match(m)
            if match:
                out.append((json.loads(match.group(1)), json.loads(match.group(2))))
        return out

    @property
    def transcript(self) -> bool:
        return self.kind == "text" and self.code.lstrip().startswith("$ ")


def _check_marker(text: str, line: int) -> str:
    if text == "fixture" or REPLACE.match(text):
        return text
    for name in ("skip", "output varies"):
        if text.startswith(name + ":"):
            if len(text[len(name) + 1:].strip()) < 10:
                raise ValueError(f"README.md:{line}: '{name}' needs a reason: {text!r}")
            return text
    raise ValueError(f"README.md:{line}: unknown readme-test marker {text!r} (fixture, replace \"OLD\" "
                     "\"NEW\", skip: REASON, output varies: REASON)")


def parse(text: str) -> list[Block]:
    """The README's fenced blocks with their markers; raises ValueError on a stale or bad marker."""
    lines = text.splitlines()
    blocks: list[Block] = []
    pending: list[tuple[int, str]] = []
    last_code: Block | None = None  # a code block whose output block may follow
    i = 0
    while i < len(lines):
        line = lines[i]
        marker = MARKER.match(line)
        fence = FENCE.match(line)
        if marker:
            pending.append((i + 1, _check_marker(marker.group(1), i + 1)))
        elif fence:
            start, lang = i + 1, fence.group(1).lower()
            body: list[str] = []
            i += 1
            while i < len(lines) and not lines[i].startswith("```"):
                body.append(lines[i])
                i += 1
            if i == len(lines):
                raise ValueError(f"README.md:{start}: unclosed code fence")
            block = Block(lang, "\n".join(body) + "\n", start, [m for _, m in pending])
            pending = []
            if block.kind == "text" and last_code is not None and not block.transcript:
                last_code.output = block
            for m in block.markers:
                if m.startswith("output varies") and block.kind != "text":
                    raise ValueError(f"README.md:{start}: 'output varies' marks a text block, not {lang}")
            last_code = block if block.kind in ("python", "shell") else None
            blocks.append(block)
        elif line.strip():
            if pending:
                raise ValueError(f"README.md:{pending[0][0]}: readme-test marker not followed by a code "
                                 "block")
            last_code = None
        i += 1
    if pending:
        raise ValueError(f"README.md:{pending[0][0]}: readme-test marker at the end, without a block")
    for b in blocks:
        for old, _ in b.replacements:
            if old not in b.code:
                raise ValueError(f"README.md:{b.line}: replace marker: {old!r} is not in the block")
        if b.kind == "text" and (b.marker("fixture") is not None or b.replacements) and not b.transcript:
            raise ValueError(f"README.md:{b.line}: a text block runs nothing; mark the code block instead")
    return blocks


BLOCKS = parse(README.read_text(encoding="utf-8"))
RUNNABLE = [b for b in BLOCKS if (b.kind in ("python", "shell") or b.transcript) and b.marker("skip") is None]


def test_every_code_block_runs_or_says_why_not() -> None:
    runnable_or_skipped = [b for b in BLOCKS if b.kind in ("python", "shell")]
    assert runnable_or_skipped, "the README has no code blocks?"
    for b in runnable_or_skipped:
        assert b in RUNNABLE or b.marker("skip"), b.line
    unknown = sorted({b.lang for b in BLOCKS if b.kind not in ("python", "shell", "text", "yaml", "json")})
    assert not unknown, f"code blocks in languages the harness does not run: {unknown}"


def test_the_harness_refuses_stale_markers() -> None:
    with pytest.raises(ValueError, match="not followed by a code block"):
        parse("<!-- readme-test: fixture -->\nsome prose\n```python\nprint(1)\n```\n")
    with pytest.raises(ValueError, match="needs a reason"):
        parse("<!-- readme-test: skip: -->\n```bash\nls\n```\n")
    with pytest.raises(ValueError, match="unknown readme-test marker"):
        parse("<!-- readme-test: sometimes -->\n```bash\nls\n```\n")
    with pytest.raises(ValueError, match="is not in the block"):
        parse('<!-- readme-test: replace "--episodes 600" "--episodes 2" -->\n```bash\nls\n```\n')
    (code,) = [b for b in parse("```python\nprint(1)\n```\n\n```text\n1\n```\n") if b.kind == "python"]
    assert code.output is not None and code.output.code == "1\n"


@pytest.fixture(scope="session")
def readme_fixture(small_run, tmp_path_factory) -> Path:
    """A folder with runs/SafeLandNav-v0/default and runs/SafeLandNav-v0/n1000: the training files of the
    session's small run, its 5-episode checkpoint as policy_ep600.zip (and ep1 as ep100 and ep300)."""
    source = small_run[0]
    root = tmp_path_factory.mktemp("readme_fixture")
    for name in ("default", "n1000"):
        run = root / "runs" / "SafeLandNav-v0" / name
        run.mkdir(parents=True)
        for f in FIXTURE_FILES:
            if (source / f).is_file():
                shutil.copy2(source / f, run / f)
        shutil.copy2(source / "policy_ep5.zip", run / "policy_ep600.zip")
        for ep in (100, 300):
            shutil.copy2(source / "policy_ep1.zip", run / f"policy_ep{ep}.zip")
    return root


def _workdir(block: Block, request: pytest.FixtureRequest, tmp_path: Path) -> Path:
    if block.marker("fixture") is None:
        return tmp_path
    fixture = request.getfixturevalue("readme_fixture")
    work = tmp_path / "fixture"
    shutil.copytree(fixture, work)
    return work


def _environment() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["MPLBACKEND"] = "Agg"
    env["COLUMNS"] = "120"
    return env


SHELL_PRELUDE = """set -euo pipefail
safe-nav() { "$READMETEST_PYTHON" -m safe_nav.cli "$@"; }
python() { "$READMETEST_PYTHON" "$@"; }
"""


def _run(kind: str, code: str, cwd: Path, merge_stderr: bool = False) -> subprocess.CompletedProcess:
    env = _environment()
    env["READMETEST_PYTHON"] = sys.executable
    argv = [sys.executable, "-c", code] if kind == "python" else ["bash", "-c", SHELL_PRELUDE + code]
    return subprocess.run(argv, cwd=cwd, env=env, text=True, timeout=TIMEOUT, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT if merge_stderr else subprocess.PIPE)


def _lines(text: str) -> list[str]:
    return [line.rstrip() for line in text.strip("\n").splitlines()]


# every block is a user's command or script, a subprocess of its own (most train, verify or reproduce):
# the fast lane (-m "not expensive") runs the harness's own tests only
@pytest.mark.expensive
@pytest.mark.parametrize("block", RUNNABLE, ids=[f"line{b.line}-{b.kind}" for b in RUNNABLE])
def test_readme_block(block: Block, request: pytest.FixtureRequest, tmp_path: Path) -> None:
    cwd = _workdir(block, request, tmp_path)
    code = block.code
    for old, new in block.replacements:
        code = code.replace(old, new)
    where = f"README.md:{block.line}"
    if block.transcript:
        command, expected = None, []
        pairs: list[tuple[str, list[str]]] = []
        for line in code.splitlines():
            if line.startswith("$ "):
                command = line[2:]
                pairs.append((command, []))
            elif pairs:
                pairs[-1][1].append(line)
        for command, expected in pairs:
            result = _run("shell", command, cwd, merge_stderr=True)
            assert _lines(result.stdout) == _lines("\n".join(expected)), f"{where}: $ {command}"
        return
    result = _run(block.kind, code, cwd)
    assert result.returncode == 0, f"{where} failed ({result.returncode}):\n{result.stderr[-4000:]}"
    out = block.output
    if out is not None and out.marker("output varies") is None:
        assert _lines(result.stdout) == _lines(out.code), f"{where}: the printed output differs from " \
            f"README.md:{out.line}:\n{result.stdout}"
